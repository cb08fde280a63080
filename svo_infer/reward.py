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
is one :class:`Feature` subclass below (:class:`Effort`, :class:`Speed`, :class:`Accel`,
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

The features form the ordered registry :data:`FEATURE_SPECS`; :data:`FEATURES`, :data:`GROUPS`,
:func:`default_weights` and the bookkeeping of :meth:`RewardModel.derivatives` are derived from
it, so a new feature is one :class:`Feature` subclass plus one entry in the registry (or in a
copy of it passed as ``RewardModel(features=...)``).

Because ``R_α`` is linear in the feature values, :meth:`RewardModel.derivatives` returns the
value, gradient and Hessian of every feature w.r.t. ``u`` once per window; any α and any
weights θ then cost only a weighted sum (see :mod:`svo_infer.likelihood`).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import torch
import torch.nn.functional as F

from .dynamics import free_response, state_jacobian

__all__ = [
    "FEATURES",
    "FEATURE_SPECS",
    "GROUPS",
    "Feature",
    "FeatureContext",
    "LocalVariable",
    "RewardDerivatives",
    "RewardModel",
    "check_features",
    "default_weights",
    "feature_groups",
    "feature_names",
    "group_matrix",
    "trig_combine",
]

# ---------------------------------------------------------------------------- local variable
LOCAL_DIM = 8  # x, y, vx, vy (after the action), ax, ay, ax_prev, ay_prev
X, Y, VX, VY, AX, AY, AX_PREV, AY_PREV = range(LOCAL_DIM)  # component indices of y_t
R0, RI, RG = 0, 1, 2  # feature groups: R_0 (α-independent), R_i (own), R_g (others)


class LocalVariable(NamedTuple):
    """The components of the local variable ``y_t`` (each (N, T)), in :data:`LOCAL_DIM` order.

    x, y : ego position after the action [m]; vx, vy : ego velocity after the action [m/s];
    ax, ay : the action a_t [m/s²]; ax_prev, ay_prev : the previous action a_{t-1} [m/s²].
    """

    x: torch.Tensor
    y: torch.Tensor
    vx: torch.Tensor
    vy: torch.Tensor
    ax: torch.Tensor
    ay: torch.Tensor
    ax_prev: torch.Tensor
    ay_prev: torch.Tensor


@dataclass(frozen=True)
class FeatureContext:
    """The window data features read, built once per call by :meth:`from_windows`.

    Attributes
    ----------
    neighbours : (N, T, K, 4) neighbours' states (x [m], y [m], vx [m/s], vy [m/s]) at the
        frame each action reaches (frames 1..T of the window).
    mask : (N, T, K) 1.0 where the neighbour is present at that frame, else 0.0 (dtype of y).
    ego_size : (N, 2) ego length and width [m].
    neighbour_size : (N, K, 2) neighbours' lengths and widths [m].
    half_length : (N, 1, K) ``(L_e + L_k) / 2`` [m] (broadcasts against (N, T, K)).
    half_width : (N, 1, K) ``(W_e + W_k) / 2`` [m].
    desired_speed : (N,) the ego's desired speed [m/s].
    dt : float, the step [s].
    """

    neighbours: torch.Tensor
    mask: torch.Tensor
    ego_size: torch.Tensor
    neighbour_size: torch.Tensor
    half_length: torch.Tensor
    half_width: torch.Tensor
    desired_speed: torch.Tensor
    dt: float

    @classmethod
    def from_windows(cls, windows, dtype=torch.float64) -> FeatureContext:
        """The context of ``windows`` (N windows, H = T + 1 frames); ``dtype`` of the mask."""
        Le, We = windows.ego_size[:, 0], windows.ego_size[:, 1]
        Lk, Wk = windows.neighbour_size[..., 0], windows.neighbour_size[..., 1]  # (N, K)
        return cls(
            neighbours=windows.neighbours[:, :, 1:].transpose(1, 2),
            mask=windows.neighbour_mask[:, :, 1:].transpose(1, 2).to(dtype),
            ego_size=windows.ego_size,
            neighbour_size=windows.neighbour_size,
            half_length=(0.5 * (Le[:, None] + Lk))[:, None],
            half_width=(0.5 * (We[:, None] + Wk))[:, None],
            desired_speed=windows.desired_speed,
            dt=windows.dt,
        )

    def offsets(self, v: LocalVariable):
        """``Δx, Δy`` (N, T, K) [m]: the ego's position minus each neighbour's."""
        return v.x[..., None] - self.neighbours[..., 0], v.y[..., None] - self.neighbours[..., 1]


# ---------------------------------------------------------------------------- features
class Feature:
    """One per-step reward feature ``φ(y_t)``: its name, group, default weight and derivatives.

    A subclass sets the class attributes below, documents its standardisation scales as
    class attributes with units, and implements :meth:`evaluate`. Instances are registered in
    an ordered tuple (:data:`FEATURE_SPECS` or a copy given to ``RewardModel(features=...)``).

    Attributes
    ----------
    name : str
        Unique name (the key of the feature's weight θ_f).
    group : int
        0 = R_0 (α-independent), 1 = R_i (the driver's own), 2 = R_g (what it does to others).
    default_weight : float
        The documented default θ_f (dimensionless; features are standardised).
    components : tuple of int
        The local-variable components (:data:`X`, ..., :data:`AY_PREV`) φ depends on; its
        gradient and Hessian are zero elsewhere.
    quadratic : bool
        True if φ is quadratic in ``y_t`` with a Hessian that depends neither on ``y_t`` nor on
        the window data (only on dt and the scales): :meth:`RewardModel.derivatives` then maps
        it to ``u`` once per batch instead of once per window.
    """

    name: str = ""
    group: int = RI
    default_weight: float = 1.0
    components: tuple[int, ...] = ()
    quadratic: bool = False

    def evaluate(self, v: LocalVariable, ctx: FeatureContext, derivatives: bool = True):
        """Per-step value and, if ``derivatives``, its gradient and Hessian w.r.t. ``y_t``.

        Parameters
        ----------
        v : LocalVariable, components (N, T) each.
        ctx : FeatureContext of the same N windows.
        derivatives : bool
            False: only the value, computed by the same expressions (differentiable by autograd).

        Returns
        -------
        value : (N, T) tensor, φ at every step (dimensionless).
        grad : dict ``{component: (N, T) tensor or float}`` — the nonzero entries of ∂φ/∂y_t
            (None if not ``derivatives``).
        hess : dict ``{(a, b): (N, T) tensor or float}`` — the nonzero entries of ∂²φ/∂y_t²,
            each unordered pair once (the other triangle is mirrored; None if not
            ``derivatives``).
        """
        raise NotImplementedError

    def local(self, y: torch.Tensor, ctx: FeatureContext):
        """Dense per-step value (N, T), gradient (N, T, 8) and Hessian (N, T, 8, 8) at ``y`` (N, T, 8)."""
        value, grad, hess = self.evaluate(LocalVariable(*y.unbind(-1)), ctx)
        g = y.new_zeros(*y.shape[:-1], LOCAL_DIM)
        h = y.new_zeros(*y.shape[:-1], LOCAL_DIM, LOCAL_DIM)
        _scatter(g, h, grad, hess)
        return value, g, h

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, group={self.group})"

    def __eq__(self, other) -> bool:  # by value, so copies of a model compare equal
        return type(self) is type(other) and vars(self) == vars(other)

    def __hash__(self) -> int:
        return hash((type(self), tuple(sorted(vars(self).items()))))


def _scatter(g: torch.Tensor, h: torch.Tensor, grad: dict, hess: dict) -> None:
    """Write sparse derivative entries into g (..., 8) and h (..., 8, 8), mirroring the Hessian."""
    for a, val in grad.items():
        g[..., a] = val
    for (a, b), val in hess.items():
        h[..., a, b] = val
        if a != b:
            h[..., b, a] = val


class Effort(Feature):
    """``-(ax² + ay²) / A0²``: action effort, α-independent (keeps the MaxEnt law proper)."""

    name, group, default_weight = "effort", R0, 5.0
    components, quadratic = (AX, AY), True
    A0 = 1.0  # [m/s^2] effort scale

    def evaluate(self, v, ctx, derivatives=True):
        c = 1.0 / self.A0**2
        value = -c * (v.ax**2 + v.ay**2)
        if not derivatives:
            return value, None, None
        return value, {AX: -2 * c * v.ax, AY: -2 * c * v.ay}, {(AX, AX): -2 * c, (AY, AY): -2 * c}


class Speed(Feature):
    """``-((vx - v_des) / SIGMA_V)²``: tracking of the desired speed."""

    name, group, default_weight = "speed", RI, 4.0
    components, quadratic = (VX,), True
    SIGMA_V = 5.0  # [m/s] speed-tracking scale

    def evaluate(self, v, ctx, derivatives=True):
        c = 1.0 / self.SIGMA_V**2
        r = v.vx - ctx.desired_speed[:, None]
        value = -c * r**2
        if not derivatives:
            return value, None, None
        return value, {VX: -2 * c * r}, {(VX, VX): -2 * c}


class Accel(Feature):
    """``-(ax / SIGMA_A)²``: longitudinal comfort."""

    name, group, default_weight = "accel", RI, 1.0
    components, quadratic = (AX,), True
    SIGMA_A = 2.0  # [m/s^2] longitudinal acceleration comfort

    def evaluate(self, v, ctx, derivatives=True):
        c = 1.0 / self.SIGMA_A**2
        value = -c * v.ax**2
        if not derivatives:
            return value, None, None
        return value, {AX: -2 * c * v.ax}, {(AX, AX): -2 * c}


class Jerk(Feature):
    """``-|a_t - a_{t-1}|² / (dt SIGMA_J)²``: jerk comfort."""

    name, group, default_weight = "jerk", RI, 0.25
    components, quadratic = (AX, AY, AX_PREV, AY_PREV), True
    SIGMA_J = 5.0  # [m/s^3] jerk comfort

    def evaluate(self, v, ctx, derivatives=True):
        c = 1.0 / (ctx.dt * self.SIGMA_J) ** 2
        jx, jy = v.ax - v.ax_prev, v.ay - v.ay_prev
        value = -c * (jx**2 + jy**2)
        if not derivatives:
            return value, None, None
        grad = {AX: -2 * c * jx, AX_PREV: 2 * c * jx, AY: -2 * c * jy, AY_PREV: 2 * c * jy}
        hess = {}
        for a, b in ((AX, AX_PREV), (AY, AY_PREV)):
            hess[a, a] = hess[b, b] = -2 * c
            hess[a, b] = 2 * c
        return value, grad, hess


class Lateral(Feature):
    """``-(ay / SIGMA_AY)²``: lateral comfort."""

    name, group, default_weight = "lateral", RI, 1.0
    components, quadratic = (AY,), True
    SIGMA_AY = 1.0  # [m/s^2] lateral acceleration comfort

    def evaluate(self, v, ctx, derivatives=True):
        c = 1.0 / self.SIGMA_AY**2
        value = -c * v.ay**2
        if not derivatives:
            return value, None, None
        return value, {AY: -2 * c * v.ay}, {(AY, AY): -2 * c}


class Proximity(Feature):
    """``-Σ_k exp(-Δx²/2ℓx² - Δy²/2ℓy²)``: safety margins to every neighbour."""

    name, group, default_weight = "proximity", RG, 6.0
    components = (X, Y)
    D_X = 6.0  # [m] longitudinal safety margin added to half lengths
    D_Y = 0.8  # [m] lateral safety margin added to half widths

    def evaluate(self, v, ctx, derivatives=True):
        lx = ctx.half_length + self.D_X  # (N, 1, K) [m]
        ly = ctx.half_width + self.D_Y
        dx, dy = ctx.offsets(v)
        psi = ctx.mask * torch.exp(-0.5 * (dx / lx) ** 2 - 0.5 * (dy / ly) ** 2)  # φ = -Σ_k ψ_k
        value = -psi.sum(-1)
        if not derivatives:
            return value, None, None
        grad = {X: (psi * dx / lx**2).sum(-1), Y: (psi * dy / ly**2).sum(-1)}
        hess = {
            (X, X): -(psi * (dx**2 / lx**4 - 1 / lx**2)).sum(-1),
            (Y, Y): -(psi * (dy**2 / ly**4 - 1 / ly**2)).sum(-1),
            (X, Y): -(psi * dx * dy / (lx**2 * ly**2)).sum(-1),
        }
        return value, grad, hess


class Headway(Feature):
    """``-Σ_k ω(Δy) σ(Δx/2 m) exp(-gap⁺ / (TAU v_k⁺ + S0))``: headway left to followers."""

    name, group, default_weight = "headway", RG, 2.0
    components = (X, Y)
    LANE_SIGMA = 1.5  # [m] lateral width of the same-lane weight
    TAU = 1.5  # [s] desired time headway of followers
    S0 = 2.0  # [m] standstill gap

    def evaluate(self, v, ctx, derivatives=True):
        # φ = -Σ_k m_k A(Δy) B(Δx) with A the same-lane weight, B = σ(Δx/2) exp(-gap⁺/cst)
        m = ctx.mask
        dx, dy = ctx.offsets(v)
        s2 = self.LANE_SIGMA**2
        A = torch.exp(-0.5 * dy**2 / s2)
        b = torch.sigmoid(dx / 2.0)
        z = dx - ctx.half_length
        cst = self.TAU * F.softplus(ctx.neighbours[..., 2]) + self.S0
        e = torch.exp(-F.softplus(z) / cst)
        B = b * e
        value = -(m * A * B).sum(-1)
        if not derivatives:
            return value, None, None
        A1 = -A * dy / s2
        A2 = A * (dy**2 / s2**2 - 1 / s2)
        b1 = 0.5 * b * (1 - b)
        b2 = 0.25 * b * (1 - b) * (1 - 2 * b)
        sz = torch.sigmoid(z)
        e1 = -e * sz / cst
        e2 = e * (sz**2 / cst**2 - sz * (1 - sz) / cst)
        B1 = b1 * e + b * e1
        B2 = b2 * e + 2 * b1 * e1 + b * e2
        grad = {X: -(m * A * B1).sum(-1), Y: -(m * A1 * B).sum(-1)}
        hess = {
            (X, X): -(m * A * B2).sum(-1),
            (Y, Y): -(m * A2 * B).sum(-1),
            (X, Y): -(m * A1 * B1).sum(-1),
        }
        return value, grad, hess


class LaneChange(Feature):
    """``-(vy / SIGMA_VY)² Σ_k exp(-Δx² / 2 L_LC²)``: lateral motion near others."""

    name, group, default_weight = "lane_change", RG, 1.0
    components = (X, VY)
    SIGMA_VY = 2.0  # [m/s] lateral speed near others
    L_LC = 15.0  # [m] longitudinal reach of the lane-change consideration

    def evaluate(self, v, ctx, derivatives=True):
        # φ = -c vy² n(x), n = Σ_k m_k exp(-Δx²/2 L_LC²)
        L2 = self.L_LC**2
        dx = v.x[..., None] - ctx.neighbours[..., 0]
        ek = ctx.mask * torch.exp(-0.5 * dx**2 / L2)
        n0 = ek.sum(-1)
        c = 1.0 / self.SIGMA_VY**2
        value = -c * v.vy**2 * n0
        if not derivatives:
            return value, None, None
        n1 = -(ek * dx / L2).sum(-1)
        n2 = (ek * (dx**2 / L2**2 - 1 / L2)).sum(-1)
        grad = {VY: -2 * c * v.vy * n0, X: -c * v.vy**2 * n1}
        hess = {(VY, VY): -2 * c * n0, (X, VY): -2 * c * v.vy * n1, (X, X): -c * v.vy**2 * n2}
        return value, grad, hess


#: The registry: every reward feature, in the order of :data:`FEATURES` and of the F axis.
FEATURE_SPECS: tuple[Feature, ...] = (
    Effort(),
    Speed(),
    Accel(),
    Jerk(),
    Lateral(),
    Proximity(),
    Headway(),
    LaneChange(),
)


def check_features(features: Sequence[Feature]) -> tuple[Feature, ...]:
    """Validate a feature registry (unique names, groups in {0, 1, 2}, components in 0..7)."""
    features = tuple(features)
    names = [f.name for f in features]
    if not names or len(set(names)) != len(names) or not all(names):
        raise ValueError(f"features: names must be nonempty and unique, found {names}")
    for f in features:
        if f.group not in (R0, RI, RG):
            raise ValueError(f"feature {f.name!r}: group must be 0, 1 or 2, found {f.group}")
        if not f.components or not all(0 <= c < LOCAL_DIM for c in f.components):
            raise ValueError(f"feature {f.name!r}: components must be in 0..{LOCAL_DIM - 1}")
    return features


def feature_names(features: Sequence[Feature] = FEATURE_SPECS) -> tuple[str, ...]:
    """The names of a registry, in order."""
    return tuple(f.name for f in features)


def feature_groups(features: Sequence[Feature] = FEATURE_SPECS) -> dict[str, int]:
    """``{name: group}`` of a registry (0: R_0, 1: R_i, 2: R_g)."""
    return {f.name: f.group for f in features}


FEATURES = feature_names(FEATURE_SPECS)
GROUPS = feature_groups(FEATURE_SPECS)  # 0: R_0, 1: R_i, 2: R_g


def default_weights(features: Sequence[Feature] = FEATURE_SPECS) -> dict[str, float]:
    """Documented default feature weights θ (dimensionless; features are standardised).

    Each feature's ``default_weight``: effort 5 (R_0); speed 4, accel 1, jerk 0.25, lateral 1
    (R_i); proximity 6, headway 2, lane_change 1 (R_g).
    """
    return {f.name: float(f.default_weight) for f in features}


class _FeatureScale:
    """Read-only alias on :class:`RewardModel` of a feature's scale (e.g. ``SIGMA_V``)."""

    def __init__(self, feature: str, attr: str):
        self.feature, self.attr = feature, attr

    def __get__(self, obj, owner=None):
        features = FEATURE_SPECS if obj is None else obj.features
        for f in features:
            if f.name == self.feature:
                return getattr(f, self.attr)
        raise AttributeError(f"{self.attr}: the model has no feature {self.feature!r}")

    def __set__(self, obj, value):
        raise AttributeError(
            f"{self.attr} is a scale of the {self.feature!r} feature: set it on that Feature"
        )


# ---------------------------------------------------------------------------- derivatives
@dataclass
class RewardDerivatives:
    """Per-feature reward terms of N windows at actions ``u``.

    value : (N, F) feature sums ``Σ_t γ^t w_t φ_f`` (unweighted by θ)
    grad : (N, F, d) gradients w.r.t. u
    hess : (N, F, d, d) Hessians w.r.t. u
    u : (N, d) the actions they were evaluated at
    features : the feature registry of the F axis (default :data:`FEATURE_SPECS`)
    """

    value: torch.Tensor
    grad: torch.Tensor
    hess: torch.Tensor
    u: torch.Tensor
    features: tuple = field(default=FEATURE_SPECS, repr=False)

    def __getitem__(self, idx):
        return RewardDerivatives(
            self.value[idx], self.grad[idx], self.hess[idx], self.u[idx], self.features
        )

    def groups(self, weights: torch.Tensor):
        """Group sums with feature weights θ (F,): value (N, 3), grad (N, 3, d), hess (N, 3, d, d)."""
        G = group_matrix(weights, self.features)
        return (
            torch.einsum("gf,nf->ng", G, self.value),
            torch.einsum("gf,nfd->ngd", G, self.grad),
            torch.einsum("gf,nfde->ngde", G, self.hess),
        )


def group_matrix(
    weights: torch.Tensor, features: Sequence[Feature] = FEATURE_SPECS
) -> torch.Tensor:
    """The (3, F) matrix ``G`` with ``G[group(f), f] = θ_f``: feature sums (.., F) → group sums.

    Parameters
    ----------
    weights : (F,) feature weights θ in the order of ``features``.
    features : the feature registry (default :data:`FEATURE_SPECS`).
    """
    G = weights.new_zeros(3, len(features))
    for j, f in enumerate(features):
        G[f.group, j] = weights[j]
    return G




# ---------------------------------------------------------------------------- the model
@dataclass
class RewardModel:
    """The reward family ``R_α = R_0 + cos α R_i + sin α R_g`` with its weights.

    Parameters
    ----------
    weights : dict, optional
        Feature weights θ by name (see :data:`FEATURES`); missing names take
        :func:`default_weights`.
    gamma : float
        Discount γ ∈ (0, 1] per step (default 0.95).
    features : sequence of Feature, optional
        The feature registry (default :data:`FEATURE_SPECS`); the F axis of every output
        follows its order. :meth:`save` / :meth:`load` store only weights and γ, so a model
        with extra features is read back with ``RewardModel.from_dict(d, features=...)``.
    """

    # Read-only aliases of the features' standardisation scales (defined, with units, on the
    # Feature classes: Effort.A0 [m/s^2], Speed.SIGMA_V [m/s], ...).
    A0 = _FeatureScale("effort", "A0")
    SIGMA_V = _FeatureScale("speed", "SIGMA_V")
    SIGMA_A = _FeatureScale("accel", "SIGMA_A")
    SIGMA_J = _FeatureScale("jerk", "SIGMA_J")
    SIGMA_AY = _FeatureScale("lateral", "SIGMA_AY")
    SIGMA_VY = _FeatureScale("lane_change", "SIGMA_VY")
    D_X = _FeatureScale("proximity", "D_X")
    D_Y = _FeatureScale("proximity", "D_Y")
    LANE_SIGMA = _FeatureScale("headway", "LANE_SIGMA")
    TAU = _FeatureScale("headway", "TAU")
    S0 = _FeatureScale("headway", "S0")
    L_LC = _FeatureScale("lane_change", "L_LC")

    weights: dict = field(default_factory=dict)
    gamma: float = 0.95
    features: tuple = field(default=FEATURE_SPECS, repr=False)

    def __post_init__(self):
        self.features = check_features(self.features)
        names = self.feature_names
        unknown = set(self.weights) - set(names)
        if unknown:
            raise ValueError(
                f"RewardModel: unknown feature weights {sorted(unknown)}; known: {names}"
            )
        full = default_weights(self.features)
        full.update(self.weights)
        self.weights = full
        if not 0.0 < float(self.gamma) <= 1.0:
            raise ValueError(f"RewardModel: gamma must be in (0, 1], found {self.gamma}")

    @property
    def feature_names(self) -> tuple[str, ...]:
        """The names of the model's features (the F axis), e.g. :data:`FEATURES`."""
        return feature_names(self.features)

    @property
    def feature_groups(self) -> dict[str, int]:
        """``{name: group}`` of the model's features (0: R_0, 1: R_i, 2: R_g)."""
        return feature_groups(self.features)

    # ------------------------------------------------------------------ weights
    def weight_vector(self, dtype=torch.float64) -> torch.Tensor:
        """θ as an (F,) tensor in feature order (tensors keep their graph)."""
        vals = [self.weights[n] for n in self.feature_names]
        if any(isinstance(v, torch.Tensor) for v in vals):
            return torch.stack([torch.as_tensor(v, dtype=dtype) for v in vals])
        return torch.tensor(vals, dtype=dtype)

    def to_dict(self) -> dict:
        return {
            "weights": {k: float(v) for k, v in self.weights.items()},
            "gamma": float(self.gamma),
            "format": "svo-infer-reward/1",
        }

    @classmethod
    def from_dict(cls, d: dict, features: Sequence[Feature] = FEATURE_SPECS) -> RewardModel:
        if d.get("format") != "svo-infer-reward/1":
            raise ValueError(f"not an svo-infer reward file (format={d.get('format')!r})")
        return cls(weights=dict(d["weights"]), gamma=float(d["gamma"]), features=tuple(features))

    def save(self, path) -> None:
        """Write the model as JSON (no pickle)."""
        Path(path).write_text(json.dumps(self.to_dict(), indent=2))

    @classmethod
    def load(cls, path) -> RewardModel:
        """Read a reward JSON file (:meth:`save`, ``svo-infer fit-reward``); a file that is not
        one raises ``ValueError`` naming it and what is wrong."""
        path = Path(path)
        try:
            d = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}: not a JSON file ({exc})") from None
        try:
            if not isinstance(d, dict):
                raise ValueError("expected a JSON object")
            return cls.from_dict(d)
        except (KeyError, TypeError, ValueError) as exc:
            what = f"missing key {exc}" if isinstance(exc, KeyError) else str(exc)
            raise ValueError(f"{path}: {what}") from None

    # ------------------------------------------------------------------ structure
    @staticmethod
    def local_map(windows):
        """The affine map ``y_t = c_t + M_t u``: c (N, T, 8), M (T, 8, d)."""
        s0 = windows.states[:, 0]
        T = windows.horizon - 1
        d = 2 * T
        dt = windows.dt
        J = state_jacobian(T, dt, s0.dtype)  # (T, 4, d)
        M = s0.new_zeros(T, LOCAL_DIM, d)
        M[:, :4] = J
        for t in range(T):
            M[t, 4, 2 * t] = M[t, 5, 2 * t + 1] = 1.0
            if t > 0:
                M[t, 6, 2 * t - 2] = M[t, 7, 2 * t - 1] = 1.0
        c = s0.new_zeros(len(windows), T, LOCAL_DIM)
        c[:, :, :4] = free_response(s0, T, dt)
        c[:, 0, 6:] = windows.initial_accel
        return c, M

    def context(self, windows, dtype=torch.float64) -> FeatureContext:
        """The :class:`FeatureContext` of ``windows`` (built once per evaluation)."""
        return FeatureContext.from_windows(windows, dtype)

    def step_features(self, y: torch.Tensor, windows) -> torch.Tensor:
        """Per-step standardised feature values (N, T, F) at local variables ``y`` (N, T, 8).

        The value-only path of :meth:`Feature.evaluate` (differentiable by autograd w.r.t. y).
        """
        ctx = self.context(windows, y.dtype)
        v = LocalVariable(*y.unbind(-1))
        return torch.stack([f.evaluate(v, ctx, derivatives=False)[0] for f in self.features], -1)

    def step_discount(self, T: int, dtype=torch.float64, step_weights=None) -> torch.Tensor:
        """γ^t w_t, shape (T,) or (N, T) with step weights."""
        gamma = torch.as_tensor(self.gamma, dtype=dtype)
        disc = gamma ** torch.arange(T, dtype=dtype)
        return disc if step_weights is None else disc * step_weights

    def local_derivatives(self, y: torch.Tensor, windows):
        """Analytic per-step feature values, gradients and Hessians w.r.t. the local variable.

        Parameters
        ----------
        y : (N, T, 8) local variables ``y_t`` (see :class:`LocalVariable`).
        windows : Windows (N windows, T + 1 frames).

        Returns
        -------
        phi : (N, T, F) values; grad : (N, T, F, 8); hess : (N, T, F, 8, 8) (symmetric).
        """
        N, T = y.shape[:2]
        ctx = self.context(windows, y.dtype)
        v = LocalVariable(*y.unbind(-1))
        nF = len(self.features)
        phi = y.new_zeros(N, T, nF)
        g = y.new_zeros(N, T, nF, LOCAL_DIM)
        h = y.new_zeros(N, T, nF, LOCAL_DIM, LOCAL_DIM)
        for j, f in enumerate(self.features):
            value, grad, hess = f.evaluate(v, ctx)
            phi[..., j] = value
            _scatter(g[..., j, :], h[..., j, :, :], grad, hess)
        return phi, g, h


    def derivatives(
        self, windows, u: torch.Tensor | None = None, step_weights=None
    ) -> RewardDerivatives:
        """Value, gradient and Hessian of each feature sum w.r.t. ``u`` (analytic).

        Parameters
        ----------
        windows : Windows (N windows, H frames)
        u : (N, d) actions, default the demonstration ``windows.flat_actions()``.
        step_weights : (N, T) optional per-step weights w_t (temporal attention).

        Returns
        -------
        RewardDerivatives with value (N, F), grad (N, F, d), hess (N, F, d, d).
        """
        if u is None:
            u = windows.flat_actions()
        u = u.detach()
        c, M = self.local_map(windows)
        y = c + torch.einsum("tyd,nd->nty", M, u)
        phi, gy, hy = self.local_derivatives(y, windows)
        T = M.shape[0]
        disc = self.step_discount(T, u.dtype, step_weights)
        disc = disc.expand(len(windows), T) if disc.dim() == 1 else disc
        disc = disc.detach()
        value = torch.einsum("nt,ntf->nf", disc, phi)
        grad = torch.einsum("nt,tyd,ntfy->nfd", disc, M, gy)
        N = len(windows)
        if step_weights is None:
            quad = [j for j, f in enumerate(self.features) if f.quadratic]
            nonlin = [j for j, f in enumerate(self.features) if not f.quadratic]
            d = M.shape[-1]
            hessian = u.new_empty(N, len(self.features), d, d)
            if quad:
                # Quadratic features' Hessians do not depend on the data: map them once.
                hq = hy[0, :, quad] * disc[0, :, None, None, None]  # (T, Fq, 8, 8)
                hessian[:, quad] = torch.einsum("tyd,tfye->fde", M, torch.matmul(hq, M[:, None]))
            if nonlin:
                # the other features only involve the local components they declare
                comps = sorted(set().union(*(self.features[j].components for j in nonlin)))
                cidx = torch.tensor(comps)
                hn = (
                    hy[:, :, nonlin][..., cidx[:, None], cidx[None, :]]
                    * disc[:, :, None, None, None]
                )
                Mc = M[:, cidx]
                hessian[:, nonlin] = torch.einsum(
                    "tyd,ntfye->nfde", Mc, torch.matmul(hn, Mc[None, :, None])
                )
        else:
            hM = torch.matmul(
                hy * disc[:, :, None, None, None], M[None, :, None]
            )  # (N, T, F, 8, d)
            hessian = torch.einsum("tyd,ntfye->nfde", M, hM)
        return RewardDerivatives(
            value=value,
            grad=grad,
            hess=0.5 * (hessian + hessian.transpose(-1, -2)),
            u=u,
            features=self.features,
        )

    def angle_weights(self, alpha: torch.Tensor) -> torch.Tensor:
        """Per-window feature weights (N, F) of ``R_α``: θ_f times 1, cos α or sin α by group."""
        theta = self.weight_vector(alpha.dtype)
        coef = torch.stack([torch.ones_like(alpha), torch.cos(alpha), torch.sin(alpha)], -1)
        grp = torch.tensor([f.group for f in self.features])
        return theta[None, :] * coef[:, grp]

    def combined(self, windows, u: torch.Tensor, feature_weights: torch.Tensor, step_weights=None):
        """Value (N,), gradient (N, d) and Hessian (N, d, d) of ``Σ_f w_nf R_f`` at actions u.

        Same quantities as :meth:`derivatives` contracted with ``feature_weights`` (N, F) (e.g.
        :meth:`angle_weights`), but the features are combined in the 8-dim local space before
        the map to u — several times cheaper when only one combination is needed (Newton steps
        of the optimum-mode Laplace and of the simulator's planner).
        """
        c, M = self.local_map(windows)
        T, Y, d = M.shape
        N = len(windows)
        Mf = M.reshape(T * Y, d)
        y = c + (u @ Mf.T).reshape(N, T, Y)
        phi, gy, hy = self.local_derivatives(y, windows)
        disc = self.step_discount(T, u.dtype, step_weights)
        disc = disc.expand(N, T) if disc.dim() == 1 else disc
        wd = feature_weights[:, None, :] * disc[:, :, None]  # (N, T, F)
        value = (phi * wd).sum((1, 2))
        g = (gy * wd[..., None]).sum(2).reshape(N, T * Y) @ Mf
        hl = (hy * wd[..., None, None]).sum(2)  # (N, T, Y, Y)
        H = Mf.T @ torch.matmul(hl, M[None]).reshape(N, T * Y, d)
        return value, g, 0.5 * (H + H.transpose(-1, -2))

    def values(self, windows, u: torch.Tensor, step_weights=None) -> torch.Tensor:
        """Feature sums (N, F) at actions u (N, d), differentiable w.r.t. u and weights."""
        c, M = self.local_map(windows)
        y = c + torch.einsum("tyd,nd->nty", M, u)
        phi = self.step_features(y, windows)
        T = M.shape[0]
        disc = self.step_discount(T, u.dtype, step_weights)
        disc = disc.expand(len(windows), T) if disc.dim() == 1 else disc
        return torch.einsum("nt,ntf->nf", disc, phi)

    def reward(
        self, windows, u: torch.Tensor, alpha: torch.Tensor, step_weights=None
    ) -> torch.Tensor:
        """``R_α(u)`` (N,) for actions u (N, d) and angles alpha (N,)."""
        vals = self.values(windows, u, step_weights)
        G = group_matrix(self.weight_vector(u.dtype), self.features)
        groups = vals @ G.T  # (N, 3)
        return groups[:, 0] + torch.cos(alpha) * groups[:, 1] + torch.sin(alpha) * groups[:, 2]


def trig_combine(groups: torch.Tensor, alpha: torch.Tensor) -> torch.Tensor:
    """``g_0 + cos α g_i + sin α g_g`` for groups (N, 3, ...) and alpha (P, N) → (P, N, ...)."""
    extra = groups.dim() - 2
    ca = torch.cos(alpha).reshape(*alpha.shape, *([1] * extra))
    sa = torch.sin(alpha).reshape(*alpha.shape, *([1] * extra))
    return groups[:, 0] + ca * groups[:, 1] + sa * groups[:, 2]
