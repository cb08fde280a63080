r"""The SVO reward family shared by the estimator and the simulator.

For a window with initial state ``s_0``, actions ``u = [a_0, ..., a_{T-1}]`` (d = 2T) and
neighbours held at their observed trajectories, the reward of SVO angle alpha [rad] is

.. math::

    R_\alpha(u) = R_0(u) + \cos\alpha \, R_i(u) + \sin\alpha \, R_g(u),
    \qquad R_\bullet(u) = \sum_{t=0}^{T-1} \gamma^t w_t \sum_{f \in \bullet} \theta_f \phi_f(y_t)

where ``y_t = (x, y, vx, vy)_{t+1} ⊕ a_t ⊕ a_{t-1}`` is the step's local variable (affine in
``u``: ``y_t = c_t + M_t u``), ``γ`` the discount, ``w_t`` optional per-step weights (temporal
attention; 1 by default) and ``θ_f`` the feature weights.

Features (each dimensionless, standardised by a documented scale, twice differentiable); each
is one :class:`Feature` subclass (:class:`Effort`, :class:`Speed`, :class:`Accel`,
:class:`Jerk`, :class:`Lateral`, :class:`Proximity`, :class:`Headway`, :class:`LaneChange`),
whose class attributes hold its scales with units (also readable as ``RewardModel.SIGMA_V``
etc.):

=============  =====  ======================================================================
name           group  per-step value
=============  =====  ======================================================================
effort         R_0    ``-(ax^2 + ay^2) / A0^2``  (α-independent; keeps the MaxEnt law proper)
speed          R_i    ``-((vx - v_des) / SIGMA_V)^2``  speed tracking
accel          R_i    ``-(ax / SIGMA_A)^2``  longitudinal comfort
jerk           R_i    ``-|a_t - a_{t-1}|^2 / (dt SIGMA_J)^2``  jerk comfort
lateral        R_i    ``-(ay / SIGMA_AY)^2``  lateral comfort
proximity      R_g    ``-Σ_k exp(-Δx²/2ℓx² - Δy²/2ℓy²)``  safety margins to every neighbour
headway        R_g    ``-Σ_k ω(Δy) σ(Δx/2 m) exp(-gap⁺ / (τ v_k⁺ + s0))``  headway left to
                      followers in the lane the driver occupies or enters
lane_change    R_g    ``-(vy / SIGMA_VY)^2 Σ_k exp(-Δx² / 2 L_LC²)``  lateral motion near others
=============  =====  ======================================================================

``Δx, Δy`` are the ego's position minus the neighbour's [m]; ``ℓx = (L_e + L_k)/2 + D_X``,
``ℓy = (W_e + W_k)/2 + D_Y``; ``ω(Δy) = exp(-Δy²/2 LANE_SIGMA²)`` is a smooth same-lane weight;
``gap⁺ = softplus(Δx - (L_e + L_k)/2)``; ``v_k⁺ = softplus(vx_k)``; ``τ = TAU``, ``s0 = S0``.
Sums over ``k`` run over the neighbours present at the frame the action reaches.

This is the paper's reward, :data:`PAPER_FEATURES` (= :data:`FEATURE_SPECS`, the default). Its
R_g holds the ego's *own* margins to neighbours frozen at their observed states, so caution
reads as prosociality. The response reward, :data:`RESPONSE_FEATURES`
(:meth:`RewardModel.response`), makes R_g the neighbours' own utility under a response model
and moves the ego's safety to R_i / R_0 (DESIGN.md, "Safety is not prosociality"):

================  =====  ===================================================================
name              group  per-step value
================  =====  ===================================================================
effort..lateral   R_0/i  as above (effort R_0; speed, accel, jerk, lateral R_i)
clearance         R_0    the proximity bump, α-independent (:class:`Clearance`)
gap_ahead         R_i    ``-Σ_k ω(Δy) (1 - β(Δx)) exp(-gap_k / (TAU_E vx⁺ + S0_E))``  own
                         headway to leaders (:class:`GapAhead`)
follower_braking  R_g    ``-Σ_k ω(Δy) β(Δx) (a_k / A_RESP)²``, ``a_k`` the follower's
                         saturated IDM interaction term against the ego's planned x, vx
                         (:class:`FollowerBraking`)
merger_gap        R_g    ``-Σ_k Λ_k(Δy) (1 - β(Δx - ℓ)) (a_k / A_RESP)²``, ``a_k`` the
                         saturated IDM braking of the ego as the new follower of an
                         adjacent-lane neighbour moving toward it (:class:`MergerGap`)
================  =====  ===================================================================

``β`` is a C² smoothstep gate that a neighbour is behind the ego (exactly 1 behind the ego's
rear, 0 ahead of its front). Each registry is a tuple of :class:`Feature` instances; a saved
model records which (:meth:`RewardModel.to_dict`).

The features form the ordered registry :data:`FEATURE_SPECS`; :data:`FEATURES`, :data:`GROUPS`,
:func:`default_weights` and the bookkeeping of :meth:`RewardModel.derivatives` are derived from
it, so a new feature is one :class:`Feature` subclass plus one entry in the registry (or in a
copy of it passed as ``RewardModel(features=...)``).

Because ``R_α`` is linear in the feature values, :meth:`RewardModel.derivatives` returns the
value, gradient and Hessian of every feature w.r.t. ``u`` once per window; any α and any
weights θ then cost only a weighted sum (see :mod:`svo_infer.model.likelihood`).

The package: the local variable, :class:`FeatureContext` and the :class:`Feature` base
(``features``); the features of the ego's own motion (``ego_features``) and of its relation to
the neighbours (``neighbour_features``); the registries and what is derived from them
(``registry``); the merger's gap (``merge_features``); :class:`RewardModel` with its derivatives
(``reward_model``). The response reward before the merger's gap is the named set
``"response-v1"`` (:data:`RESPONSE_V1_FEATURES`).
"""

# Besides __all__, the concrete feature classes and the local-variable indices and group codes
# are importable from here, as they were from the single module.
from svo_infer.model.reward.ego_features import Accel, Effort, Jerk, Lateral, Speed  # noqa: F401
from svo_infer.model.reward.features import (  # noqa: F401
    AX,
    AX_PREV,
    AY,
    AY_PREV,
    LOCAL_DIM,
    R0,
    RG,
    RI,
    VX,
    VY,
    Feature,
    FeatureContext,
    LocalVariable,
    X,
    Y,
)
from svo_infer.model.reward.merge_features import MergerGap  # noqa: F401
from svo_infer.model.reward.neighbour_features import (  # noqa: F401
    Clearance,
    FollowerBraking,
    GapAhead,
    Headway,
    LaneChange,
    Proximity,
)
from svo_infer.model.reward.registry import (
    FEATURE_SETS,
    FEATURE_SPECS,
    FEATURES,
    GROUPS,
    PAPER_FEATURES,
    RESPONSE_FEATURES,
    RESPONSE_V1_FEATURES,
    check_features,
    default_weights,
    feature_groups,
    feature_names,
    feature_set_name,
)
from svo_infer.model.reward.reward_model import (
    RewardDerivatives,
    RewardModel,
    group_matrix,
    trig_combine,
)

__all__ = [
    "FEATURES",
    "FEATURE_SETS",
    "FEATURE_SPECS",
    "GROUPS",
    "PAPER_FEATURES",
    "RESPONSE_FEATURES",
    "RESPONSE_V1_FEATURES",
    "Clearance",
    "Feature",
    "FeatureContext",
    "FollowerBraking",
    "GapAhead",
    "LocalVariable",
    "MergerGap",
    "RewardDerivatives",
    "RewardModel",
    "check_features",
    "default_weights",
    "feature_groups",
    "feature_names",
    "feature_set_name",
    "group_matrix",
    "trig_combine",
]
