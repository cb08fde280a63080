"""The features of the ego's relation to its neighbours, held at their observed states.

The paper's R_g (:class:`Proximity`, :class:`Headway`, :class:`LaneChange`: the ego's own
margins to others) and the response reward's (:class:`Clearance` in R_0, :class:`GapAhead` in
R_i, :class:`FollowerBraking` in R_g: the followers' IDM braking under the ego's plan), with the
smooth same-lane weight and behind gate they share.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from svo_infer.model.reward.features import R0, RG, RI, VX, VY, Feature, X, Y

__all__ = ["Proximity", "Headway", "LaneChange", "GapAhead", "FollowerBraking", "Clearance"]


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


_BEHIND_MEMO: list = [None]  # the last (v.x, neighbours, half lengths) and their Δx, behind gate


def _behind_at(v, ctx):
    """``Δx`` (N, T, K) [m] and the behind gate ``(β, β', β'')`` of :func:`_behind_gate` at the
    planned x: :class:`FollowerBraking` and :class:`GapAhead` evaluated at the same point share
    them (a one-entry memo on the identity and version of the tensors, held until the next point;
    not used when x carries a gradient)."""
    key = (v.x, ctx.neighbours, ctx.half_length)
    versions = tuple(t._version for t in key)  # (in-place changes since)
    memo = _BEHIND_MEMO[0]
    if memo is not None and all(a is b for a, b in zip(memo[0], key, strict=True)) and memo[1] == versions:
        return memo[2], memo[3]
    dx = v.x[..., None] - ctx.neighbours[..., 0]
    gate = _behind_gate(dx, ctx.half_length)
    _BEHIND_MEMO[0] = None if v.x.requires_grad else (key, versions, dx, gate)
    return dx, gate


_COMPACT_BELOW = 0.6  # a gated term is evaluated on its active entries only below this fraction of them


class _Pairs:
    """The (row, step, neighbour) entries (N, T, K) where a gated term can be nonzero.

    A term whose gate has compact support (:func:`_behind_gate` and its complement are exactly 0,
    with their derivatives, on one side; absent neighbours have mask 0) is exactly 0 elsewhere:
    where fewer than :data:`_COMPACT_BELOW` of the entries are active, :meth:`take` gathers the
    inputs at the active entries (1-D) and :meth:`sum` adds the terms back per (row, step);
    otherwise both are the dense identity and ``sum(-1)`` (the same numbers up to the order of
    the additions)."""

    def __init__(self, active: torch.Tensor):
        self.shape = active.shape
        n = int(active.sum())
        self.idx = None
        if n < _COMPACT_BELOW * active.numel():
            self.idx = torch.nonzero(active.reshape(-1))[:, 0]  # into (N·T·K)
            N, T, K = self.shape
            self.row = self.idx // K  # into (N·T): the (row, step)
            self.nk = (self.idx // (T * K)) * K + self.idx % K  # into (N·1·K)

    def take(self, *arrays):
        """The arrays (each (N, T, K), (N, T, 1) or (N, 1, K)) at the active entries."""
        if self.idx is None:
            return arrays
        N, T, K = self.shape
        flat = {(N, T, K): self.idx, (N, T, 1): self.row, (N, 1, K): self.nk}
        out = []
        for a in arrays:
            if tuple(a.shape) in flat:
                out.append(a.reshape(-1).index_select(0, flat[tuple(a.shape)]))
            else:
                out.append(a.expand(N, T, K).reshape(-1).index_select(0, self.idx))
        return tuple(out)

    def sum(self, *terms):
        """Σ_k of each term: (N, T) each."""
        return self.sum_products(tuple((t,) for t in terms))

    def sum_products(self, factors):
        """Σ_k of each product of ``factors`` (a tuple of tuples of arrays): (N, T) each; the
        compact products are written into one table and added per (row, step) at once."""
        if self.idx is None:
            out = []
            for f in factors:
                t = f[0]
                for g in f[1:]:
                    t = t * g
                out.append(t.sum(-1))
            return tuple(out)
        N, T, _ = self.shape
        buf = torch.empty(len(factors), len(self.idx), dtype=factors[0][0].dtype)
        for j, f in enumerate(factors):
            if len(f) == 1:
                buf[j] = f[0]
            elif len(f) == 2:
                torch.mul(f[0], f[1], out=buf[j])
            else:
                torch.mul(f[0], f[1], out=buf[j])
                for g in f[2:]:
                    buf[j].mul_(g)
        out = buf.new_zeros(len(factors), N * T).index_add_(1, self.row, buf)
        return out.reshape(len(factors), N, T).unbind(0)


def _lane_sum(m, lane, P, pairs: _Pairs):
    """``φ = -Σ_k m_k ω(Δy) P(Δx, vx)`` with its derivatives in (x, y, vx): (value, grad, hess).

    ``lane = (ω, ω_y, ω_yy)``; ``P = (P, P_x, P_v, P_xx, P_xv, P_vv)``, each (N, T, K), or at
    the active entries of ``pairs``.
    """
    w, w1, w2 = lane
    p, px, pv, pxx, pxv, pvv = P
    mw, mw1 = m * w, m * w1
    factors = ((mw, p), (mw, px), (mw1, p), (mw, pv), (mw, pxx), (m, w2, p), (mw, pvv), (mw1, px), (mw, pxv),
               (mw1, pv))
    sums = [-t for t in pairs.sum_products(factors)]
    value, gx, gy, gv, hxx, hyy, hvv, hxy, hxv, hyv = sums
    grad = {X: gx, Y: gy, VX: gv}
    hess = {(X, X): hxx, (Y, Y): hyy, (VX, VX): hvv, (X, Y): hxy, (X, VX): hxv, (Y, VX): hyv}
    return value, grad, hess


def _braking_response(s, ss, a_max: float, b_max: float, a_resp: float):
    """The saturated IDM braking of a follower at gap ``s`` [m] with desired gap ``ss`` (s*) [m]:
    ``H = (B_MAX tanh(A_MAX q / B_MAX) / A_RESP)²``, ``q = (s*/s)²`` (|a_int| / A_MAX), and
    ``dH/dq``, ``d²H/dq²``; all (N, T, K)."""
    q = (ss / s) ** 2
    kappa = a_max / b_max
    C = (b_max / a_resp) ** 2
    t = torch.tanh(kappa * q)
    sech2 = 1 - t**2
    return C * t**2, 2 * C * kappa * t * sech2, 2 * C * kappa**2 * sech2 * (1 - 3 * t**2)


def _braking_terms(gate, H, h1, h2, s, ss, s1, s2, ss1, ss2):
    """``P = (γH, ∂x, ∂vx, ∂xx, ∂xvx, ∂vxvx)`` of a gated braking term ``γ(x) H(q(s(x), s*(vx)))``
    for :func:`_lane_sum`: gate ``(γ, γ', γ'')`` in x, H and its q-derivatives from
    :func:`_braking_response`, the gap's x-derivatives ``s1, s2`` and s*'s vx-derivatives
    ``ss1, ss2``."""
    g, g1, g2 = gate
    qx = -2 * ss**2 * s1 / s**3
    qxx = 6 * ss**2 * s1**2 / s**4 - 2 * ss**2 * s2 / s**3
    qv = 2 * ss * ss1 / s**2
    qvv = 2 * (ss1**2 + ss * ss2) / s**2
    qxv = -4 * ss * ss1 * s1 / s**3
    Hx, Hv = h1 * qx, h1 * qv
    Hxx, Hxv, Hvv = h2 * qx**2 + h1 * qxx, h2 * qx * qv + h1 * qxv, h2 * qv**2 + h1 * qvv
    return (g * H, g1 * H + g * Hx, g * Hv, g2 * H + 2 * g1 * Hx + g * Hxx, g1 * Hv + g * Hxv, g * Hvv)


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
        dx, gate = _behind_at(v, ctx)
        pairs = _Pairs((ctx.mask > 0) & (gate[0] < 1))  # (the ahead gate 1 - β is exactly 0 where β = 1)
        m, dx, dy, hl, vx = pairs.take(ctx.mask, dx, v.y[..., None] - ctx.neighbours[..., 1], ctx.half_length,
                                       v.vx[..., None])
        g, g1, g2 = pairs.take(*gate)
        lane = _lane_weight(dy, self.LANE_SIGMA)
        b, b1, b2 = 1 - g, -g1, -g2  # the ahead gate and its derivatives in x
        z = -dx - hl
        gap = _softplus(z)
        vp = _softplus(vx)
        c = self.TAU_E * vp + self.S0_E  # [m]
        e = torch.exp(-gap / c)
        if not derivatives:
            return -pairs.sum(m * lane[0] * b * e)[0], None, None
        sz = torch.sigmoid(z)
        q1, q2 = -sz, sz * (1 - sz)  # d gap / dx, d² gap / dx²
        sv = torch.sigmoid(vx)
        c1, c2 = self.TAU_E * sv, self.TAU_E * sv * (1 - sv)  # dc/dvx, d²c/dvx²
        # e = exp(-r), r = gap / c
        rx, rv = q1 / c, -gap * c1 / c**2
        rxx, rxv = q2 / c, -q1 * c1 / c**2
        rvv = -gap * (c2 / c**2 - 2 * c1**2 / c**3)
        ex, ev = -e * rx, -e * rv
        exx, exv, evv = e * (rx**2 - rxx), e * (rx * rv - rxv), e * (rv**2 - rvv)
        P = (b * e, b1 * e + b * ex, b * ev, b2 * e + 2 * b1 * ex + b * exx, b1 * ev + b * exv,
             b * evv)  # fmt: skip
        return _lane_sum(m, lane, P, pairs)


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
        dx, gate = _behind_at(v, ctx)
        pairs = _Pairs((ctx.mask > 0) & (gate[0] > 0))  # (β and its derivatives are exactly 0 where β = 0)
        m, dx, dy, hl, vkx, vx = pairs.take(ctx.mask, dx, v.y[..., None] - ctx.neighbours[..., 1], ctx.half_length,
                                            ctx.neighbours[..., 2], v.vx[..., None])
        b, b1, b2 = pairs.take(*gate)
        lane = _lane_weight(dy, self.LANE_SIGMA)
        z = dx - hl
        s = _softplus(z).clamp_min(self.S_FLOOR)  # [m]
        vk = _softplus(vkx)  # [m/s]
        k1 = -vk / (2 * math.sqrt(self.A_MAX * self.B))  # dp/dvx [s]
        p = vk * self.T + vk * (vk - vx) / (2 * math.sqrt(self.A_MAX * self.B))
        ss = self.S0 + _softplus(p)  # s* [m]
        H, h1, h2 = _braking_response(s, ss, self.A_MAX, self.B_MAX, self.A_RESP)  # H = (a_k / A_RESP)²
        if not derivatives:
            return -pairs.sum(m * lane[0] * b * H)[0], None, None
        sz = torch.sigmoid(z)
        free = (_softplus(z) > self.S_FLOOR).to(s.dtype)
        s1, s2 = free * sz, free * sz * (1 - sz)  # ds/dx, d²s/dx²
        sp = torch.sigmoid(p)
        ss1, ss2 = sp * k1, sp * (1 - sp) * k1**2  # ds*/dvx, d²s*/dvx²
        P = _braking_terms((b, b1, b2), H, h1, h2, s, ss, s1, s2, ss1, ss2)
        return _lane_sum(m, lane, P, pairs)


class Clearance(Proximity):
    """``-Σ_k exp(-Δx²/2ℓx² - Δy²/2ℓy²)`` as an α-independent safety term (R_0).

    The :class:`Proximity` bump (same scales ``D_X`` [m], ``D_Y`` [m], default weight 6) in the
    response reward: keeping clear of a collision protects the ego and the neighbour alike,
    so it is neither the ego's own interest alone (R_i) nor others' (R_g), and caution reads
    as neither prosociality nor individualism.
    """

    name, group, default_weight = "clearance", R0, 6.0
