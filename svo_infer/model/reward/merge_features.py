r"""The merger's side of a merge in the response reward's R_g: :class:`MergerGap`.

A lag driver's social act in a merge is opening a gap for the vehicle that is changing into
its lane ahead of or beside it. :class:`~svo_infer.model.reward.FollowerBraking` scores only
the braking the ego's plan imposes on its followers, so a lag driver who yields (brakes)
reads as antisocial to them and never as social to the merger; :class:`MergerGap` scores the
merger's lane-change feasibility under the ego's plan (MOBIL's safety criterion for the
merger, Kesting, Treiber & Helbing 2007), so that yielding raises R_g.
"""

from __future__ import annotations

import math

import torch

from svo_infer.model.reward.features import RG, VX, Feature, X, Y
from svo_infer.model.reward.neighbour_features import (
    _behind_gate,
    _braking_response,
    _braking_terms,
    _lane_sum,
    _lane_weight,
    _Pairs,
    _softplus,
)

__all__ = ["MergerGap"]


class MergerGap(Feature):
    r"""``-Σ_k Λ_k(Δy) (1 - β(Δx - ℓ)) (a_k / A_RESP)²``: the braking a cut-in would cost the ego.

    For each neighbour k ahead of or beside the ego (``1 - β(Δx - ℓ)``, the complement of the
    C² behind gate :func:`~svo_infer.model.reward.neighbour_features._behind_gate` shifted by
    ``ℓ = (L_e + L_k)/2``: exactly 1 while k's centre is level with or ahead of the ego's,
    1/2 with k's front level with the ego's rear, exactly 0 once k's front is ``ℓ`` behind
    it) in an adjacent lane and moving laterally toward the ego,

    .. math::

        Λ_k(Δy) = g^+_k \, ω(Δy - W) + g^-_k \, ω(Δy + W), \qquad
        ω(u) = e^{-u^2 / 2σ^2}, \qquad
        g^\pm_k = S\big((\pm v_{y,k} - V0 + VH) / 2VH\big), \qquad
        S(x) = 6x^5 - 15x^4 + 10x^3 \text{ on } [0, 1]

    (``Δy`` the ego's planned y minus k's observed y [m], ``W = LANE_OFFSET``, ``σ =
    LANE_SIGMA``; ``g⁺`` gates a neighbour on the ego's −y side, ``Δy > 0``, whose
    observed lateral velocity ``v_y,k`` [m/s] at that frame points toward the ego, ``g⁻`` one
    on the other side: the gate is on the observed lateral velocity, not on the offset's
    change over the window, and depends on the data only, so its shape adds nothing to
    the curvature in the ego's variables. It is exactly 0 below ``V0 − VH`` = 0.2 m/s toward
    the ego and exactly 1 above ``V0 + VH`` = 0.6 m/s (a C² smoothstep), so that a car beside
    the ego in the next lane that keeps its lane, whose cut-in term is saturated at 16, leaks
    nothing (a logistic gate with ``V0 = 0.3``, ``VS = 0.05`` leaked 0.18 per window, median, on
    the bundled HighD windows, which have no lateral motion), and so that the feature is evaluated
    only on the (row, step, neighbour) entries with a neighbour moving toward the ego that is not
    wholly behind it (exactly 0 elsewhere): on highway recordings, where lane changes are rare, it
    then costs little). The penalty is the IDM braking
    the ego would need as k's new follower if k cut in at the ego's planned state (MOBIL's
    safety criterion for k; the gate is shifted so that it is flat where the gap is at its
    floor, beside the ego: unshifted, its slope there would make the ego dropping back beside
    a merger read as raising the penalty):

    .. math::

        a_{int,k} = -A_{MAX} (s^*_k / s_k)^2, \qquad
        s^*_k = S0 + \operatorname{softplus}\big(v_x T + v_x (v_x - v_k) / (2\sqrt{A_{MAX} B})\big),
        \qquad s_k = \operatorname{softplus}(-Δx - (L_e + L_k)/2)

    (``v_x`` the ego's planned speed, ``v_k = softplus(vx_k)`` k's observed speed [m/s],
    ``s_k`` [m] the smoothed bumper gap from the ego's front to k's rear, floored at
    ``S_FLOOR``), saturated as :class:`FollowerBraking`: ``a_k = B_MAX tanh(a_int,k /
    B_MAX)``. The ego slowing down (opening the gap, closing slower) raises the feature.

    Depends on the ego's x, y, vx; twice differentiable. Each term is in
    ``[-(B_MAX / A_RESP)², 0] = [-16, 0]``. Default weight 0.25, as :class:`FollowerBraking`'s
    (``θ (B_MAX / A_RESP)² = 4``), with the same saturation, gate width (2ℓ) and lateral width:
    its curvature in x and y is bounded by the same constants, and in vx (where ``s*`` is
    quadratic in the ego's speed, ``d²p/dvx² = 2 / 2√(A_MAX B)``) the saturation bounds it too.
    Measured: the minimum eigenvalue of ``-H(α)`` over [-π/2, π] is 2.2 on synthetic windows
    with a merger cutting in on every window (tests/model/test_merge_features.py); 1.8314 → 1.8312
    on the synthetic windows and 3.454 (unchanged) on the bundled HighD windows of
    tests/model/test_reward_response.py (without → with the feature).

    The lateral weight follows the ego's *planned* y: an ego that leaves the merger's
    target lane relieves it (MOBIL's sense), but one that moves into the merger's own lane
    also lowers ``ω``; with ``actions="longitudinal"`` (the ego's lateral motion fixed) this
    does not arise.
    """

    name, group, default_weight = "merger_gap", RG, 0.25
    components = (X, Y, VX)
    LANE_OFFSET = 3.6  # [m] lateral offset of the adjacent lane's centre (lanes 3.5-3.7 m wide)
    LANE_SIGMA = 1.5  # [m] lateral width of the adjacent-lane weight
    V0 = 0.4  # [m/s] lateral speed toward the ego at which the approach gate is 1/2
    VH = 0.2  # [m/s] half-width of the approach gate's ramp: 0 below V0 - VH, 1 above V0 + VH (0.90 at 0.5)
    A_MAX = 1.0  # [m/s^2] IDM maximum acceleration of the ego as a follower
    B = 1.5  # [m/s^2] IDM comfortable deceleration
    T = 1.5  # [s] IDM desired time headway
    S0 = 2.0  # [m] IDM standstill gap
    B_MAX = 8.0  # [m/s^2] braking capability (saturation of the response)
    A_RESP = 2.0  # [m/s^2] standardisation scale of the braking
    S_FLOOR = 1e-3  # [m] floor of the gap s

    def gates(self, vy_k: torch.Tensor):
        """``(g⁺, g⁻)`` (N, T, K): the approach gates on k's observed lateral velocity [m/s] (data only)."""
        def smoothstep(v):
            x = ((v - self.V0 + self.VH) / (2 * self.VH)).clamp(0.0, 1.0)
            return x**3 * (x * (6 * x - 15) + 10)

        return smoothstep(vy_k), smoothstep(-vy_k)

    def lateral(self, dy: torch.Tensor, gp: torch.Tensor, gm: torch.Tensor):
        """``(Λ, Λ', Λ'')`` (N, T, K): the adjacent-lane approach weight and its derivatives in Δy,
        given the approach gates of :meth:`gates`."""
        wp = _lane_weight(dy - self.LANE_OFFSET, self.LANE_SIGMA)
        wm = _lane_weight(dy + self.LANE_OFFSET, self.LANE_SIGMA)
        return tuple(gp * a + gm * b for a, b in zip(wp, wm, strict=True))

    def evaluate(self, v, ctx, derivatives=True):
        gp, gm = self.gates(ctx.neighbours[..., 3])
        approach = ((gp + gm) * ctx.mask) > 0  # (N, T, K) a neighbour moving toward the ego (data only)
        if not bool(approach.any()):  # exactly 0, value and derivatives
            zero = ctx.mask.new_zeros(ctx.mask.shape[:2])
            return (zero, {}, {}) if derivatives else (zero, None, None)
        dx = v.x[..., None] - ctx.neighbours[..., 0]
        gate = _behind_gate(dx - ctx.half_length, ctx.half_length)
        # the terms are exactly 0 where the approach gate is, or where the neighbour is wholly behind
        # (the ahead-or-beside gate 1 − β and its derivatives are 0 where β = 1)
        pairs = _Pairs(approach & (gate[0] < 1))
        m, dx, dy, hl, vkx, vx, gp, gm = pairs.take(
            ctx.mask, dx, v.y[..., None] - ctx.neighbours[..., 1], ctx.half_length, ctx.neighbours[..., 2],
            v.vx[..., None], gp, gm)
        g, g1, g2 = pairs.take(*gate)
        lane = self.lateral(dy, gp, gm)
        a, a1, a2 = 1 - g, -g1, -g2  # the ahead-or-beside gate and its derivatives in x
        z = -dx - hl
        s = _softplus(z).clamp_min(self.S_FLOOR)  # [m]
        vk = _softplus(vkx)  # [m/s]
        c2 = 2 * math.sqrt(self.A_MAX * self.B)  # [m/s^2]
        p = vx * self.T + vx * (vx - vk) / c2
        ss = self.S0 + _softplus(p)  # s* [m]
        H, h1, h2 = _braking_response(s, ss, self.A_MAX, self.B_MAX, self.A_RESP)
        if not derivatives:
            return -pairs.sum(m * lane[0] * a * H)[0], None, None
        sz = torch.sigmoid(z)
        free = (_softplus(z) > self.S_FLOOR).to(s.dtype)
        s1, s2 = -free * sz, free * sz * (1 - sz)  # ds/dx, d²s/dx²
        sp = torch.sigmoid(p)
        pv = self.T + (2 * vx - vk) / c2  # dp/dvx [s]
        ss1 = sp * pv
        ss2 = sp * (1 - sp) * pv**2 + sp * (2 / c2)
        P = _braking_terms((a, a1, a2), H, h1, h2, s, ss, s1, s2, ss1, ss2)
        return _lane_sum(m, lane, P, pairs)
