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
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import torch
import torch.nn.functional as F

from svo_infer.data.dynamics import free_response, state_jacobian

__all__ = [
    "FEATURES",
    "FEATURE_SETS",
    "FEATURE_SPECS",
    "GROUPS",
    "PAPER_FEATURES",
    "RESPONSE_FEATURES",
    "Clearance",
    "Feature",
    "FeatureContext",
    "FollowerBraking",
    "GapAhead",
    "LocalVariable",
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

    def take(self, idx, slots: int | None = None) -> FeatureContext:
        """The context of windows ``idx`` (rows gathered; e.g. one row per (α, window) element),
        optionally with only the first ``slots`` neighbour slots (exact when the others are
        absent in every gathered row: absent neighbours contribute exactly 0)."""
        k = slice(None) if slots is None else slice(0, int(slots))
        return FeatureContext(self.neighbours[idx][:, :, k], self.mask[idx][:, :, k], self.ego_size[idx],
                              self.neighbour_size[idx][:, k], self.half_length[idx][..., k],
                              self.half_width[idx][..., k], self.desired_speed[idx], self.dt)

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


# ------------------------------------------------------------------ response reward (R_g = others')
def _softplus(z: torch.Tensor) -> torch.Tensor:
    """``log(1 + e^z)`` whose autograd derivatives equal ``σ(z)``, ``σ(z)(1 - σ(z))`` in float64
    (torch's default switches to the identity above z = 20, where ``1 - σ(z)`` ≈ 2e-9)."""
    return F.softplus(z, threshold=40.0)


def _lane_weight(dy: torch.Tensor, sigma: float):
    """Smooth same-lane weight ``ω = exp(-Δy²/2σ²)`` and its first two derivatives in Δy."""
    s2 = sigma**2
    w = torch.exp(-0.5 * dy**2 / s2)
    return w, -w * dy / s2, w * (dy**2 / s2**2 - 1 / s2)


def _behind_gate(dx: torch.Tensor, half_length: torch.Tensor):
    """The C² gate ``β(Δx)`` that a neighbour is behind the ego, with its derivatives in Δx.

    ``β = S((Δx + ℓ) / 2ℓ)`` with ``ℓ = (L_e + L_k)/2`` [m] and ``S(t) = 6t⁵ - 15t⁴ + 10t³``
    on [0, 1] (0 below, 1 above): exactly 1 once the neighbour's front is behind the ego's
    rear (Δx ≥ ℓ), exactly 0 once its rear is ahead of the ego's front (Δx ≤ -ℓ), monotone
    over the overlap in between (0.5 with the centres level); ``1 - β`` is the ahead gate.
    Unlike a logistic gate it has no tail, so a saturated response is neither leaked to
    leaders nor made non-monotone in the gap to a follower.
    """
    width = (2 * half_length).clamp_min(1.0)  # [m]
    t = ((dx + half_length) / width).clamp(0.0, 1.0)
    g = t**3 * (10 - 15 * t + 6 * t**2)
    g1 = 30 * t**2 * (1 - t) ** 2 / width
    g2 = 60 * t * (1 - t) * (1 - 2 * t) / width**2
    return g, g1, g2


def _lane_sum(m, lane, P):
    """``φ = -Σ_k m_k ω(Δy) P(Δx, vx)`` with its derivatives in (x, y, vx).

    ``lane = (ω, ω_y, ω_yy)``; ``P = (P, P_x, P_v, P_xx, P_xv, P_vv)``, each (N, T, K).
    """
    w, w1, w2 = lane
    p, px, pv, pxx, pxv, pvv = P
    mw, mw1 = m * w, m * w1
    grad = {X: -(mw * px).sum(-1), Y: -(mw1 * p).sum(-1), VX: -(mw * pv).sum(-1)}
    hess = {
        (X, X): -(mw * pxx).sum(-1),
        (Y, Y): -(m * w2 * p).sum(-1),
        (VX, VX): -(mw * pvv).sum(-1),
        (X, Y): -(mw1 * px).sum(-1),
        (X, VX): -(mw * pxv).sum(-1),
        (Y, VX): -(mw1 * pv).sum(-1),
    }
    return grad, hess


class GapAhead(Feature):
    r"""``-Σ_k ω(Δy) (1 - β(Δx)) exp(-gap / (TAU_E vx⁺ + S0_E))``: the driver's own headway.

    The time headway the ego keeps to the car(s) ahead in the lane it occupies or enters, as
    its *own* interest (R_i): ``gap = softplus(-Δx - (L_e + L_k)/2)`` [m] is the smoothed
    bumper gap from the ego's front to the leader's rear, ``vx⁺ = softplus(vx)`` [m/s] the
    ego's speed, ``ω(Δy) = exp(-Δy²/2 LANE_SIGMA²)`` the same-lane weight of
    :class:`Headway` and ``1 - β`` the ahead gate (:func:`_behind_gate`: exactly 1 for a
    neighbour wholly ahead, exactly 0 for one wholly behind). Depends on x, y, vx. Each term
    is in (0, 1]: 1 at contact, ``e^{-1}`` at the desired gap ``TAU_E vx + S0_E``; with
    ``R_i`` it makes keeping a gap ahead, and braking in a queue, self-interested.
    """

    name, group, default_weight = "gap_ahead", RI, 2.0
    components = (X, Y, VX)
    LANE_SIGMA = 1.5  # [m] lateral width of the same-lane weight
    TAU_E = 1.5  # [s] the ego's desired time headway
    S0_E = 2.0  # [m] the ego's standstill gap

    def evaluate(self, v, ctx, derivatives=True):
        m = ctx.mask
        dx, dy = ctx.offsets(v)
        lane = _lane_weight(dy, self.LANE_SIGMA)
        g, g1, g2 = _behind_gate(dx, ctx.half_length)
        b, b1, b2 = 1 - g, -g1, -g2  # the ahead gate and its derivatives in x
        z = -dx - ctx.half_length
        gap = _softplus(z)
        vp = _softplus(v.vx)[..., None]
        c = self.TAU_E * vp + self.S0_E  # (N, T, 1) [m]
        e = torch.exp(-gap / c)
        value = -(m * lane[0] * b * e).sum(-1)
        if not derivatives:
            return value, None, None
        sz = torch.sigmoid(z)
        q1, q2 = -sz, sz * (1 - sz)  # d gap / dx, d² gap / dx²
        sv = torch.sigmoid(v.vx)[..., None]
        c1, c2 = self.TAU_E * sv, self.TAU_E * sv * (1 - sv)  # dc/dvx, d²c/dvx²
        # e = exp(-r), r = gap / c
        rx, rv = q1 / c, -gap * c1 / c**2
        rxx, rxv = q2 / c, -q1 * c1 / c**2
        rvv = -gap * (c2 / c**2 - 2 * c1**2 / c**3)
        ex, ev = -e * rx, -e * rv
        exx, exv, evv = e * (rx**2 - rxx), e * (rx * rv - rxv), e * (rv**2 - rvv)
        P = (b * e, b1 * e + b * ex, b * ev, b2 * e + 2 * b1 * ex + b * exx, b1 * ev + b * exv,
             b * evv)  # fmt: skip
        return (value, *_lane_sum(m, lane, P))


class FollowerBraking(Feature):
    r"""``-Σ_k ω(Δy) β(Δx) (a_k / A_RESP)²``: the braking the ego's plan imposes on followers.

    The neighbours' own utility (R_g) under an IDM response (Treiber, Hennecke & Helbing
    2000; in the spirit of Schwarting et al., PNAS 2019): each neighbour k behind the ego
    (the C² gate ``β``, :func:`_behind_gate`) in the lane the ego occupies or enters
    (``ω(Δy) = exp(-Δy²/2 LANE_SIGMA²)``) responds to the ego's planned state at step t with
    the IDM interaction term

    .. math::

        a_{int,k} = -A_{MAX} (s^*_k / s_k)^2, \qquad
        s^*_k = S0 + \operatorname{softplus}\big(v_k T + v_k (v_k - v_x) / (2\sqrt{A_{MAX} B})\big),
        \qquad s_k = \operatorname{softplus}(Δx - (L_e + L_k)/2)

    (``v_k = softplus(vx_k)`` the follower's observed speed [m/s], ``v_x`` the ego's planned
    speed, ``s_k`` [m] the smoothed bumper gap from the follower's front to the ego's rear,
    floored at ``S_FLOOR``; the softplus in ``s*`` is IDM's ``max(0, ·)``), saturated smoothly
    at the follower's braking capability, ``a_k = B_MAX tanh(a_int,k / B_MAX)`` [m/s²].

    It is evaluated at the follower's observed state (a one-step response: the follower is
    not re-simulated), so the feature stays a function of the step's local variable
    (x, y, vx) and ``R_α`` stays linear in (cos α, sin α). IDM itself is unbounded as the gap
    closes; the saturation bounds the feature (≥ -(B_MAX / A_RESP)² = -16 per neighbour) and
    its curvature, which is what keeps ``-H(α)`` positive definite: the default weight is
    chosen so that ``θ (B_MAX / A_RESP)² = 4``. Leaders are not affected in IDM (``β = 0``).
    A follower at its IDM equilibrium gap (``s = s*``, no closing speed) gives
    ``(B_MAX tanh(A_MAX / B_MAX) / A_RESP)²`` ≈ 0.247.
    """

    name, group, default_weight = "follower_braking", RG, 0.25
    components = (X, Y, VX)
    LANE_SIGMA = 1.5  # [m] lateral width of the same-lane weight
    A_MAX = 1.0  # [m/s^2] IDM maximum acceleration of the follower
    B = 1.5  # [m/s^2] IDM comfortable deceleration
    T = 1.5  # [s] IDM desired time headway of the follower
    S0 = 2.0  # [m] IDM standstill gap
    B_MAX = 8.0  # [m/s^2] the follower's braking capability (saturation of the response)
    A_RESP = 2.0  # [m/s^2] standardisation scale of the imposed braking
    S_FLOOR = 1e-3  # [m] floor of the gap s (the response is saturated there to machine precision)

    def evaluate(self, v, ctx, derivatives=True):
        m = ctx.mask
        dx, dy = ctx.offsets(v)
        lane = _lane_weight(dy, self.LANE_SIGMA)
        b, b1, b2 = _behind_gate(dx, ctx.half_length)
        z = dx - ctx.half_length
        s = _softplus(z).clamp_min(self.S_FLOOR)  # (N, T, K) [m]
        vk = _softplus(ctx.neighbours[..., 2])  # (N, T, K) [m/s]
        k1 = -vk / (2 * math.sqrt(self.A_MAX * self.B))  # dp/dvx [s]
        p = vk * self.T + vk * (vk - v.vx[..., None]) / (2 * math.sqrt(self.A_MAX * self.B))
        ss = self.S0 + _softplus(p)  # s* [m]
        q = (ss / s) ** 2  # |a_int| / A_MAX
        kappa = self.A_MAX / self.B_MAX
        C = (self.B_MAX / self.A_RESP) ** 2
        t = torch.tanh(kappa * q)
        H = C * t**2  # (a_k / A_RESP)²
        value = -(m * lane[0] * b * H).sum(-1)
        if not derivatives:
            return value, None, None
        sech2 = 1 - t**2
        h1 = 2 * C * kappa * t * sech2  # dH/dq
        h2 = 2 * C * kappa**2 * sech2 * (1 - 3 * t**2)  # d²H/dq²
        sz = torch.sigmoid(z)
        free = (_softplus(z) > self.S_FLOOR).to(s.dtype)
        s1, s2 = free * sz, free * sz * (1 - sz)  # ds/dx, d²s/dx²
        sp = torch.sigmoid(p)
        ss1, ss2 = sp * k1, sp * (1 - sp) * k1**2  # ds*/dvx, d²s*/dvx²
        qx = -2 * ss**2 * s1 / s**3
        qxx = 6 * ss**2 * s1**2 / s**4 - 2 * ss**2 * s2 / s**3
        qv = 2 * ss * ss1 / s**2
        qvv = 2 * (ss1**2 + ss * ss2) / s**2
        qxv = -4 * ss * ss1 * s1 / s**3
        Hx, Hv = h1 * qx, h1 * qv
        Hxx, Hxv, Hvv = h2 * qx**2 + h1 * qxx, h2 * qx * qv + h1 * qxv, h2 * qv**2 + h1 * qvv
        P = (b * H, b1 * H + b * Hx, b * Hv, b2 * H + 2 * b1 * Hx + b * Hxx, b1 * Hv + b * Hxv,
             b * Hvv)  # fmt: skip
        return (value, *_lane_sum(m, lane, P))


class Clearance(Proximity):
    """``-Σ_k exp(-Δx²/2ℓx² - Δy²/2ℓy²)`` as an α-independent safety term (R_0).

    The :class:`Proximity` bump (same scales ``D_X`` [m], ``D_Y`` [m], default weight 6) in the
    response reward: keeping clear of a collision protects the ego and the neighbour alike,
    so it is neither the ego's own interest alone (R_i) nor others' (R_g), and caution reads
    as neither prosociality nor individualism.
    """

    name, group, default_weight = "clearance", R0, 6.0


#: The paper's reward (the default registry): R_g holds the ego's own margins to neighbours
#: frozen at their observed states.
PAPER_FEATURES: tuple[Feature, ...] = (
    Effort(),
    Speed(),
    Accel(),
    Jerk(),
    Lateral(),
    Proximity(),
    Headway(),
    LaneChange(),
)

#: The response reward (:meth:`RewardModel.response`): R_g is the followers' IDM braking under
#: the ego's plan, the ego's own headway is in R_i and collision clearance in R_0.
RESPONSE_FEATURES: tuple[Feature, ...] = (
    Effort(),
    Speed(),
    Accel(),
    Jerk(),
    Lateral(),
    Clearance(),
    GapAhead(),
    FollowerBraking(),
)

#: The registry: every reward feature, in the order of :data:`FEATURES` and of the F axis.
FEATURE_SPECS: tuple[Feature, ...] = PAPER_FEATURES

#: The named feature sets, by the name a saved model records (``"features"`` key).
FEATURE_SETS: dict[str, tuple[Feature, ...]] = {
    "paper": PAPER_FEATURES,
    "response": RESPONSE_FEATURES,
}


def feature_set_name(features: Sequence[Feature]) -> str | None:
    """The name in :data:`FEATURE_SETS` of a registry equal to ``features``, else None."""
    features = tuple(features)
    for name, specs in FEATURE_SETS.items():
        if features == specs:
            return name
    return None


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
    (R_i); proximity 6, headway 2, lane_change 1 (R_g). In :data:`RESPONSE_FEATURES`:
    clearance 6 (R_0), gap_ahead 2 (R_i), follower_braking 0.25 (R_g).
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
        The feature registry (default :data:`FEATURE_SPECS`, the paper's); the F axis of
        every output follows its order. :data:`RESPONSE_FEATURES` (or :meth:`response`) gives
        the response reward. :meth:`save` records the set's name (``"paper"``,
        ``"response"``, or ``"custom"``) and its feature names; :meth:`load` rebuilds a named
        set, a custom one is read back with ``RewardModel.from_dict(d, features=...)``.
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

    @classmethod
    def paper(cls, **kw) -> RewardModel:
        """The paper's reward (:data:`PAPER_FEATURES`, the default); ``kw`` as for the class."""
        return cls(features=PAPER_FEATURES, **kw)

    @classmethod
    def response(cls, **kw) -> RewardModel:
        """The response reward (:data:`RESPONSE_FEATURES`): R_g is the followers' IDM braking.

        ``kw`` (``weights``, ``gamma``) as for the class; see :class:`FollowerBraking`,
        :class:`GapAhead` and :class:`Clearance`.
        """
        return cls(features=RESPONSE_FEATURES, **kw)

    @property
    def feature_set(self) -> str:
        """The name of the model's feature set in :data:`FEATURE_SETS`, or ``"custom"``."""
        return feature_set_name(self.features) or "custom"

    def to_dict(self) -> dict:
        """JSON-serialisable description: weights, γ, the feature set's name and feature names."""
        return {
            "weights": {k: float(v) for k, v in self.weights.items()},
            "gamma": float(self.gamma),
            "features": self.feature_set,
            "feature_names": list(self.feature_names),
            "format": "svo-infer-reward/1",
        }

    @classmethod
    def from_dict(cls, d: dict, features: Sequence[Feature] | None = None) -> RewardModel:
        """The model of :meth:`to_dict`'s output ``d``.

        Parameters
        ----------
        d : dict
            ``weights``, ``gamma``, ``format`` and, since the response reward, ``features``
            (a name in :data:`FEATURE_SETS` or ``"custom"``) and ``feature_names``; a dict
            without ``features`` (older files) is the paper set.
        features : sequence of Feature, optional
            The registry to rebuild with; needed only for a ``"custom"`` set. Where ``d``
            records feature names, they must be those of this registry.
        """
        if d.get("format") != "svo-infer-reward/1":
            raise ValueError(f"not an svo-infer reward file (format={d.get('format')!r})")
        recorded = d.get("feature_names")
        if features is None:
            key = d.get("features", "paper")
            if key not in FEATURE_SETS:
                raise ValueError(
                    f"unknown feature set {key!r} (named sets: {sorted(FEATURE_SETS)}); "
                    f"pass the registry as features= (feature names {recorded})"
                )
            features = FEATURE_SETS[key]
        features = tuple(features)
        if recorded is not None and list(recorded) != list(feature_names(features)):
            raise ValueError(
                f"the file records features {list(recorded)}, the registry has "
                f"{list(feature_names(features))}"
            )
        return cls(weights=dict(d["weights"]), gamma=float(d["gamma"]), features=features)

    def save(self, path) -> None:
        """Write the model as JSON (no pickle)."""
        Path(path).write_text(json.dumps(self.to_dict(), indent=2))

    @classmethod
    def load(cls, path) -> RewardModel:
        """Read a reward JSON file (:meth:`save`, ``svo-infer fit-reward``); a file that is not
        one raises ``ValueError`` naming it and what is wrong. The feature set is the one the
        file names (``"features"``; files without the key are the paper set)."""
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

    def combined(self, windows, u: torch.Tensor, feature_weights: torch.Tensor, step_weights=None,
                 features=None, derivatives: bool = True):
        """Value (N,), gradient (N, d) and Hessian (N, d, d) of ``Σ_f w_nf R_f`` at actions u.

        Same quantities as :meth:`derivatives` contracted with ``feature_weights`` (N, F) (e.g.
        :meth:`angle_weights`), but the features are combined in the local space before the map
        to u, and no per-feature gradient or Hessian is ever formed: each feature's sparse
        local entries are added, weighted, into one (N, T, C, C) local Hessian over only the C
        local components the selected features use — several times cheaper when only one
        combination is needed (Newton steps of the optimum-mode Laplace and of the
        simulator's planner).

        Parameters
        ----------
        windows : Windows (N windows).
        u : (N, d) actions [m/s²].
        feature_weights : (N, F) weights of every feature of the registry.
        step_weights : (N, T) optional per-step weights w_t.
        features : sequence of int, optional — indices of the features to include (default
            all); the others are left out of the sum.
        derivatives : bool — False returns (value, None, None).
        """
        c, M = self.local_map(windows)
        T = M.shape[0]
        disc = self.step_discount(T, u.dtype, step_weights)
        disc = disc.expand(len(windows), T) if disc.dim() == 1 else disc
        return self.combined_at(self.context(windows, u.dtype), c, M, u, feature_weights, disc,
                                features=features, derivatives=derivatives)

    def combined_at(self, ctx: FeatureContext, c: torch.Tensor, M: torch.Tensor, u: torch.Tensor,
                    feature_weights: torch.Tensor, disc: torch.Tensor, features=None,
                    derivatives: bool = True):
        """:meth:`combined` on a prebuilt context: ``ctx`` (B rows), ``c`` (B, T, 8) and ``M``
        (T, 8, d) of :meth:`local_map`, ``disc`` (B, T) the step discounts γ^t w_t, ``u`` (B, d),
        ``feature_weights`` (B, F). Used by the optimum expansion's Newton solve, which evaluates
        many (α, window) elements on contexts gathered once per block."""
        B, T = c.shape[:2]
        d = M.shape[-1]
        sel = range(len(self.features)) if features is None else list(features)
        v = LocalVariable(*(c + (u @ M.reshape(T * LOCAL_DIM, d).T).reshape(B, T, LOCAL_DIM)).unbind(-1))
        value = u.new_zeros(B)
        if not derivatives:
            for j in sel:
                phi = self.features[j].evaluate(v, ctx, derivatives=False)[0]
                value = value + (phi * disc * feature_weights[:, j, None]).sum(-1)
            return value, None, None
        grads: dict = {}
        hess: dict = {}
        for j in sel:
            phi, gr, he = self.features[j].evaluate(v, ctx)
            wd = disc * feature_weights[:, j, None]  # (B, T)
            value = value + (phi * wd).sum(-1)
            for a, val in gr.items():
                grads[a] = grads[a] + wd * val if a in grads else wd * val
            for ab, val in he.items():
                ab = (min(ab), max(ab))
                hess[ab] = hess[ab] + wd * val if ab in hess else wd * val
        if not grads and not hess:
            return value, u.new_zeros(B, d), u.new_zeros(B, d, d)
        comps = sorted(grads)
        G = torch.stack([grads[a].expand(B, T) for a in comps], -1)  # (B, T, C)
        g = G.reshape(B, -1) @ M[:, comps].reshape(-1, d)
        # H = Σ_t Σ_(a≤b) h_t,ab (m_ta m_tbᵀ + m_tb m_taᵀ [a≠b]): matrix products over the whole
        # block, one per set of pairs that touch the same entries of H (in the road frame x, vx
        # move only with ax and y, vy only with ay, so most products would multiply zeros)
        H = u.new_zeros(B, d * d)
        for pairs, cols, K in _hessian_map(M, tuple(sorted(hess))):
            Hp = torch.stack([hess[ab].expand(B, T) for ab in pairs], -1).reshape(B, -1)  # (B, T·pairs)
            if cols is None:
                H += Hp @ K
            else:
                H[:, cols] += Hp @ K
        return value, g, H.reshape(B, d, d)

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


def _hessian_map(M: torch.Tensor, pairs: tuple):
    """The linear map from the local Hessian entries of ``pairs`` [(a, b), a ≤ b] at every step to
    the Hessian in u (flattened, d²), split into groups of pairs with the same nonzero columns.

    Returns [(pairs of the group, columns (None: all) , K (T·|group|, |columns|))], K rows ordered
    (t, pair) to match a (B, T, |group|) table of entries."""
    T, _, d = M.shape
    maps = []
    for a, b in pairs:
        K = M[:, a, :, None] * M[:, b, None, :]
        if a != b:
            K = K + M[:, b, :, None] * M[:, a, None, :]
        maps.append(K.reshape(T, d * d))
    groups: dict = {}
    for p, K in zip(pairs, maps, strict=True):
        key = tuple(torch.nonzero((K != 0).any(0))[:, 0].tolist())
        groups.setdefault(key, []).append((p, K))
    out = []
    for key, members in groups.items():
        cols = torch.tensor(key, dtype=torch.long)
        K = torch.stack([k for _, k in members], 1)  # (T, |group|, d²)
        full = len(key) == d * d
        K = K.reshape(T * len(members), d * d)
        out.append(([p for p, _ in members], None if full else cols, K if full else K[:, cols].contiguous()))
    return out


def trig_combine(groups: torch.Tensor, alpha: torch.Tensor) -> torch.Tensor:
    """``g_0 + cos α g_i + sin α g_g`` for groups (N, 3, ...) and alpha (P, N) → (P, N, ...)."""
    extra = groups.dim() - 2
    ca = torch.cos(alpha).reshape(*alpha.shape, *([1] * extra))
    sa = torch.sin(alpha).reshape(*alpha.shape, *([1] * extra))
    return groups[:, 0] + ca * groups[:, 1] + sa * groups[:, 2]
