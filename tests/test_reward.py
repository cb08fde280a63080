"""RewardModel: analytic derivatives vs autograd, the α-combination, properness, I/O, validation."""

from __future__ import annotations

import math

import pytest
import torch
from _windows import synthetic_windows, with_actions

from svo_infer.reward import FEATURES, GROUPS, RewardModel, default_weights, trig_combine


def _rich_windows(n=4, seed=0):
    """Windows with nonzero initial acceleration, lateral speed and partly missing neighbours."""
    w = synthetic_windows(n, K=3, seed=seed)
    g = torch.Generator().manual_seed(100 + seed)
    states = w.states.clone()
    states[:, 0, 3] = 0.6 * torch.randn(n, generator=g, dtype=torch.float64)  # lateral speed
    states[:, 0, 1] = 1.0 * torch.randn(n, generator=g, dtype=torch.float64)
    w.states = states
    w = with_actions(w, w.flat_actions() + 0.3 * torch.randn(n, w.action_dim, generator=g, dtype=torch.float64))
    w.initial_accel = torch.randn(n, 2, generator=g, dtype=torch.float64)
    mask = w.neighbour_mask.clone()
    mask[0, 2, 5:] = False  # a neighbour that leaves the window
    w.neighbour_mask = mask
    w.neighbours = w.neighbours.clone()
    w.neighbours[:, 1, :, 0] = w.states[:, :, 0] - 9.0  # a close follower: headway active
    return w


@pytest.mark.parametrize("gamma", [0.95, 1.0])
def test_derivatives_match_autograd(gamma):
    w = _rich_windows(4)
    rm = RewardModel(gamma=gamma)
    g = torch.Generator().manual_seed(7)
    u = w.flat_actions() + 0.5 * torch.randn(len(w), w.action_dim, generator=g, dtype=torch.float64)
    sw = 0.5 + torch.rand(len(w), w.horizon - 1, generator=g, dtype=torch.float64)
    for step_weights in (None, sw):
        D = rm.derivatives(w, u, step_weights=step_weights)
        vals = rm.values(w, u, step_weights=step_weights)
        torch.testing.assert_close(D.value, vals, rtol=1e-12, atol=1e-12)
        # each window depends only on its own u, so the Jacobian of the sum over windows
        # is the per-window gradient
        J = torch.autograd.functional.jacobian(lambda x: rm.values(w, x, step_weights).sum(0), u)  # (F, N, d)
        torch.testing.assert_close(D.grad, J.permute(1, 0, 2), rtol=1e-9, atol=1e-10)
        n = len(w)
        for f, name in enumerate(FEATURES):
            Hf = torch.autograd.functional.hessian(lambda x: rm.values(w, x, step_weights)[:, f].sum(), u)
            blocks = torch.stack([Hf[i, :, i, :] for i in range(n)])
            torch.testing.assert_close(D.hess[:, f], blocks, rtol=1e-8, atol=1e-10, msg=name)
            off = Hf.clone()
            for i in range(n):
                off[i, :, i, :] = 0
            assert off.abs().max() == 0  # windows are independent
        # every feature is exercised (nonzero gradient) on these windows
        assert (D.grad.abs().amax((0, 2)) > 1e-6).all()


def test_effort_and_jerk_values_by_hand():
    w = _rich_windows(3)
    rm = RewardModel(gamma=0.9)
    a = w.actions
    disc = 0.9 ** torch.arange(a.shape[1], dtype=torch.float64)
    effort = -(disc * (a**2).sum(-1)).sum(-1) / rm.A0**2
    prev = torch.cat([w.initial_accel[:, None], a[:, :-1]], 1)
    jerk = -(disc * ((a - prev) ** 2).sum(-1)).sum(-1) / (w.dt * rm.SIGMA_J) ** 2
    vx = w.states[:, 1:, 2]
    speed = -(disc * ((vx - w.desired_speed[:, None]) / rm.SIGMA_V) ** 2).sum(-1)
    v = rm.values(w, w.flat_actions())
    torch.testing.assert_close(v[:, FEATURES.index("effort")], effort)
    torch.testing.assert_close(v[:, FEATURES.index("jerk")], jerk)
    torch.testing.assert_close(v[:, FEATURES.index("speed")], speed)


def test_reward_is_trig_combination():
    w = _rich_windows(5, seed=1)
    rm = RewardModel(weights={"proximity": 3.0, "jerk": 0.7})
    alpha = torch.tensor([-1.5, -0.3, 0.0, 1.2, 3.0], dtype=torch.float64)
    u = w.flat_actions()
    vals = rm.values(w, u)
    theta = rm.weight_vector()
    coef = torch.stack([torch.ones_like(alpha), torch.cos(alpha), torch.sin(alpha)], -1)  # (N, 3)
    by_hand = sum(theta[f] * coef[:, GROUPS[name]] * vals[:, f] for f, name in enumerate(FEATURES))
    torch.testing.assert_close(rm.reward(w, u, alpha), by_hand, rtol=1e-13, atol=1e-12)
    # the gradient/Hessian combination g0 + cos α g_i + sin α g_g equals autograd of R_α
    D = rm.derivatives(w, u)
    _, gr, he = D.groups(theta)
    g = trig_combine(gr, alpha[None])[0]
    h = trig_combine(he, alpha[None])[0]
    J = torch.autograd.functional.jacobian(lambda x: rm.reward(w, x, alpha).sum(), u)
    torch.testing.assert_close(g, J, rtol=1e-9, atol=1e-10)
    H = torch.autograd.functional.hessian(lambda x: rm.reward(w, x, alpha).sum(), u)
    torch.testing.assert_close(h, torch.stack([H[i, :, i] for i in range(len(w))]), rtol=1e-8, atol=1e-10)


def test_negative_hessian_pd_on_default_support():
    w = synthetic_windows(40, seed=3)
    rm = RewardModel()
    _, _, he = rm.derivatives(w).groups(rm.weight_vector())
    alpha = torch.linspace(-math.pi / 2, math.pi, 271, dtype=torch.float64)  # 1-degree grid
    A = -trig_combine(he, alpha[:, None].expand(-1, len(w)))  # (A, N, d, d)
    lam_min = torch.linalg.eigvalsh(A).min(-1).values  # (A, N)
    print(f"min eigenvalue of -H over [-pi/2, pi], {len(w)} windows: {lam_min.min().item():.4f}")
    assert lam_min.min() > 0.0
    # without the effort term R_0 the law is improper somewhere on the support (DESIGN.md)
    rm0 = RewardModel(weights={"effort": 0.0})
    _, _, he0 = rm0.derivatives(w).groups(rm0.weight_vector())
    A = -trig_combine(he0, torch.full((1, len(w)), math.pi, dtype=torch.float64))[0]
    assert (torch.linalg.eigvalsh(A).min(-1).values < 0).all()


def test_json_round_trip(tmp_path):
    rm = RewardModel(weights={"speed": 2.5, "headway": 0.125}, gamma=0.8)
    p = tmp_path / "reward.json"
    rm.save(p)
    back = RewardModel.load(p)
    assert back.weights == rm.weights and back.gamma == rm.gamma
    assert set(back.weights) == set(FEATURES)
    assert back.weights["accel"] == default_weights()["accel"]
    w = synthetic_windows(2)
    a = torch.tensor([0.3, 2.0], dtype=torch.float64)
    torch.testing.assert_close(back.reward(w, w.flat_actions(), a), rm.reward(w, w.flat_actions(), a))
    p.write_text('{"weights": {}, "gamma": 0.9}')
    with pytest.raises(ValueError):
        RewardModel.load(p)


def test_validation():
    with pytest.raises(ValueError, match="unknown"):
        RewardModel(weights={"speeed": 1.0})
    for g in (0.0, -0.5, 1.0001, 2.0, float("nan")):
        with pytest.raises(ValueError, match="gamma"):
            RewardModel(gamma=g)
    RewardModel(gamma=1.0)
    RewardModel(gamma=1e-3)
