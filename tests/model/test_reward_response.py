"""The response reward (``RewardModel.response()``): follower braking (R_g), gap ahead (R_i).

Behaviour against hand-computed truth on constructed scenes, properness over the default
support, and the JSON round trip of the feature set. The derivatives of every feature are
checked against autograd in tests/model/test_reward.py (parametrised over both registries).
"""

from __future__ import annotations

import json
import math
import warnings

import numpy as np
import pytest
import torch
from _windows import synthetic_windows

import svo_infer as svo
from svo_infer.data.containers import Windows
from svo_infer.data.dynamics import recover_actions, rollout
from svo_infer.model.likelihood import LaplaceLikelihood
from svo_infer.model.reward import (
    FEATURE_SETS,
    FEATURE_SPECS,
    PAPER_FEATURES,
    R0,
    RESPONSE_FEATURES,
    RG,
    RI,
    VX,
    Clearance,
    FeatureContext,
    FollowerBraking,
    GapAhead,
    LocalVariable,
    RewardModel,
    X,
    Y,
    default_weights,
    feature_set_name,
    trig_combine,
)

DT = 0.2
V = 25.0  # [m/s] ego speed in the scenes
L = 4.5  # [m] vehicle length in the scenes (half-length sum (L_e + L_k)/2 = L)


def _scene(dx, dy=0.0, dv=0.0, present=True, H=15):
    """Windows of an ego at constant speed V beside one neighbour, one window per entry of dx.

    dx : centre offsets ego − neighbour [m] (> 0: the neighbour is behind), held constant
    (the neighbour drives at V + dv, the ego at V; with dv ≠ 0 the offset drifts by −dv t).
    dy : lateral offset ego − neighbour [m]; present : False masks the neighbour out.
    """
    dx = torch.as_tensor(np.atleast_1d(dx), dtype=torch.float64)
    dy = torch.as_tensor(dy, dtype=torch.float64).expand_as(dx)
    n = len(dx)
    zeros = torch.zeros(n, H - 1, 2, dtype=torch.float64)
    s0 = torch.stack([torch.zeros(n), torch.zeros(n), torch.full((n,), V), torch.zeros(n)], -1)
    s0 = s0.double()
    ego = torch.cat([s0[:, None], rollout(s0, zeros, DT)], 1)
    nb0 = torch.stack([-dx, -dy, torch.full((n,), V + dv, dtype=torch.float64), 0 * dx], -1)
    nb = torch.cat([nb0[:, None], rollout(nb0, zeros, DT)], 1)[:, None]  # (n, 1, H, 4)
    actions, res = recover_actions(ego, DT)
    return Windows(
        states=ego, actions=actions, initial_accel=torch.zeros(n, 2, dtype=torch.float64),
        neighbours=nb, neighbour_mask=torch.full((n, 1, H), present, dtype=torch.bool),
        neighbour_size=torch.tensor([L, 1.8], dtype=torch.float64).expand(n, 1, 2).clone(),
        ego_size=torch.tensor([L, 1.8], dtype=torch.float64).expand(n, 2).clone(),
        desired_speed=torch.full((n,), V, dtype=torch.float64), residual=res,
        recording=np.array(["scene"] * n), vehicle_id=np.arange(1, n + 1),
        start_frame=np.zeros(n, dtype=np.int64), end_frame=np.full(n, H - 1, dtype=np.int64),
        t_end=np.full(n, (H - 1) * DT), dt=DT,
    )  # fmt: skip


def _eval(feature, w):
    """The feature's per-step value (N, T), gradient and Hessian entries at the demonstration."""
    rm = RewardModel.response()
    c, M = rm.local_map(w)
    y = c + torch.einsum("tyd,nd->nty", M, w.flat_actions())
    return feature.evaluate(LocalVariable(*y.unbind(-1)), FeatureContext.from_windows(w))


def _idm_truth(gap, v_follower, v_ego, fb=FollowerBraking):
    """−(a_k / A_RESP)² of the saturated IDM interaction term, by hand (no smoothing)."""
    s_star = (
        fb.S0
        + v_follower * fb.T
        + v_follower * (v_follower - v_ego) / (2 * math.sqrt(fb.A_MAX * fb.B))
    )
    a_int = -fb.A_MAX * (s_star / gap) ** 2
    a = fb.B_MAX * math.tanh(a_int / fb.B_MAX)
    return -((a / fb.A_RESP) ** 2)


# ---------------------------------------------------------------------------- registries
def test_registries_and_constructors():
    assert FEATURE_SPECS is PAPER_FEATURES  # the default stays the paper's reward
    assert FEATURE_SETS == {"paper": PAPER_FEATURES, "response": RESPONSE_FEATURES,
                            "response-v1": RESPONSE_FEATURES[:-1]}  # fmt: skip
    assert [f.name for f in RESPONSE_FEATURES] == [
        "effort", "speed", "accel", "jerk", "lateral", "clearance", "gap_ahead",
        "follower_braking", "merger_gap",
    ]  # fmt: skip
    rm = RewardModel.response()
    assert rm.feature_groups == {"effort": R0, "speed": RI, "accel": RI, "jerk": RI,
                                 "lateral": RI, "clearance": R0, "gap_ahead": RI,
                                 "follower_braking": RG, "merger_gap": RG}  # fmt: skip
    assert rm.weights == default_weights(RESPONSE_FEATURES)
    assert rm.weights["follower_braking"] == 0.25 and rm.weights["gap_ahead"] == 2.0
    assert rm.feature_set == "response" and RewardModel.paper().feature_set == "paper"
    assert RewardModel.paper() == RewardModel() and RewardModel().features == PAPER_FEATURES
    assert RewardModel(features=RESPONSE_FEATURES) == rm
    assert RewardModel.response(gamma=0.9, weights={"gap_ahead": 1.0}).weights["gap_ahead"] == 1.0
    assert feature_set_name(RESPONSE_FEATURES[:-1]) == "response-v1"
    assert feature_set_name(RESPONSE_FEATURES[:-2]) is None
    assert RewardModel(features=RESPONSE_FEATURES[:-2]).feature_set == "custom"
    # only R_g's feature is the neighbours' response; the ego's own margins are not in R_g
    assert [f.name for f in RESPONSE_FEATURES if f.group == RG] == ["follower_braking", "merger_gap"]
    assert FollowerBraking.components == GapAhead.components == (X, Y, VX)
    assert Clearance.components == (X, Y)


# ---------------------------------------------------------------------------- follower braking
def test_follower_braking_zero_without_follower_or_for_leader():
    fb = FollowerBraking()
    value, grad, hess = _eval(fb, _scene([15.0], present=False))
    assert value.abs().max() == 0 and all(g.abs().max() == 0 for g in grad.values())
    # a leader wholly ahead is not affected in IDM (the gate β is exactly 0), even close;
    # a follower far behind is hardly affected
    lead, grad, hess = _eval(fb, _scene([-5.0, -15.0, -40.0]))
    assert lead.abs().max() == 0 and all(g.abs().max() == 0 for g in grad.values())
    assert all(h.abs().max() == 0 for h in hess.values())
    far, _, _ = _eval(fb, _scene([150.0]))
    assert far.abs().max() < 2e-3
    near, _, _ = _eval(fb, _scene([15.0]))  # the same car 15 m behind: a clear response
    assert near.abs().min() > 1.0
    # alongside (overlapping, next lane): the gate passes 0.5 with the centres level
    side, _, _ = _eval(fb, _scene([0.0], dy=3.7))
    omega = math.exp(-(3.7**2) / (2 * fb.LANE_SIGMA**2))
    torch.testing.assert_close(side, torch.full_like(side, -0.5 * omega * 16.0), rtol=1e-9, atol=0)


def test_follower_braking_matches_idm_by_hand():
    """Away from the smoothing (bumper gap ≫ 1 m, s* ≫ 1 m) the feature is the saturated IDM
    interaction term of the follower at its observed speed against the ego's speed."""
    fb = FollowerBraking()
    dxs = [40.0, 30.0, 25.0, 20.0]
    for dv in (0.0, 2.0, -2.0):
        w = _scene(dxs, dv=dv)
        value, _, _ = _eval(fb, w)
        nb = w.neighbours[:, 0, 1:]  # (n, T, 4)
        for i in range(len(dxs)):
            for t in (0, 6, 13):
                gap = float(w.states[i, t + 1, 0] - nb[i, t, 0]) - L
                want = _idm_truth(gap, float(nb[i, t, 2]), V)
                assert float(value[i, t]) == pytest.approx(want, rel=1e-7, abs=1e-9)
    # the equilibrium statement of the docstring: s = s*, no closing speed → ≈ 0.247
    s_eq = fb.S0 + V * fb.T
    value, _, _ = _eval(fb, _scene([s_eq + L]))
    want = -((fb.B_MAX * math.tanh(fb.A_MAX / fb.B_MAX) / fb.A_RESP) ** 2)
    assert float(value[0, 0]) == pytest.approx(want, rel=1e-9)
    assert want == pytest.approx(-0.247, abs=1e-3)


def test_follower_braking_grows_as_the_ego_cuts_in_closer():
    fb = FollowerBraking()
    # same lane, same speed: the closer in front of the follower, the more it must brake
    dxs = [60.0, 40.0, 30.0, 20.0, 14.0, 12.0, 10.0]
    value, grad, _ = _eval(fb, _scene(dxs))
    v0 = value[:, 0]
    assert (v0.diff() < 0).all(), v0
    assert v0[-1] < -0.9 * (fb.B_MAX / fb.A_RESP) ** 2  # near the braking capability
    # moving away from the follower (larger ego x) helps it; so does a faster ego
    assert (grad[X] > 0).all() and (grad[VX] > 0).all()
    # closer still the response is saturated at B_MAX: never less braking for a closer cut-in
    close, grad, _ = _eval(fb, _scene([10.0, 8.0, 6.0, 5.0, 4.6]))
    assert (close[:, 0].diff() <= 0).all() and (grad[X] >= 0).all()
    # entering the follower's lane from the next one: the braking grows as Δy → 0
    dys = [3.7, 2.8, 1.9, 1.0, 0.0]
    lat = torch.stack([_eval(fb, _scene([14.0], dy=d))[0][0, 0] for d in dys])
    assert (lat.diff() < 0).all(), lat
    assert lat[0] > 0.06 * lat[-1]  # next lane: little effect (ω(3.7 m) ≈ 0.05)
    # a follower closing in (faster by 3 m/s) must brake more than one at the same speed
    same, _, _ = _eval(fb, _scene([20.0]))
    closing, _, _ = _eval(fb, _scene([20.0 + 3.0 * DT], dv=3.0))
    assert closing[0, 0] < same[0, 0]


def test_follower_braking_gradient_in_ego_x_by_differences():
    """∂φ/∂x > 0 and equal to a central difference of the value in the ego's position."""
    fb = FollowerBraking()
    h = 1e-5
    for dx in (12.0, 20.0, 35.0):
        value, grad, _ = _eval(fb, _scene([dx]))
        up, _, _ = _eval(fb, _scene([dx + h]))
        dn, _, _ = _eval(fb, _scene([dx - h]))
        fd = (up - dn) / (2 * h)
        assert (grad[X] > 0).all()
        torch.testing.assert_close(grad[X], fd, rtol=1e-5, atol=1e-8)


# ---------------------------------------------------------------------------- gap ahead
def test_gap_ahead_penalises_closing_in_on_a_leader_not_a_follower():
    ga = GapAhead()
    dxs = [-80.0, -50.0, -30.0, -20.0, -12.0, -8.0]  # leaders ahead, closer and closer
    value, grad, _ = _eval(ga, _scene(dxs))
    v0 = value[:, 0]
    assert (v0.diff() < 0).all(), v0
    assert (grad[X] < 0).all()  # moving toward the leader costs the ego
    assert (grad[VX] < 0).all()  # so does a higher speed at the same gap (less time headway)
    # by hand: exp(-gap / (TAU_E vx + S0_E)) at a 25.5 m gap (gap ≫ 1 m: no smoothing)
    want = -math.exp(-25.5 / (ga.TAU_E * V + ga.S0_E))
    assert float(v0[2]) == pytest.approx(want, rel=1e-9)
    # closer still (down to a 0.5 m gap), never less penalised
    close, grad, _ = _eval(ga, _scene([-8.0, -6.0, -5.0]))
    assert (close[:, 0].diff() < 0).all() and (grad[X] < 0).all()
    # followers wholly behind do not count, however close
    back, grad, _ = _eval(ga, _scene([5.0, 8.0, 12.0, 40.0]))
    assert back.abs().max() == 0 and grad[X].abs().max() == 0
    # the next lane counts little
    nxt, _, _ = _eval(ga, _scene([-12.0], dy=3.7))
    assert nxt.abs().max() < 0.06 * v0[-2].abs()


# ---------------------------------------------------------------------------- the model
def _lam_min(w, rm, n_alpha=91):
    _, _, he = rm.derivatives(w).groups(rm.weight_vector())
    alpha = torch.linspace(-math.pi / 2, math.pi, n_alpha, dtype=torch.float64)
    A = -trig_combine(he, alpha[:, None].expand(-1, len(w)))
    return torch.linalg.eigvalsh(A).min(-1).values  # (A, N)


def test_response_negative_hessian_pd_on_default_support():
    w = synthetic_windows(40, seed=3)
    rm = RewardModel.response()
    lam = _lam_min(w, rm, 271)
    print(f"response reward: min eigenvalue of -H over [-pi/2, pi]: {lam.min().item():.4f}")
    assert lam.min() > 1.0
    # the response is active on these windows (a follower 14-26 m behind)
    D = rm.derivatives(w)
    assert (D.value[:, rm.feature_names.index("follower_braking")] < -0.5).all()
    lik = LaplaceLikelihood(w, rm, laplace="demo", scoring="window", rationality=None)
    lik.interpolant()
    assert lik.diagnostics()["n_regularised"] == 0


def test_response_pd_on_highd_sample():
    tracks = svo.resample(svo.read_tracks(svo.sample_data_path("highd/01_tracks.csv")), hz=5)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        w = svo.windows(tracks, stride=5)
    for rm in (RewardModel.paper(), RewardModel.response()):
        assert _lam_min(w, rm).min() > 1.0, rm.feature_set


def test_response_estimate_end_to_end():
    w = synthetic_windows(4, seed=1)
    post = svo.estimate(w, reward=RewardModel.response(), sampler="grid", seed=0, progress=False)
    assert np.isfinite(np.asarray(post.mean)).all() and len(np.asarray(post.mean)) == 4


def test_response_json_round_trip(tmp_path):
    rm = RewardModel.response(weights={"follower_braking": 0.5, "gap_ahead": 1.5}, gamma=0.9)
    d = rm.to_dict()
    assert d["features"] == "response" and d["feature_names"] == list(rm.feature_names)
    p = tmp_path / "reward.json"
    rm.save(p)
    assert json.loads(p.read_text())["features"] == "response"
    back = RewardModel.load(p)  # no features= needed
    assert back == rm and back.features == RESPONSE_FEATURES and back.feature_set == "response"
    w = synthetic_windows(3)
    a = torch.tensor([-0.5, 0.7, 2.4], dtype=torch.float64)
    torch.testing.assert_close(
        back.reward(w, w.flat_actions(), a), rm.reward(w, w.flat_actions(), a)
    )
    assert RewardModel.from_dict(d) == rm
    # the paper set records its name too; files written before the key load as the paper set
    assert RewardModel.paper().to_dict()["features"] == "paper"
    old = {k: v for k, v in RewardModel.paper().to_dict().items()
           if k not in ("features", "feature_names")}  # fmt: skip
    assert RewardModel.from_dict(old) == RewardModel.paper()
    for name in ("highd", "merge"):  # the bundled files predate the key
        assert RewardModel.load(svo.sample_data_path(f"{name}/reward.json")).feature_set == "paper"
    # a response file's weights are not the paper's, and the names must match the registry
    with pytest.raises(ValueError, match="unknown"):
        RewardModel.from_dict({**d, "features": "paper", "feature_names": None})
    with pytest.raises(ValueError, match="records features"):
        RewardModel.from_dict(d, features=PAPER_FEATURES)
    with pytest.raises(ValueError, match="unknown feature set"):
        RewardModel.from_dict({**d, "features": "nonesuch"})
    p.write_text(json.dumps({**d, "features": "nonesuch"}))
    with pytest.raises(ValueError, match="reward.json: unknown feature set"):
        RewardModel.load(p)


def test_the_shared_behind_gate_follows_the_point_it_is_evaluated_at():
    """Followers' braking and the gap ahead share Δx and the behind gate at one point (a one-entry
    memo): evaluating them at a new point, or at the same tensor changed in place, gives the values
    of a fresh evaluation."""
    from svo_infer.model.reward.features import LocalVariable
    from svo_infer.model.reward.neighbour_features import _BEHIND_MEMO, FollowerBraking, GapAhead

    w = synthetic_windows(3, seed=2)
    rm = RewardModel.response()
    ctx = rm.context(w)
    c, M = rm.local_map(w)
    T = M.shape[0]
    y = c + (w.flat_actions() @ M.reshape(T * 8, -1).T).reshape(len(w), T, 8)
    fb, ga = FollowerBraking(), GapAhead()
    v = LocalVariable(*y.unbind(-1))
    first = [f.evaluate(v, ctx)[0] for f in (fb, ga)]
    y[..., 0] -= 4.0  # the same tensors (views of y), moved 4 m back in place
    moved = [f.evaluate(v, ctx)[0] for f in (fb, ga)]
    _BEHIND_MEMO[0] = None
    fresh = [f.evaluate(LocalVariable(*y.clone().unbind(-1)), ctx)[0] for f in (fb, ga)]
    for a, b, c0 in zip(moved, fresh, first, strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
        assert not torch.equal(a, c0)


def test_gated_features_on_their_active_entries_equal_the_dense_evaluation(monkeypatch):
    """Followers' braking, the gap ahead and the merger gap are evaluated on the (row, step,
    neighbour) entries their compact gates leave active: on the bundled HighD windows (and with a
    merger moving in) the derivatives equal the dense evaluation of every entry to rounding."""
    import svo_infer.model.reward.neighbour_features as nf

    wins = svo.windows(svo.resample(svo.read_tracks(svo.sample_data_path("highd/01_tracks.csv")), hz=5), stride=40)
    wins.neighbours = wins.neighbours.clone()
    wins.neighbours[::3, 0, :, 3] = 0.7  # some neighbours moving laterally
    rm = RewardModel.response()
    u = wins.flat_actions() + 0.3
    fast = rm.derivatives(wins, u)
    monkeypatch.setattr(nf, "_COMPACT_BELOW", 0.0)
    dense = rm.derivatives(wins, u)
    for name in ("value", "grad", "hess"):
        a, b = getattr(fast, name), getattr(dense, name)
        torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-12 * float(b.abs().max()))
    names = rm.feature_names
    for f in ("follower_braking", "gap_ahead", "merger_gap"):
        assert fast.grad[:, names.index(f)].abs().max() > 1e-3  # each exercised
