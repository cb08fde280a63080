"""The simulator of drivers with known SVO (svo_infer.sim)."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
import torch

from svo_infer.data import read_highd, read_ngsim, resample, windows
from svo_infer.model.reward import RewardModel
from svo_infer.sim import (
    MERGE_EGO,
    MERGE_TARGET,
    Vehicle,
    highway,
    maxent_plan,
    merge,
    min_gap,
    simulate,
    write_scenario,
)
from svo_infer.sim.planner import _Context

# generator -> file -> loader tolerances (SI units)
NGSIM_TOL = {"x": 0.05, "y": 0.05, "vx": 0.25, "vy": 0.1}  # [m, m, m/s, m/s] max abs
# (feet at 3 decimals + the loader's Savitzky-Golay smoothing of the piecewise-quadratic motion)
HIGHD_TOL = {"x": 1e-5, "y": 1e-5, "vx": 1e-5, "vy": 1e-5, "ax": 1e-5, "ay": 1e-5}


@pytest.fixture(scope="module")
def merge_run():
    return merge(seed=0)


@pytest.fixture(scope="module")
def small_highway():
    return highway(n_lanes=2, length_s=6.0, n_vehicles=8, n_controlled=5, seed=1)


def test_determinism():
    a, ta = merge(seed=3, duration=2.0)
    b, tb = merge(seed=3, duration=2.0)
    c, _ = merge(seed=4, duration=2.0)
    pd.testing.assert_frame_equal(a, b)
    pd.testing.assert_frame_equal(ta, tb)
    assert not np.allclose(a["x"], c["x"])


def test_ngsim_roundtrip(merge_run, tmp_path):
    tracks, truth = merge_run
    paths = write_scenario(tracks, truth, tmp_path, formats=("ngsim-txt", "ngsim-csv"))
    for fmt in ("ngsim-txt", "ngsim-csv"):
        back = read_ngsim(paths[fmt])
        assert back.attrs["frame_rate"] == 10.0 and len(back) == len(tracks)
        m = back.merge(tracks, on=["vehicle_id", "frame"], suffixes=("", "_sim"))
        assert len(m) == len(tracks)
        for c, tol in NGSIM_TOL.items():
            err = np.abs(m[c] - m[c + "_sim"]).max()
            assert err < tol, (fmt, c, err)
        assert (m["lane_id"] == m["lane_id_sim"]).all()
        np.testing.assert_allclose(m["length"], m["length_sim"], atol=1e-3)
    assert pd.read_csv(paths["truth"]).shape[0] == len(truth)


def test_highd_roundtrip(small_highway, tmp_path):
    tracks, truth = small_highway
    assert tracks.attrs["frame_rate"] == 25.0
    paths = write_scenario(tracks, truth, tmp_path, formats=("highd",))
    back = read_highd(paths["highd"])
    assert back.attrs["frame_rate"] == 25.0 and len(back) == len(tracks)
    m = back.merge(tracks, on=["vehicle_id", "frame"], suffixes=("", "_sim"))
    assert len(m) == len(tracks)
    for c, tol in HIGHD_TOL.items():
        assert np.abs(m[c] - m[c + "_sim"]).max() < tol, c
    assert (m["preceding_id"] == m["preceding_id_sim"]).all()


def test_highd_from_10hz_table(merge_run, tmp_path):
    """A 10 Hz table is upsampled to HighD's 25 Hz by linear interpolation."""
    tracks, truth = merge_run
    paths = write_scenario(tracks, truth, tmp_path, formats=("highd",))
    back = read_highd(paths["highd"])
    assert back.attrs["frame_rate"] == 25.0
    assert back["t"].max() == pytest.approx(tracks["t"].max())
    m = back.merge(tracks, on=["vehicle_id", "t"], suffixes=("", "_sim"))  # common instants
    assert len(m) > 0.9 * len(tracks) / 2
    assert np.abs(m["x"] - m["x_sim"]).max() < 1e-4


def test_merge_shape(merge_run):
    tracks, truth = merge_run
    tg = tracks[tracks["vehicle_id"] == MERGE_TARGET].set_index("frame")
    eg = tracks[tracks["vehicle_id"] == MERGE_EGO].set_index("frame")
    assert tracks["t"].max() == pytest.approx(16.0)
    assert tracks.attrs["safety_interventions"] == 0  # no safety layer: plans run as drawn
    v = tg["vx"]
    # the target's speed dips, then recovers
    assert v.min() < v.iloc[0] - 1.5
    assert v.iloc[-1] > v.min() + 2.0
    t_min = tg["t"][v.idxmin()]
    assert 5.0 < t_min < 11.0
    # the ego is fast, starts in the next lane, ends in the target's lane ahead of it
    assert eg["vx"].iloc[0] > 15.0 and v.iloc[0] < 8.0
    assert eg["lane_id"].iloc[0] != tg["lane_id"].iloc[0]
    assert eg["lane_id"].iloc[-1] == tg["lane_id"].iloc[-1]
    assert eg["x"].iloc[-1] > tg["x"].iloc[-1] + 10.0
    assert (tg["preceding_id"].iloc[-1]) == MERGE_EGO
    # no collisions
    gap = min_gap(tracks)
    assert gap[0] > 2.0, gap
    # SVO truth: target yields (3π/4) then re-accelerates (π/8); ego 0 then π/4
    ta = truth[truth["vehicle_id"] == MERGE_TARGET].set_index("t")["alpha"]
    assert ta.loc[0.0] == pytest.approx(3 * math.pi / 4) and ta.iloc[-1] == pytest.approx(
        math.pi / 8
    )
    ea = truth[truth["vehicle_id"] == MERGE_EGO].set_index("t")["alpha"]
    assert ea.loc[0.0] == pytest.approx(0.0) and ea.iloc[-1] == pytest.approx(math.pi / 4)


def test_merge_windows_build(merge_run):
    tracks, _ = merge_run
    w = windows(resample(tracks, 5), vehicle_id=[MERGE_EGO, MERGE_TARGET])
    assert w.horizon == 15 and len(w) == 2 * (81 - 14)
    assert float(w.residual.max()) < 0.05


@pytest.mark.parametrize("seed", range(6))
def test_merge_no_collision_without_safety_layer(seed):
    """merge() runs its MaxEnt drivers without the safety layer; its geometry keeps them apart
    (the docstring promises gaps above 10 m for seeds 0–5)."""
    tracks, _ = merge(seed=seed)
    assert min_gap(tracks)[0] > 10.0
    assert tracks.attrs["reward"]["weights"]["speed"] == pytest.approx(20.0)  # default × 5


def test_truth_covers_controlled(small_highway, merge_run):
    for tracks, truth in (small_highway, merge_run):
        ctrl = set(tracks.attrs["controlled"])
        assert set(truth["vehicle_id"]) == ctrl
        for vid in ctrl:
            frames = tracks.loc[tracks["vehicle_id"] == vid, "frame"].to_numpy()
            np.testing.assert_array_equal(truth.loc[truth["vehicle_id"] == vid, "frame"], frames)
        assert list(truth.columns[:4]) == ["vehicle_id", "t", "frame", "alpha"]
        assert np.isfinite(truth["alpha"]).all()


def test_alpha_zero_tracks_desired_speed_better():
    """Same situation (alone on the road, 5 m/s below the desired speed): the individualistic
    driver approaches its desired speed; the martyr-like one (3π/4) does not."""
    pairs = []
    for rep in range(2):
        for a in (0.0, 3 * math.pi / 4):
            pairs.append((a, rep))
    vehicles = [
        Vehicle(
            10 + i, x=1000.0 * i, vx=20.0, lane=1, desired_speed=25.0, controller="maxent", alpha=a
        )
        for i, (a, _) in enumerate(pairs)
    ]
    tracks, truth = simulate(vehicles, 8.0, hz=5.0, seed=0)
    dev = tracks.assign(d=(tracks["vx"] - 25.0).abs()).groupby("vehicle_id")["d"].mean()
    alpha = truth.groupby("vehicle_id")["alpha"].first()
    d0 = dev[alpha.index[alpha == 0.0]]
    d3 = dev[alpha.index[alpha != 0.0]]
    assert d0.max() < d3.min()
    final = tracks.groupby("vehicle_id")["vx"].last()
    assert (final[d0.index] > 21.0).all()


def test_fast_derivatives_match_reward_model(merge_run):
    tracks, _ = merge_run
    w = windows(resample(tracks, 5), vehicle_id=[MERGE_EGO, MERGE_TARGET])[::10]
    r = RewardModel()
    a = torch.linspace(-1.0, 2.5, len(w), dtype=torch.float64)
    u = w.flat_actions()
    _, g, H = r.derivatives(w, u).groups(r.weight_vector())
    ca, sa = torch.cos(a), torch.sin(a)
    g_ref = g[:, 0] + ca[:, None] * g[:, 1] + sa[:, None] * g[:, 2]
    H_ref = H[:, 0] + ca[:, None, None] * H[:, 1] + sa[:, None, None] * H[:, 2]
    ctx = _Context(r, w, a)
    g2, H2 = ctx.grad_hess(u)
    torch.testing.assert_close(g2, g_ref)
    torch.testing.assert_close(H2, H_ref)
    torch.testing.assert_close(ctx.value(u), r.reward(w, u, a))


def test_maxent_noise_is_laplace_gaussian(merge_run):
    """Draws of the longitudinal plan have mean u* and covariance (−H_xx)⁻¹."""
    tracks, _ = merge_run
    w1 = windows(resample(tracks, 5), vehicle_id=MERGE_TARGET)[20:21]
    r = RewardModel()
    a1 = torch.full((1,), 3 * math.pi / 4, dtype=torch.float64)
    _, u1, _ = maxent_plan(r, w1, a1, newton_steps=8, noise=0.0)
    n = 3000
    w = w1[np.zeros(n, dtype=np.int64)]
    alpha = a1.expand(n)
    gen = torch.Generator().manual_seed(0)
    u_s, u_opt, info = maxent_plan(r, w, alpha, u1.expand(n, -1), newton_steps=0, generator=gen)
    assert info["floored"] == 0
    ctx = _Context(r, w1, alpha[:1])
    g, H = ctx.grad_hess(u_opt[:1])
    assert g[0, 0::2].abs().max() < 1e-6  # optimum over ax
    cov = torch.linalg.inv(-H[0, 0::2][:, 0::2])
    dx = u_s[:, 0::2] - u_opt[:, 0::2]
    emp = dx.T @ dx / n
    assert torch.allclose(emp.diagonal(), cov.diagonal(), rtol=0.12)
    torch.testing.assert_close(u_s[:, 1::2], u_opt[:, 1::2])  # lateral actions prescribed
    assert dx.mean(0).abs().max() < 4 * cov.diagonal().sqrt().max() / math.sqrt(n)


def test_sample_data_reads_back():
    from pathlib import Path

    root = Path(__file__).resolve().parents[2] / "svo_infer" / "sample_data"
    for name in ("ngsim_merge.txt", "ngsim_merge.csv"):
        t = read_ngsim(root / "merge" / name)
        assert {MERGE_TARGET, MERGE_EGO} <= set(t["vehicle_id"])
        assert t.attrs["frame_rate"] == 10.0
    h = read_highd(root / "highd" / "01_tracks.csv")
    assert h.attrs["frame_rate"] == 25.0 and 20 <= h["vehicle_id"].nunique() <= 40
    assert 30.0 <= h["t"].max() - h["t"].min() <= 60.0
    for sub, tracks in (("merge", t), ("highd", h)):
        truth = pd.read_csv(root / sub / "truth.csv")
        assert set(truth["vehicle_id"]) <= set(tracks["vehicle_id"])


# ---------------------------------------------------------------------------- drivers' own tastes
def _lone_drivers(scales, vx=20.0, desired=25.0):
    """MaxEnt drivers alone on the road (1 km apart), one per entry of ``scales`` (a
    weight_scale dict or None), individualistic, 5 m/s below their desired speed."""
    return [
        Vehicle(10 + i, x=1000.0 * i, vx=vx, lane=1, desired_speed=desired, controller="maxent",
                alpha=0.0, weight_scale=ws)
        for i, ws in enumerate(scales)
    ]


def test_weight_scale_unknown_feature_raises():
    vehicles = _lone_drivers([None, {"sped": 2.0}])
    with pytest.raises(ValueError, match=r"vehicle 11.*'sped'"):
        simulate(vehicles, 1.0, hz=5.0)
    with pytest.raises(ValueError, match="Vehicle 3: weight_scale is for a 'maxent' driver"):
        Vehicle(3, x=0.0, vx=20.0, lane=1, desired_speed=25.0, weight_scale={"speed": 2.0})
    with pytest.raises(ValueError, match="finite and ≥ 0"):
        _lone_drivers([{"speed": -1.0}])


def test_weight_scale_of_one_is_no_scale_bit_for_bit():
    a, ta = simulate(_lone_drivers([None, None]), 3.0, hz=5.0, seed=4, noise=1.0)
    b, tb = simulate(_lone_drivers([{"speed": 1.0}, None]), 3.0, hz=5.0, seed=4, noise=1.0)
    pd.testing.assert_frame_equal(a, b, check_exact=True)
    pd.testing.assert_frame_equal(ta, tb, check_exact=True)
    assert (tb["progress_scale"] == 1.0).all()


def test_speed_weight_scale_closes_the_speed_gap_faster():
    """Same start, no noise: the driver with the speed weight ×2 is nearer its desired speed at
    every time after the start than the default one, and that one than the driver with ×0.5."""
    scales = [{"speed": 2.0}, None, {"speed": 0.5}]
    tracks, truth = simulate(_lone_drivers(scales), 4.0, hz=5.0, seed=0, noise=0.0)
    gap = (25.0 - tracks.pivot(index="t", columns="vehicle_id", values="vx")).iloc[1:]
    assert (gap[10] < gap[11]).all() and (gap[11] < gap[12]).all()
    assert (gap > 0).all().all()  # still below the desired speed: the comparison is of progress
    ps = truth.groupby("vehicle_id")["progress_scale"].first()
    assert ps.to_dict() == {10: 2.0, 11: 1.0, 12: 0.5}


def test_highway_progress_scale_truth_and_unchanged_scene():
    kw = dict(n_lanes=3, length_s=6.0, n_vehicles=12, seed=2, hz=5)
    base, tb = highway(**kw)
    # the scene of seed 2 as the simulator gave it before drivers had tastes (pinned numbers)
    last = base[base["frame"] == base["frame"].max()]
    assert last["x"].sum() == pytest.approx(1181.108881858776, rel=1e-12)
    assert last["vx"].sum() == pytest.approx(345.4208097339206, rel=1e-12)
    assert sorted(base.attrs["controlled"]) == [2, 3, 6, 10, 11]
    tracks, truth = highway(**kw, progress_scale=(0.5, 2.0))
    assert (tb["progress_scale"] == 1.0).all()
    per = truth.groupby("vehicle_id")["progress_scale"].agg(["min", "max"])
    assert (per["min"] == per["max"]).all()  # one factor per driver, constant over the run
    assert per["min"].between(0.5, 2.0).all() and per["min"].nunique() == len(per)
    assert list(truth.columns).index("progress_scale") == list(truth.columns).index("desired_speed") + 1
    # the same scene: drivers, α, desired speeds and initial states; only the drivers differ
    assert tracks.attrs["controlled"] == base.attrs["controlled"]
    cols = ["vehicle_id", "t", "alpha", "desired_speed"]
    pd.testing.assert_frame_equal(truth[cols], tb[cols], check_exact=True)
    f0 = ["vehicle_id", "x", "vx", "y", "length"]
    pd.testing.assert_frame_equal(tracks[tracks["frame"] == 0][f0], base[base["frame"] == 0][f0])
    moved = tracks.set_index(["vehicle_id", "frame"])["vx"] - base.set_index(["vehicle_id", "frame"])["vx"]
    assert moved.abs().groupby(level=0).max()[base.attrs["controlled"]].min() > 0


def test_highway_desired_speed_sd():
    _, truth = highway(n_lanes=2, length_s=0.4, n_vehicles=8, seed=1, hz=5, truck_share=0.0,
                       desired_speed_sd=0.0)
    assert set(truth["desired_speed"].round(12)) <= {32.0, 29.0}
    with pytest.raises(ValueError, match="progress_scale"):
        highway(n_vehicles=4, length_s=0.4, progress_scale=(2.0, 1.0))
