"""The merger's gap (``MergerGap``, R_g of the response reward): derivatives against autograd on
random contexts with every gate at its edges, values against the saturated IDM by hand, the
direction of its gates, properness with a merger cutting in, and the legacy response set."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from _windows import synthetic_windows

from svo_infer.model.likelihood import LaplaceLikelihood
from svo_infer.model.reward import (
    FEATURE_SETS,
    RESPONSE_FEATURES,
    RESPONSE_V1_FEATURES,
    RG,
    VX,
    FeatureContext,
    LocalVariable,
    MergerGap,
    RewardModel,
    X,
    Y,
    feature_set_name,
    trig_combine,
)

MG = MergerGap()
DT = 0.2
L = 4.5  # [m] vehicle length (half-length sum (L_e + L_k)/2 = L)


def _context(dx, dy, vx_k, vy_k, mask=None):
    """A FeatureContext of N windows, T steps, K neighbours at centre offsets ego − k ``dx``,
    ``dy`` [m] from an ego at the origin, with speeds ``vx_k, vy_k`` [m/s] (all (N, T, K))."""
    N, T, K = dx.shape
    nb = torch.stack([-dx, -dy, vx_k, vy_k], -1)
    size = torch.tensor([L, 1.8], dtype=torch.float64)
    return FeatureContext(
        neighbours=nb, mask=torch.ones(N, T, K, dtype=torch.float64) if mask is None else mask,
        ego_size=size.expand(N, 2), neighbour_size=size.expand(N, K, 2),
        half_length=torch.full((N, 1, K), L, dtype=torch.float64),
        half_width=torch.full((N, 1, K), 1.8, dtype=torch.float64),
        desired_speed=torch.full((N,), 25.0, dtype=torch.float64), dt=DT,
    )  # fmt: skip


def _local(N, T, vx, g=None, scale=0.0):
    y = torch.zeros(N, T, 8, dtype=torch.float64)
    y[..., VX] = vx
    if g is not None:
        y = y + scale * torch.randn(y.shape, generator=g, dtype=torch.float64)
    return y


def _hand(gap, v_ego, v_k, lateral=1.0, ahead=1.0, fb=MG):
    """−Λ (1 − β) (a / A_RESP)² with a the saturated IDM term of the ego behind k, by hand."""
    s_star = fb.S0 + v_ego * fb.T + v_ego * (v_ego - v_k) / (2 * math.sqrt(fb.A_MAX * fb.B))
    a = fb.B_MAX * math.tanh(-fb.A_MAX * (s_star / gap) ** 2 / fb.B_MAX)
    return -lateral * ahead * (a / fb.A_RESP) ** 2


def _check_autograd(y, ctx):
    N, T, D = y.shape
    value, grad, hess = MG.evaluate(LocalVariable(*y.unbind(-1)), ctx)
    assert set(grad) <= set(MG.components) and {c for ab in hess for c in ab} <= set(MG.components)
    _, g, h = MG.local(y, ctx)

    def val(yy):
        return MG.evaluate(LocalVariable(*yy.unbind(-1)), ctx, derivatives=False)[0]

    torch.testing.assert_close(val(y), value, rtol=0, atol=0)
    J = torch.autograd.functional.jacobian(lambda yy: val(yy).sum(), y)
    torch.testing.assert_close(g, J, rtol=1e-9, atol=1e-10)
    H = torch.autograd.functional.hessian(lambda yy: val(yy).sum(), y, vectorize=True)
    H = H.reshape(N * T, D, N * T, D)
    blocks = torch.stack([H[i, :, i, :] for i in range(N * T)]).reshape(N, T, D, D)
    torch.testing.assert_close(h, blocks, rtol=1e-8, atol=1e-10)
    return value, g


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_derivatives_match_autograd_on_random_contexts(seed):
    g = torch.Generator().manual_seed(seed)
    N, T, K = 6, 5, 4
    dx = -L + 2.5 * L * (torch.rand(N, T, K, generator=g, dtype=torch.float64) - 0.3) * 2
    dy = (2 * torch.randint(0, 2, (N, T, K), generator=g) - 1) * 3.6 + torch.randn(
        N, T, K, generator=g, dtype=torch.float64)  # fmt: skip
    dy[0] = 0.3 * torch.randn(T, K, generator=g, dtype=torch.float64)  # the ego's own lane
    vx_k = 20 + 5 * torch.randn(N, T, K, generator=g, dtype=torch.float64)
    vy_k = 0.6 * torch.randn(N, T, K, generator=g, dtype=torch.float64)
    mask = (torch.rand(N, T, K, generator=g) > 0.2).to(torch.float64)
    y = _local(N, T, 22.0, g, scale=1.0)
    value, grad = _check_autograd(y, _context(dx, dy, vx_k, vy_k, mask))
    assert (grad[..., X].abs() > 1e-6).any() and (grad[..., Y].abs() > 1e-6).any()
    assert (grad[..., VX].abs() > 1e-6).any() and (value < -1e-3).any()


def test_derivatives_match_autograd_with_gates_at_their_edges():
    """The ahead-or-beside gate at both ends of its ramp (Δx = 0, 2ℓ, ± 1e-3) and on it, the
    floor of the gap (Δx = -ℓ), the approach gate at both ends of its ramp (V0 ± VH) and on it; the lateral weight at its peak
    and between."""
    dxs = [-L - 8.0, -L - 1e-3, -L, -L + 1e-3, -0.5 * L, -1e-3, 0.0, 1e-3, 0.5 * L, L,
           2 * L - 1e-3, 2 * L, 2 * L + 1e-3, 3 * L]  # fmt: skip
    vys = [MG.V0 - MG.VH, MG.V0 - 0.5 * MG.VH, MG.V0, MG.V0 + MG.VH, 1.5]
    dys = [MG.LANE_OFFSET, 0.5 * MG.LANE_OFFSET, MG.LANE_OFFSET + MG.LANE_SIGMA]
    grid = torch.tensor(
        [(x, yy, vy) for x in dxs for yy in dys for vy in vys], dtype=torch.float64
    )  # (n, 3)
    n = len(grid)
    dx, dy, vy = (grid[:, i].reshape(n, 1, 1) for i in range(3))
    # the neighbour on either side, moving toward the ego
    dx, dy, vy = torch.cat([dx, dx]), torch.cat([dy, -dy]), torch.cat([vy, -vy])
    vx_k = torch.full_like(dx, 20.0)
    y = _local(2 * n, 1, 22.0)
    value, grad = _check_autograd(y, _context(dx, dy, vx_k, vy))
    # mirrored sides give the same value, and y-gradients of opposite sign
    torch.testing.assert_close(value[:n], value[n:], rtol=1e-12, atol=0)
    torch.testing.assert_close(grad[:n, :, Y], -grad[n:, :, Y], rtol=1e-12, atol=1e-15)
    # behind (Δx ≥ 2ℓ): exactly zero; beside or at the floor of the gap: saturated
    behind = (grid[:, 0] >= 2 * L).repeat(2)
    assert value[behind].abs().max() == 0 and grad[behind].abs().max() == 0
    sat = (grid[:, 0] >= -L) & (grid[:, 0] <= 0) & (grid[:, 1] == MG.LANE_OFFSET) & (grid[:, 2] == 1.5)
    assert sat.sum() == 5
    torch.testing.assert_close(value[:n][sat], torch.full((5, 1), -(MG.B_MAX / MG.A_RESP) ** 2,
                               dtype=torch.float64), rtol=1e-3, atol=0)  # fmt: skip
    assert grad[:n][sat].abs().max() < 1e-3  # flat beside the ego: no pull either way


def test_value_is_the_saturated_idm_braking_of_the_ego_behind_the_merger():
    gaps = torch.tensor([3.0, 8.0, 15.0, 30.0, 60.0], dtype=torch.float64)
    dx = (-(gaps + L)).reshape(-1, 1, 1)
    dy = torch.full_like(dx, MG.LANE_OFFSET)
    vx_k = torch.full_like(dx, 18.0)
    vy_k = torch.full_like(dx, 1.0)  # toward the ego (it is on the ego's −y side)
    value = MG.evaluate(LocalVariable(*_local(len(gaps), 1, 22.0).unbind(-1)),
                        _context(dx, dy, vx_k, vy_k), derivatives=False)[0]  # fmt: skip
    lat = 1.0  # the approach gate is 1 above V0 + VH
    want = [_hand(float(gp), 22.0, 18.0, lateral=lat) for gp in gaps]
    # softplus smoothing of the gap and of s* is below 1e-6 relative at these gaps
    np.testing.assert_allclose(value[:, 0].numpy(), want, rtol=1e-6)
    assert (np.diff(want) > 0).all()  # a longer gap is a smaller penalty


def test_gates_direction_lane_and_order():
    """Only a neighbour ahead/beside, in an adjacent lane, moving toward the ego counts."""
    def phi(dx, dy, vy, vx=22.0):
        c = _context(*(torch.tensor([[[v]]], dtype=torch.float64) for v in (dx, dy, 18.0, vy)))
        return float(MG.evaluate(LocalVariable(*_local(1, 1, vx).unbind(-1)), c, False)[0])

    base = phi(-12.0, 3.6, 1.0)
    assert base < -1.0
    # moving away (what is left is the far-side bump, 2 lane widths off: exp(-(2W)²/2σ²))
    assert abs(phi(-12.0, 3.6, -1.0)) < 2e-5 * abs(base)
    assert abs(phi(-12.0, 3.6, 0.0)) < 1e-4 * abs(base)  # lane keeping
    assert abs(phi(-12.0, 0.0, 1.0)) < 0.06 * abs(base)  # the ego's own lane
    assert abs(phi(-12.0, 7.2, 1.0)) < 0.06 * abs(base)  # two lanes away
    assert phi(+12.0, 3.6, 1.0) == 0.0  # behind the ego: FollowerBraking's business
    assert phi(0.0, 3.6, 1.0) == pytest.approx(-16.0, rel=1e-3)  # beside: the full penalty
    assert phi(2 * L, 3.6, 1.0) == 0.0 and -16 < phi(L, 3.6, 1.0) < -7.9  # the gate's ramp
    assert phi(-12.0, -3.6, -1.0) == pytest.approx(base, rel=1e-12)  # the other side
    # yielding (slower, or further back) raises the feature
    assert phi(-12.0, 3.6, 1.0, vx=18.0) > base and phi(-20.0, 3.6, 1.0) > base


def _cut_in_windows(n=12, seed=0, H=15):
    """Synthetic windows (``synthetic_windows``) whose lane +1 car ahead moves toward the ego
    at 0.4-1.2 m/s (a merger cutting in), at 2-20 m ahead, slower than the ego."""
    w = synthetic_windows(n, H=H, K=3, seed=seed)
    g = torch.Generator().manual_seed(50 + seed)
    nb = w.neighbours.clone()
    vy = -(0.4 + 0.8 * torch.rand(n, generator=g, dtype=torch.float64))  # from y = 3.7 toward 0
    t = torch.arange(H, dtype=torch.float64) * DT
    nb[:, 2, :, 0] = w.states[:, :1, 0] + (2 + 18 * torch.rand(n, 1, generator=g,
                     dtype=torch.float64)) + L + nb[:, 2, :, 2] * t - w.states[:, :1, 2] * t  # fmt: skip
    nb[:, 2, :, 1] = 3.7 + vy[:, None] * t
    nb[:, 2, :, 3] = vy[:, None]
    w.neighbours = nb
    return w


def test_negative_hessian_pd_with_a_merger_cutting_in():
    w = _cut_in_windows(40)
    rm = RewardModel.response()
    D = rm.derivatives(w)
    j = rm.feature_names.index("merger_gap")
    assert (D.value[:, j] < -0.5).all()  # the feature is active on every window
    _, _, he = D.groups(rm.weight_vector())
    alpha = torch.linspace(-math.pi / 2, math.pi, 271, dtype=torch.float64)
    A = -trig_combine(he, alpha[:, None].expand(-1, len(w)))
    lam = torch.linalg.eigvalsh(A).min(-1).values
    print(f"merger cutting in: min eigenvalue of -H over [-pi/2, pi]: {lam.min().item():.4f}")
    assert lam.min() > 1.0
    lik = LaplaceLikelihood(w, rm, laplace="demo", scoring="window", rationality=None)
    lik.interpolant()
    assert lik.diagnostics()["n_regularised"] == 0


def test_response_registry_and_legacy_set(tmp_path):
    assert RESPONSE_FEATURES == (*RESPONSE_V1_FEATURES, MergerGap())
    assert MG.group == RG and MG.default_weight == 0.25
    assert feature_set_name(RESPONSE_V1_FEATURES) == "response-v1"
    assert FEATURE_SETS["response-v1"] == RESPONSE_V1_FEATURES
    old = RewardModel(features=RESPONSE_V1_FEATURES, weights={"follower_braking": 0.5})
    d = old.to_dict()
    assert d["features"] == "response-v1"
    assert RewardModel.from_dict(d) == old
    # a file written before the merger gap: named "response", with the old feature names
    p = tmp_path / "reward.json"
    p.write_text(json.dumps({**d, "features": "response"}))
    back = RewardModel.load(p)
    assert back == old and back.features == RESPONSE_V1_FEATURES
    # ... or without them (its weights name the old features)
    no_names = {k: v for k, v in d.items() if k != "feature_names"}
    assert RewardModel.from_dict({**no_names, "features": "response"}) == old
    # today's response file round-trips as today's set
    new = RewardModel.response(weights={"merger_gap": 0.5})
    assert RewardModel.from_dict(new.to_dict()) == new and new.to_dict()["features"] == "response"
    # names that are neither version are still an error naming them
    bad = {**d, "features": "response", "feature_names": d["feature_names"][:-1]}
    with pytest.raises(ValueError, match="records features"):
        RewardModel.from_dict(bad)
    # the two versions differ only by the merger gap
    w = synthetic_windows(3)
    a = torch.tensor([0.3, -0.2, 1.0], dtype=torch.float64)
    r_old = RewardModel(features=RESPONSE_V1_FEATURES).reward(w, w.flat_actions(), a)
    r_new = RewardModel.response().reward(w, w.flat_actions(), a)
    j = RewardModel.response().feature_names.index("merger_gap")
    vals = RewardModel.response().values(w, w.flat_actions())[:, j]
    torch.testing.assert_close(r_new - r_old, torch.sin(a) * 0.25 * vals)


def test_entries_without_an_approaching_neighbour_are_skipped_exactly(monkeypatch):
    """The (row, step, neighbour) entries whose neighbour keeps its lane (approach gate exactly 0)
    or is wholly behind are left out of the evaluation: the result equals the dense evaluation
    of every entry (to rounding: the order of the additions), rows without an approaching
    neighbour are exactly 0, and a batch without any costs only the gate."""
    import svo_infer.model.reward.neighbour_features as nf

    g = torch.Generator().manual_seed(3)
    N, T, K = 12, 4, 3
    dx = -L - 10 * torch.rand(N, T, K, generator=g, dtype=torch.float64)
    dx[:, :, 2] = 3 * L  # wholly behind
    dy = MG.LANE_OFFSET + 0.5 * torch.randn(N, T, K, generator=g, dtype=torch.float64)
    vx_k = torch.full_like(dx, 18.0)
    vy_k = 0.15 * (2 * torch.rand(N, T, K, generator=g, dtype=torch.float64) - 1)  # keeping their lane (< V0 - VH)
    moving = torch.tensor([1, 4, 5, 9])
    vy_k[moving, 1:] = 0.8  # these rows' neighbours move toward the ego
    ctx = _context(dx, dy, vx_k, vy_k)
    v = LocalVariable(*_local(N, T, 22.0, g, scale=1.0).unbind(-1))
    value, grad, hess = MG.evaluate(v, ctx)
    monkeypatch.setattr(nf, "_COMPACT_BELOW", 0.0)  # dense: every entry evaluated
    dense = MG.evaluate(v, ctx)
    monkeypatch.undo()
    torch.testing.assert_close(value, dense[0], rtol=1e-14, atol=1e-14)
    for a in dense[1]:
        torch.testing.assert_close(grad[a], dense[1][a].expand(N, T), rtol=1e-14, atol=1e-14)
    for ab in dense[2]:
        torch.testing.assert_close(hess[ab], dense[2][ab].expand(N, T), rtol=1e-14, atol=1e-14)
    still = torch.ones(N, dtype=torch.bool)
    still[moving] = False
    assert value[still].abs().max() == 0 and (value[moving][:, 1:] < 0).all()
    assert MG.evaluate(v, ctx, derivatives=False)[0].equal(value)
    calm = _context(dx, dy, vx_k, vy_k.clamp(-0.15, 0.15))
    out = MG.evaluate(v, calm)
    assert out[0].abs().max() == 0 and out[1] == {} and out[2] == {}
