"""RewardModel: analytic derivatives vs autograd, the α-combination, properness, I/O, validation."""

from __future__ import annotations

import copy
import math

import pytest
import torch
from _windows import synthetic_windows, with_actions

from svo_infer.model.reward import (
    AX,
    FEATURE_SETS,
    FEATURE_SPECS,
    FEATURES,
    GROUPS,
    LOCAL_DIM,
    PAPER_FEATURES,
    RESPONSE_FEATURES,
    RG,
    RI,
    VX,
    VY,
    Effort,
    Feature,
    FeatureContext,
    LocalVariable,
    RewardModel,
    X,
    default_weights,
    group_matrix,
    trig_combine,
)


def _rich_windows(n=4, seed=0):
    """Windows with nonzero initial acceleration, lateral speed and partly missing neighbours."""
    w = synthetic_windows(n, K=3, seed=seed)
    g = torch.Generator().manual_seed(100 + seed)
    states = w.states.clone()
    states[:, 0, 3] = 0.6 * torch.randn(n, generator=g, dtype=torch.float64)  # lateral speed
    states[:, 0, 1] = 1.0 * torch.randn(n, generator=g, dtype=torch.float64)
    w.states = states
    w = with_actions(
        w, w.flat_actions() + 0.3 * torch.randn(n, w.action_dim, generator=g, dtype=torch.float64)
    )
    w.initial_accel = torch.randn(n, 2, generator=g, dtype=torch.float64)
    mask = w.neighbour_mask.clone()
    mask[0, 2, 5:] = False  # a neighbour that leaves the window
    w.neighbour_mask = mask
    w.neighbours = w.neighbours.clone()
    w.neighbours[:, 1, :, 0] = w.states[:, :, 0] - 9.0  # a close follower: headway active
    # a merger: ahead in the lane to the ego's +y side, moving toward it (merger gap active)
    w.neighbours[:, 2, :, 0] = w.states[:, :, 0] + 10.0
    w.neighbours[:, 2, :, 1] = w.states[:, :, 1] + 3.0
    w.neighbours[:, 2, :, 3] = -0.8
    return w


#: every registered feature of both named sets, once each (the paper's and the response's)
ALL_FEATURES = tuple({f.name: f for f in PAPER_FEATURES + RESPONSE_FEATURES}.values())


@pytest.mark.parametrize("features", ["paper", "response"])
@pytest.mark.parametrize("gamma", [0.95, 1.0])
def test_derivatives_match_autograd(gamma, features):
    w = _rich_windows(4)
    rm = RewardModel(gamma=gamma, features=FEATURE_SETS[features])
    g = torch.Generator().manual_seed(7)
    u = w.flat_actions() + 0.5 * torch.randn(len(w), w.action_dim, generator=g, dtype=torch.float64)
    sw = 0.5 + torch.rand(len(w), w.horizon - 1, generator=g, dtype=torch.float64)
    for step_weights in (None, sw):
        D = rm.derivatives(w, u, step_weights=step_weights)
        vals = rm.values(w, u, step_weights=step_weights)
        torch.testing.assert_close(D.value, vals, rtol=1e-12, atol=1e-12)
        # each window depends only on its own u, so the Jacobian of the sum over windows
        # is the per-window gradient
        J = torch.autograd.functional.jacobian(
            lambda x, sw=step_weights: rm.values(w, x, sw).sum(0), u
        )  # (F, N, d)
        torch.testing.assert_close(D.grad, J.permute(1, 0, 2), rtol=1e-9, atol=1e-10)
        n = len(w)
        for f, name in enumerate(rm.feature_names):
            Hf = torch.autograd.functional.hessian(
                lambda x, f=f, sw=step_weights: rm.values(w, x, sw)[:, f].sum(), u
            )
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
    torch.testing.assert_close(
        h, torch.stack([H[i, :, i] for i in range(len(w))]), rtol=1e-8, atol=1e-10
    )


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
    torch.testing.assert_close(
        back.reward(w, w.flat_actions(), a), rm.reward(w, w.flat_actions(), a)
    )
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


# ---------------------------------------------------------------------------- feature registry
def test_registry_derives_names_groups_and_defaults():
    assert FEATURES == (
        "effort", "speed", "accel", "jerk", "lateral", "proximity", "headway", "lane_change",
    )  # fmt: skip
    assert tuple(f.name for f in FEATURE_SPECS) == FEATURES
    assert GROUPS == {"effort": 0, "speed": 1, "accel": 1, "jerk": 1, "lateral": 1,
                      "proximity": 2, "headway": 2, "lane_change": 2}  # fmt: skip
    assert default_weights() == {"effort": 5.0, "speed": 4.0, "accel": 1.0, "jerk": 0.25,
                                 "lateral": 1.0, "proximity": 6.0, "headway": 2.0,
                                 "lane_change": 1.0}  # fmt: skip
    rm = RewardModel()
    assert rm.feature_names == FEATURES and rm.feature_groups == GROUPS
    # the scales, now on the Feature classes, stay readable on RewardModel (class and instance)
    scales = {"A0": 1.0, "SIGMA_V": 5.0, "SIGMA_A": 2.0, "SIGMA_J": 5.0, "SIGMA_AY": 1.0,
              "SIGMA_VY": 2.0, "D_X": 6.0, "D_Y": 0.8, "LANE_SIGMA": 1.5, "TAU": 1.5, "S0": 2.0,
              "L_LC": 15.0}  # fmt: skip
    for k, v in scales.items():
        assert getattr(RewardModel, k) == v and getattr(rm, k) == v, k
    with pytest.raises(AttributeError, match="Feature"):
        rm.SIGMA_V = 3.0
    assert copy.deepcopy(rm) == rm  # features compare by value
    G = group_matrix(rm.weight_vector())
    for j, name in enumerate(FEATURES):
        assert G[:, j].nonzero().flatten().tolist() == [GROUPS[name]]


def _random_local(w, seed=0):
    """Local variables near the windows' demonstration, perturbed in every component."""
    rm = RewardModel()
    c, M = rm.local_map(w)
    g = torch.Generator().manual_seed(seed)
    u = w.flat_actions() + 0.5 * torch.randn(len(w), w.action_dim, generator=g, dtype=torch.float64)
    y = c + torch.einsum("tyd,nd->nty", M, u)
    scale = torch.tensor([2.0, 0.8, 1.0, 0.5, 1.0, 0.5, 1.0, 0.5], dtype=torch.float64)
    return y + scale * torch.randn(y.shape, generator=g, dtype=torch.float64)


@pytest.mark.parametrize("feature", ALL_FEATURES, ids=[f.name for f in ALL_FEATURES])
def test_feature_derivatives_match_autograd(feature):
    """Each registered feature's analytic gradient and Hessian w.r.t. y_t equal autograd's."""
    w = _rich_windows(4, seed=2)
    ctx = FeatureContext.from_windows(w)
    y = _random_local(w, seed=5)
    N, T, Y = y.shape
    value, grad, hess = feature.evaluate(LocalVariable(*y.unbind(-1)), ctx)
    assert set(grad) <= set(feature.components)
    assert {c for ab in hess for c in ab} <= set(feature.components)
    v, g, h = feature.local(y, ctx)
    torch.testing.assert_close(v, value, rtol=0, atol=0)

    def val(yy):
        return feature.evaluate(LocalVariable(*yy.unbind(-1)), ctx, derivatives=False)[0]

    # the value-only path is the same code
    torch.testing.assert_close(val(y), value, rtol=0, atol=0)
    J = torch.autograd.functional.jacobian(lambda yy: val(yy).sum(), y)  # steps are independent
    torch.testing.assert_close(g, J, rtol=1e-9, atol=1e-10)
    H = torch.autograd.functional.hessian(lambda yy: val(yy).sum(), y, vectorize=True)
    H = H.reshape(N * T, Y, N * T, Y)
    blocks = torch.stack([H[i, :, i, :] for i in range(N * T)]).reshape(N, T, Y, Y)
    torch.testing.assert_close(h, blocks, rtol=1e-8, atol=1e-10)
    for i in range(N * T):
        H[i, :, i, :] = 0
    assert H.abs().max() == 0  # each step depends only on its own y_t
    # the declared components are the ones the feature uses
    used = (J.abs().amax((0, 1)) > 1e-8).nonzero().flatten().tolist()
    assert used == sorted(feature.components), (used, feature.components)
    assert (h.abs().amax((0, 1)) > 0).nonzero().flatten().unique().tolist() == sorted(
        set(used) if not feature.quadratic else {c for ab in hess for c in ab}
    )
    if feature.quadratic:
        # data-independent Hessian: the same at every step, for other y and other windows
        w2 = synthetic_windows(3, K=2, seed=9)
        _, _, h2 = feature.local(_random_local(w2, seed=1), FeatureContext.from_windows(w2))
        torch.testing.assert_close(h, h[:1, :1].expand_as(h), rtol=0, atol=0)
        torch.testing.assert_close(h2, h[:1, :1].expand_as(h2), rtol=0, atol=0)


class _ToyGap(Feature):
    """A nonlinear toy feature: ``-(vx / 10 m/s)² Σ_k exp(-Δx² / 2 (10 m)²)`` (R_g)."""

    name, group, default_weight = "toy_gap", RG, 0.5
    components = (X, VX)
    SIGMA = 10.0  # [m/s]
    L = 10.0  # [m]

    def evaluate(self, v, ctx, derivatives=True):
        L2, c = self.L**2, 1.0 / self.SIGMA**2
        dx = v.x[..., None] - ctx.neighbours[..., 0]
        ek = ctx.mask * torch.exp(-0.5 * dx**2 / L2)
        n0 = ek.sum(-1)
        value = -c * v.vx**2 * n0
        if not derivatives:
            return value, None, None
        n1 = -(ek * dx / L2).sum(-1)
        n2 = (ek * (dx**2 / L2**2 - 1 / L2)).sum(-1)
        grad = {VX: -2 * c * v.vx * n0, X: -c * v.vx**2 * n1}
        hess = {(VX, VX): -2 * c * n0, (X, VX): -2 * c * v.vx * n1, (X, X): -c * v.vx**2 * n2}
        return value, grad, hess


class _ToyLatSpeed(Feature):
    """A quadratic toy feature: ``-(vy / 1 m/s)² - (ax vy) / (1 m²/s³)`` (R_i)."""

    name, group, default_weight = "toy_lat_speed", RI, 1.5
    components, quadratic = (VY, AX), True

    def evaluate(self, v, ctx, derivatives=True):
        value = -(v.vy**2) - 0.5 * v.ax * v.vy
        if not derivatives:
            return value, None, None
        return (
            value,
            {VY: -2 * v.vy - 0.5 * v.ax, AX: -0.5 * v.vy},
            {(VY, VY): -2.0, (VY, AX): -0.5},
        )


def test_custom_registry_changes_names_groups_weights_consistently():
    """Two toy features registered in a copy of the registry (a nonlinear one first, a
    quadratic one in the middle) flow through every derived quantity."""
    specs = (_ToyGap(),) + FEATURE_SPECS[:3] + (_ToyLatSpeed(),) + FEATURE_SPECS[3:]
    rm = RewardModel(weights={"toy_gap": 0.7, "proximity": 3.0}, features=specs)
    names = ("toy_gap", "effort", "speed", "accel", "toy_lat_speed") + FEATURES[3:]
    assert rm.feature_names == names
    assert rm.feature_groups == {**GROUPS, "toy_gap": 2, "toy_lat_speed": 1}
    assert default_weights(specs) == {**default_weights(), "toy_gap": 0.5, "toy_lat_speed": 1.5}
    assert rm.weights == {**default_weights(specs), "toy_gap": 0.7, "proximity": 3.0}
    assert list(rm.weight_vector()) == [rm.weights[n] for n in names]
    assert rm.SIGMA_V == RewardModel.SIGMA_V
    # the module's registry is untouched
    assert FEATURES == RewardModel().feature_names and len(FEATURE_SPECS) == 8

    base = RewardModel(weights={"proximity": 3.0})
    w = _rich_windows(3, seed=4)
    g = torch.Generator().manual_seed(11)
    u = w.flat_actions() + 0.4 * torch.randn(len(w), w.action_dim, generator=g, dtype=torch.float64)
    sw = 0.5 + torch.rand(len(w), w.horizon - 1, generator=g, dtype=torch.float64)
    keep = [names.index(n) for n in FEATURES]
    for step_weights in (None, sw):
        D, D0 = rm.derivatives(w, u, step_weights), base.derivatives(w, u, step_weights)
        assert D.value.shape == (len(w), len(specs))
        for a, b in ((D.value, D0.value), (D.grad, D0.grad), (D.hess, D0.hess)):
            torch.testing.assert_close(a[:, keep], b, rtol=1e-12, atol=1e-12)
        torch.testing.assert_close(D.value, rm.values(w, u, step_weights), rtol=1e-12, atol=1e-12)
        for f in (0, 4):
            Hf = torch.autograd.functional.hessian(
                lambda x, f=f, sw=step_weights: rm.values(w, x, sw)[:, f].sum(), u
            )
            blocks = torch.stack([Hf[i, :, i, :] for i in range(len(w))])
            torch.testing.assert_close(D.hess[:, f], blocks, rtol=1e-8, atol=1e-10, msg=names[f])
        assert (D.grad[:, [0, 4]].abs().amax((0, 2)) > 1e-6).all()
    # R_α gains cos α θ_lat φ_lat + sin α θ_gap φ_gap; the groups follow the registry
    alpha = torch.tensor([-1.0, 0.4, 2.5], dtype=torch.float64)
    vals = rm.values(w, u)
    extra = torch.cos(alpha) * 1.5 * vals[:, 4] + torch.sin(alpha) * 0.7 * vals[:, 0]
    torch.testing.assert_close(rm.reward(w, u, alpha), base.reward(w, u, alpha) + extra)
    aw = rm.angle_weights(alpha)
    torch.testing.assert_close(aw[:, keep], base.angle_weights(alpha))
    torch.testing.assert_close(aw[:, 0], 0.7 * torch.sin(alpha))
    gr = rm.derivatives(w, u).groups(rm.weight_vector())
    torch.testing.assert_close(trig_combine(gr[0], alpha[None])[0], rm.reward(w, u, alpha))
    # weights must name registered features; the file round trip needs the same registry
    with pytest.raises(ValueError, match="unknown"):
        RewardModel(weights={"toy_gap": 1.0})
    back = RewardModel.from_dict(rm.to_dict(), features=specs)
    assert back.weights == rm.weights and back.feature_names == names
    with pytest.raises(ValueError, match="unknown"):
        RewardModel.from_dict(rm.to_dict())
    with pytest.raises(ValueError, match="unique"):
        RewardModel(features=FEATURE_SPECS + (Effort(),))


def test_local_derivatives_shapes_and_local_dim():
    w = _rich_windows(2)
    rm = RewardModel()
    y = _random_local(w)
    phi, g, h = rm.local_derivatives(y, w)
    F = len(FEATURES)
    assert phi.shape == (2, w.horizon - 1, F)
    assert g.shape == (2, w.horizon - 1, F, LOCAL_DIM) and h.shape == g.shape + (LOCAL_DIM,)
    torch.testing.assert_close(h, h.transpose(-1, -2), rtol=0, atol=0)
    torch.testing.assert_close(phi, rm.step_features(y, w), rtol=0, atol=0)
    assert AX == 4
