"""Merge events (svo_infer.analysis.events.find_merges): roles, outcomes and times on hand-made
tables (slow cut-ins, a tapering ramp, renumberings, flicker), on the simulator's merges
(svo_infer.sim.merges) and on those merges written as INTERACTION (CSV + lanelet2 map) and
CommonRoad (XML) files and read back."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import torch

import svo_infer as svo
import svo_infer.data as D
from svo_infer.analysis.events import EVENT_COLUMNS, find_merges, merges
from svo_infer.data.schema import finalize_tracks
from svo_infer.sim.merges import curved_merge_pairs, merge_pairs

W = 3.7  # [m] lane width


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    """One torch thread: the planners' small tensors run ~100x slower with contended threads."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def _table(vehicles, hz=10.0, n=100, lane_of=None, lanes=None):
    """A canonical table from ``{id: (x0 [m], v [m/s], y(t) function [m])}``; lane from y
    (``lane_of(x, y)`` when given, else lanes of width W), ``attrs["lanes"] = lanes``."""
    rows = []
    t = np.arange(n) / hz
    for vid, (x0, v, yf) in vehicles.items():
        y = np.broadcast_to(np.asarray(yf(t), np.float64), t.shape)
        x = x0 + v * t
        lane = 1 + np.floor(-y / W).astype(np.int64) if lane_of is None else lane_of(x, y)
        rows.append(
            pd.DataFrame(
                {
                    "recording": "hand",
                    "vehicle_id": vid,
                    "frame": np.arange(n),
                    "t": t,
                    "x": x,
                    "y": y,
                    "vx": v,
                    "vy": np.gradient(y, t),
                    "ax": 0.0,
                    "ay": 0.0,
                    "speed": v,
                    "length": 4.5,
                    "width": 1.8,
                    "lane_id": lane,
                }
            )
        )
    out = finalize_tracks(
        pd.concat(rows, ignore_index=True), source="hand", fmt="sim", frame_rate=hz
    )
    if lanes is not None:
        out.attrs["lanes"] = lanes
    return out


def _lc(t0, dur=3.0, a=3, b=2):
    """y(t) of a minimum-jerk lane change from lane a to lane b starting at t0 [s]."""
    ya, yb = -(a - 0.5) * W, -(b - 0.5) * W

    def y(t):
        s = np.clip((t - t0) / dur, 0.0, 1.0)
        return ya + (yb - ya) * (10 * s**3 - 15 * s**4 + 6 * s**5)

    return y


def _lane(k):
    return lambda t: np.full_like(t, -(k - 0.5) * W)


def test_yield_and_merge_behind_on_hand_made_tracks():
    # M (1) in lane 3 changes to lane 2 at 3-6 s; A (2) in lane 2 starts 5 m behind M and is
    # slower: at the crossing (4.5 s) it is behind M -> A yielded. B (3) 60 m back is too far.
    tr = _table({1: (0.0, 12.0, _lc(3.0)), 2: (-5.0, 10.0, _lane(2)), 3: (-60.0, 10.0, _lane(2))})
    ev = find_merges(tr)
    assert list(ev.columns) == EVENT_COLUMNS
    assert len(ev) == 1
    e = ev.iloc[0]
    assert (e.merging_id, e.lag_id, e.other_id, e.from_lane, e.to_lane) == (1, 2, 0, 3, 2)
    assert e.outcome == "yield" and bool(e.yielded)
    assert e.t_cross == pytest.approx(4.5, abs=0.1)  # half-way through the 3 s lane change
    assert e.dx_start == pytest.approx(5.0) and e.dv_start == pytest.approx(2.0)
    assert e.t_start == 0.0 and e.start_censored
    # the same with A ahead and faster: M merges behind it
    tr = _table({1: (0.0, 10.0, _lc(3.0)), 2: (5.0, 12.0, _lane(2))})
    e = find_merges(tr).iloc[0]
    assert e.outcome == "merge_behind" and not bool(e.yielded) and e.lag_id == 2
    assert e.dx_cross == pytest.approx(-(5.0 + 2.0 * e.t_cross))


def test_interaction_start_is_the_first_frame_within_distance():
    # A starts 60 m behind M and closes at 6 m/s: within 40 m from t = 20/6 s
    tr = _table({1: (0.0, 10.0, _lc(7.0)), 2: (-60.0, 16.0, _lane(2))}, n=120)
    e = find_merges(tr, distance=40.0).iloc[0]
    assert e.t_start == pytest.approx(20.0 / 6.0, abs=0.1) and not e.start_censored
    assert abs(e.dx_start) <= 40.0
    assert find_merges(tr, distance=5.0).iloc[0].outcome == "none"  # 9 m behind M at the crossing


def test_the_contested_vehicle_is_the_lag_vehicle():
    # lane 2: L 12 m ahead of M, F alongside M then dropping back; M merges between them.
    # At the crossing both bracket M; F came closest to M before the crossing -> lag = F.
    tr = _table({1: (0.0, 12.0, _lc(3.0)), 2: (14.0, 12.0, _lane(2)), 3: (0.5, 10.0, _lane(2))})
    e = find_merges(tr).iloc[0]
    assert (e.lag_id, e.other_id, e.outcome) == (3, 2, "yield")


def test_flicker_and_renumbering_are_not_lane_changes():
    # a centre on the boundary (lane id flickering) and a lane renumbering without lateral motion
    y_flick = lambda t: -2 * W + 0.05 * np.sin(40 * t)  # noqa: E731
    tr = _table({1: (0.0, 12.0, y_flick), 2: (0.0, 12.0, _lane(2))})
    assert len(find_merges(tr)) == 0
    tr = _table({1: (0.0, 12.0, _lane(2))})
    tr.loc[tr["t"] >= 5.0, "lane_id"] = 3  # renumbered: a lane added on the left
    assert len(find_merges(tr)) == 0


def test_no_partner_gives_outcome_none():
    e = find_merges(_table({1: (0.0, 12.0, _lc(3.0))})).iloc[0]
    assert e.outcome == "none" and e.lag_id == 0 and pd.isna(e.yielded)


def test_deprecated_alias_warns_and_agrees():
    tr = _table({1: (0.0, 12.0, _lc(3.0)), 2: (-5.0, 10.0, _lane(2))})
    with pytest.warns(DeprecationWarning, match="find_merges"):
        old = merges(tr)
    pd.testing.assert_frame_equal(old, find_merges(tr))


# ----------------------------------------------------------------------------------------------
# lanes from a lane table: an on-ramp (lane 3, not through) beside lanes 1 and 2


def _ramp_right(s, taper):
    """Right bound [m] of the ramp at arc length s: lane 3's (-3W), converging on lane 2's
    right bound (-2W) over ``taper = (s0, s1)``."""
    if taper is None:
        return np.full_like(np.asarray(s, np.float64), -3 * W)
    f = np.clip((np.asarray(s, np.float64) - taper[0]) / (taper[1] - taper[0]), 0.0, 1.0)
    return -3 * W + W * f


def _ramp_centre(s, taper):
    return 0.5 * (-2 * W + _ramp_right(s, taper))


def _ramp_table(ramp_end=300.0, taper=None, through=True, taper_lane=3):
    """Lane table: lanes 1, 2 (through) over -100..1000 m, lane 3 (an on-ramp) from -100 m to
    ``ramp_end`` in 10 m pieces, tapering over ``taper``; the ramp's pieces in the taper carry
    ``taper_lane`` (2: a map that numbers the ramp's last lanelet as the lane it tapers into).
    ``through=False``: without the ``through`` column."""
    rows = [(k, -100.0, 1000.0, -(k - 0.5) * W, W, k, True) for k in (1, 2)]
    edges = np.arange(-100.0, ramp_end + 1e-9, 10.0)
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        m = 0.5 * (a + b)
        right = float(_ramp_right(m, taper))
        lane = taper_lane if taper is not None and m >= taper[0] else 3
        rows.append((lane, a, b, 0.5 * (-2 * W + right), -2 * W - right, 3, False))
    cols = ["lane_id", "s_start", "s_end", "d_centre", "width", "lanelet_id", "through"]
    table = {c: [r[i] for r in rows] for i, c in enumerate(cols)}
    if not through:
        del table["through"]
    return table


def _cut_in(t0, dur=4.0, across=0.5):
    """y(t) [m]: a slow cut-in from ``across`` m right of the lane 2|3 boundary to ``across`` m
    left of it (minimum jerk over ``dur`` s from ``t0``)."""

    def y(t):
        s = np.clip((t - t0) / dur, 0.0, 1.0)
        return -2 * W - across + 2 * across * (10 * s**3 - 15 * s**4 + 6 * s**5)

    return y


def _window_move(tr, e, yf, hz=10.0, dwell=10):
    """M's lateral move over the rule's frames: the crossing - dwell .. crossing + dwell - 1
    (no flicker: the last frame in the old lane is the one before the crossing)."""
    t = e.t_cross
    return float(yf(np.array([t + (dwell - 1) / hz]))[0] - yf(np.array([t - dwell / hz]))[0])


@pytest.mark.parametrize("v", [1.0, 2.0, 3.0])
def test_slow_cut_in_is_a_merge(v):
    # M (1) on the ramp cuts in at v m/s, moving ~0.8 m in +-1 s; F (2) in lane 2 6 m behind,
    # P (3) 30 m ahead: F came closest -> lag F, M went first (yield)
    yf = _cut_in(3.0)
    tr = _table(
        {1: (0.0, v, yf), 2: (-6.0, v, _lane(2)), 3: (30.0, v, _lane(2))}, lanes=_ramp_table()
    )
    ev = find_merges(tr)
    assert len(ev) == 1, ev
    e = ev.iloc[0]
    assert (e.merging_id, e.lag_id, e.other_id, e.outcome, e.kind) == (1, 2, 3, "yield", "on_ramp")
    assert (e.from_lane, e.to_lane) == (3, 2)
    assert e.t_cross == pytest.approx(5.1)  # y = -2W at 5.0 s is still lane 3; 5.1 s: lane 2
    move = _window_move(tr, e, yf)
    assert 0.6 < move < 1.0  # the case: ~0.8 m in +-1 s
    assert e.lateral_m == pytest.approx(move)
    # the rule's threshold: clip(0.02 x 1.9 s x v, 0.1 W, 0.4 W) = 0.1 W at these speeds
    assert e.lateral_need_m == pytest.approx(0.1 * W) and e.lane_width == pytest.approx(W)
    # the fixed 1.5 m of earlier releases misses it
    assert len(find_merges(tr, min_lateral_m=1.5)) == 0


def test_lateral_threshold_scales_with_speed():
    # a drift of 1 m across the lane 1|2 boundary in 4 s (0.475 m over the rule's 1.9 s):
    # at 5 m/s the rule asks 0.1 W = 0.37 m (a merge), at 30 m/s 0.02 x 57 m = 1.14 m (none)
    drift = lambda t: -W - 0.5 + 1.0 * np.clip((t - 3.0) / 4.0, 0, 1)  # noqa: E731
    e = find_merges(_table({1: (0.0, 5.0, drift)})).iloc[0]
    assert e.lateral_m == pytest.approx(0.475) and e.lateral_need_m == pytest.approx(0.1 * W)
    ev = find_merges(_table({1: (0.0, 30.0, drift)}))
    assert len(ev) == 0 and ev.attrs["rejected"]["lateral"] == 1
    # a 4 s lane change at 30 m/s moves ~2.8 m: a merge
    e = find_merges(_table({1: (0.0, 30.0, _lc(3.0, dur=4.0, a=2, b=1))})).iloc[0]
    assert e.lateral_need_m == pytest.approx(0.02 * 30.0 * 1.9) and e.lateral_m > 2.5
    assert e.lane_width == pytest.approx(W) and e.kind == "lane_change"
    # the cap: 0.4 W (at 40 m/s the slope would ask 1.52 m)
    e = find_merges(_table({1: (0.0, 40.0, _lc(3.0, dur=4.0, a=2, b=1))})).iloc[0]
    assert e.lateral_need_m == pytest.approx(0.4 * W)


def _taper_lanes(numbering):
    """Lane of (x, y) on the tapering ramp of :func:`test_tapering_ramp_two_ramp_cars`:
    ``"fixed"``, the ramp's number until its centre crosses into lane 2; ``"map"``, the ramp's
    last lanelet (from 125 m) numbered as lane 2."""

    def lane_of(x, y):
        ramp = y < -2 * W
        own = np.where(ramp, 3, np.where(y < -W, 2, 1))
        if numbering == "map":
            own = np.where(ramp & (x >= 125.0), 2, own)
        return own

    return lane_of


def test_tapering_ramp_two_ramp_cars():
    # A ramp tapering over 125-250 m; two ramp cars, R1 (11) 15 m ahead of R2 (12); lane 2:
    # F (1) 22 m ahead of R2, B (2) 30 m behind it; all at 8 m/s. R2 merges first (at 5 s,
    # x = 120 m) behind F, while R1 is still on the ramp, in its taper; R1 follows the taper
    # and merges at ~8 s, behind F, R2 now behind it. The partner of R2 is the main-lane car F,
    # not R1 (the nearest car ahead, which merges too).
    taper = (125.0, 250.0)

    def ramp_car(x0, t0):
        def y(t):
            s = np.clip((t - t0) / 3.0, 0.0, 1.0)
            sig = 10 * s**3 - 15 * s**4 + 6 * s**5
            return (1 - sig) * _ramp_centre(x0 + 8.0 * t, taper) + sig * (-1.5 * W)

        return y

    cars = {
        11: (95.0, 8.0, ramp_car(95.0, 6.5)),
        12: (80.0, 8.0, ramp_car(80.0, 3.5)),
        1: (102.0, 8.0, _lane(2)),
        2: (50.0, 8.0, _lane(2)),
    }
    # the ramp's number kept until the centre crosses (what the loaders give): both merges
    tr = _table(cars, n=140, lane_of=_taper_lanes("fixed"), lanes=_ramp_table(250.0, taper))
    ev = find_merges(tr).set_index("merging_id")
    assert sorted(ev.index) == [11, 12]
    assert (ev.kind == "on_ramp").all() and (ev.outcome == "merge_behind").all()
    assert (ev.loc[12, "lag_id"], ev.loc[12, "other_id"]) == (1, 2)
    assert (ev.loc[11, "lag_id"], ev.loc[11, "other_id"]) == (1, 12)
    assert ev.loc[12, "t_cross"] == pytest.approx(5.0, abs=0.11)  # y = -2W at 5.0 s
    assert ev.loc[11, "dx_cross"] == pytest.approx(-7.0) and ev.loc[12, "dx_cross"] == pytest.approx(-22.0)
    # the map numbers the ramp's last lanelet as lane 2: R1 carries the target lane's number
    # while on the ramp, and is the nearest lane-2 car ahead of R2 at R2's crossing
    tr = _table(cars, n=140, lane_of=_taper_lanes("map"), lanes=_ramp_table(250.0, taper, taper_lane=2))
    at = tr[(tr["frame"] == 51) & (tr["lane_id"] == 2)]
    ahead = at[at["x"] > 80.0 + 8.0 * 5.1].sort_values("x")
    assert int(ahead["vehicle_id"].iloc[0]) == 11  # "any car in lane 2" would take R1
    ev = find_merges(tr)
    e = ev.set_index("merging_id").loc[12]
    assert (e.lag_id, e.other_id, e.outcome) == (1, 2, "merge_behind")
    assert ev.attrs["partners_not_through"] >= 1
    # R1's renumbering at 125 m (y follows the ramp) is no crossing, its crossing is not seen
    assert list(ev["merging_id"]) == [12] and ev.attrs["rejected"]["lateral"] >= 1


def test_renumbering_onto_a_through_lane_is_not_a_merge():
    # a car on the ramp (lane 3) at a flat y (+-2 cm noise) whose number becomes 2 at 5 s (a
    # map that numbers its lanelets so), a lane-2 car beside it: no merge
    rng = np.random.default_rng(0)
    noise = 0.02 * rng.standard_normal(100)
    tr = _table(
        {1: (0.0, 10.0, lambda t: -2.5 * W + noise), 2: (-5.0, 10.0, _lane(2))},
        lanes=_ramp_table(),
    )
    tr.loc[(tr["vehicle_id"] == 1) & (tr["t"] >= 5.0), "lane_id"] = 2
    ev = find_merges(tr)
    assert len(ev) == 0 and ev.attrs["rejected"]["lateral"] == 1
    assert ev.attrs["through_rule"] == {"hand": "through_column"}
    # renumbered while drifting 0.475 m (over the rule's frames) AWAY from lane 2: no merge
    drift = lambda t: -2.5 * W - 0.25 * t  # noqa: E731
    tr = _table({1: (0.0, 5.0, drift), 2: (-5.0, 5.0, _lane(2))}, lanes=_ramp_table())
    tr.loc[(tr["vehicle_id"] == 1) & (tr["t"] >= 5.0), "lane_id"] = 2
    ev = find_merges(tr)
    assert len(ev) == 0 and ev.attrs["rejected"]["lateral"] == 1
    assert len(find_merges(tr, min_lateral_m=0.4)) == 1  # the fixed rule: |dy|, any direction


def test_hovering_on_a_boundary_is_not_a_merge():
    # the centre swings +-0.15 m about the lane 2|3 boundary (period 4 s: 2 s in each lane)
    yf = lambda t: -2 * W + 0.15 * np.sin(2 * np.pi * (t + 0.05) / 4.0)  # noqa: E731
    tr = _table({1: (0.0, 5.0, yf), 2: (-5.0, 5.0, _lane(2))}, lanes=_ramp_table())
    ev = find_merges(tr)
    assert len(ev) == 0 and ev.attrs["rejected"]["lateral"] >= 3


def test_flicker_during_a_cut_in_is_bridged():
    # a slow cut-in whose centre jitters (+-10 cm, alternating frames) on the boundary: the
    # lane id flickers for a few frames; one merge, crossing at the first frame from which M
    # stays in lane 2
    base = _cut_in(3.0)
    yf = lambda t: base(t) + 0.1 * (-1.0) ** np.round(10 * t)  # noqa: E731
    tr = _table({1: (0.0, 2.0, yf), 2: (-6.0, 2.0, _lane(2))}, lanes=_ramp_table())
    lane = tr.loc[tr["vehicle_id"] == 1, "lane_id"].to_numpy()
    assert (lane[1:] != lane[:-1]).sum() >= 3  # the case: flicker
    stay = int(np.flatnonzero(lane != 2).max()) + 1
    ev = find_merges(tr)
    assert len(ev) == 1
    e = ev.iloc[0]
    assert e.frame_cross == stay and (e.lag_id, e.outcome) == (2, "yield")


def test_changes_into_a_lane_that_is_not_through():
    # a lane-2 car moving onto the ramp (lane 3): no merge
    tr = _table({1: (0.0, 12.0, _lc(3.0, a=2, b=3)), 2: (-5.0, 12.0, _lane(3))}, lanes=_ramp_table())
    ev = find_merges(tr)
    assert len(ev) == 0 and ev.attrs["rejected"]["into_non_through"] == 1
    # the "through" column decides the kind; without it, the end of the lane (a ramp that ends
    # 900 m ahead is a through lane by that rule)
    tr = _table({1: (0.0, 12.0, _lc(3.0)), 2: (-5.0, 10.0, _lane(2))}, lanes=_ramp_table(1000.0))
    assert find_merges(tr).iloc[0].kind == "on_ramp"
    tr.attrs["lanes"] = _ramp_table(1000.0, through=False)
    ev = find_merges(tr)
    assert ev.iloc[0].kind == "lane_change" and ev.attrs["through_rule"]["hand"] == "lane_end_from_table"
    tr.attrs["lanes"] = _ramp_table(200.0, through=False)
    assert find_merges(tr).iloc[0].kind == "on_ramp"  # ends 144 m ahead of M's crossing


def test_bad_through_column():
    lanes = _ramp_table()
    lanes["through"] = ["yes"] * len(lanes["lane_id"])
    tr = _table({1: (0.0, 12.0, _lc(3.0))}, lanes=lanes)
    with pytest.raises(ValueError, match="through.*boolean"):
        find_merges(tr)


def test_bundled_merge_sample():
    """The bundled merge (svo_infer.sim.merge): the ego 2 merges in front of the target 1."""
    tr = svo.read_tracks(svo.sample_data_path("merge/ngsim_merge.txt"))
    ev = find_merges(tr)
    assert len(ev) == 1
    e = ev.iloc[0]
    assert (e.merging_id, e.lag_id, e.outcome, e.from_lane, e.to_lane) == (2, 1, "yield", 3, 2)


@pytest.fixture(scope="module")
def scenario():
    return curved_merge_pairs(8, seed=0, mode="svo")


def _check_roles(ev, pairs, kind=True):
    """Every simulated merge found once, with the simulator's merging id, lag id, outcome and
    crossing time; ``kind``: also on-ramp merges from lane 3 into lane 2."""
    m = ev.merge(pairs, on="merging_id", how="outer", suffixes=("", "_true"), validate="1:1")
    assert len(ev) == len(pairs)
    assert (m["lag_id"] == m["lag_id_true"]).all(), m[["merging_id", "lag_id", "lag_id_true"]]
    assert (m["yielded"].astype(bool) == m["yielded_true"]).all()
    # the simulator's crossing: the first 0.2 s step with M's centre in lane 2; the table's: the
    # first frame (10 Hz) in lane 2, which the loaders' smoothing may move by a frame
    assert np.abs(m["t_cross"] - m["t_cross_true"]).max() <= 0.25
    assert (ev["from_lane"] == 3).all() and (ev["to_lane"] == 2).all()
    if kind:
        assert (ev["kind"] == "on_ramp").all()


def test_simulated_merges_roles_and_outcomes(scenario):
    pairs = scenario["pairs"]
    assert 0 < pairs["yielded"].sum() < len(pairs)  # both outcomes occur
    ev = find_merges(scenario["tracks"])
    _check_roles(ev, pairs)
    assert ev.attrs["through_rule"] == {"merges": "through_column"}
    assert sum(ev.attrs["rejected"].values()) == 0
    # the lateral rule in closed form: M's travel over the 1.9 s of the rule's frames
    tr = scenario["tracks"].set_index(["vehicle_id", "frame"])
    for e in ev.itertuples():
        lo, hi = e.frame_cross - 10, e.frame_cross + 9
        dx = tr.loc[(e.merging_id, hi), "x"] - tr.loc[(e.merging_id, lo), "x"]
        dy = tr.loc[(e.merging_id, hi), "y"] - tr.loc[(e.merging_id, lo), "y"]
        assert e.lateral_need_m == pytest.approx(np.clip(0.02 * dx, 0.1 * W, 0.4 * W))
        assert e.lateral_m == pytest.approx(dy) and e.lane_width == pytest.approx(W)
    # at 5 Hz (as the estimator sees them) the same events
    ev5 = find_merges(D.resample(scenario["tracks"], hz=5))
    _check_roles(ev5, pairs)
    # the same with the earlier releases' fixed 1.5 m
    _check_roles(find_merges(scenario["tracks"], min_lateral_m=1.5), pairs)


def test_simulated_merges_without_a_lane_table(scenario):
    """Without a lane table (the data's lanes): the same merges and roles (the kind comes
    from where the data see lane 3 end: only the last ramp looks as if it ended)."""
    tr = scenario["tracks"].copy()
    tr.attrs = {k: v for k, v in tr.attrs.items() if k != "lanes"}
    ev = find_merges(tr)
    _check_roles(ev, scenario["pairs"], kind=False)
    assert ev.attrs["through_rule"] == {"merges": "lane_end_from_data"}
    assert np.allclose(ev["lane_width"], W)  # 8 vehicles in lane 3: centres -2.5 W, -1.5 W


def test_interaction_files_roles_and_outcomes(scenario, tmp_path):
    csv, osm = D.write_interaction(
        scenario["world"],
        tmp_path / "recorded_trackfiles" / "DR_SIM_MergePairs" / "vehicle_tracks_000.csv",
        tmp_path / "maps" / "DR_SIM_MergePairs.osm",
        scenario["lanelets"],
    )
    tr = svo.read_tracks(csv, map_osm=osm)
    ev = find_merges(tr)
    _check_roles(ev, scenario["pairs"])
    assert set(ev["recording"]) == {"DR_SIM_MergePairs_000"}
    rule = ev.attrs["through_rule"]["DR_SIM_MergePairs_000"]
    assert rule in ("lane_end_from_table", "through_column")  # the loader may give "through"
    # lane ends from the map's lane table: each ramp ends 200 m ahead of its F's start (+ s0)
    ends = scenario["pairs"].set_index("merging_id")["ramp_end"] + scenario["s0"]
    assert np.allclose(ev.set_index("merging_id")["lane_end"], ends.loc[ev["merging_id"]], atol=1.0)


def test_cli_map_option(scenario, tmp_path, capsys):
    """``--map`` reaches read_tracks(path, map_osm=...) (here: ``data inspect``)."""
    from svo_infer.cli import main

    csv, osm = D.write_interaction(
        scenario["world"],
        tmp_path / "vehicle_tracks_001.csv",
        tmp_path / "map.osm",
        scenario["lanelets"],
    )
    assert main(["data", "inspect", str(csv), "--map", str(osm)]) == 0
    assert "map (" in capsys.readouterr().out
    assert main(["data", "inspect", str(csv)]) == 0
    assert "fitted to the traffic" in capsys.readouterr().out


def test_commonroad_file_roles_and_outcomes(scenario, tmp_path):
    pytest.importorskip("commonroad")
    xml = D.write_commonroad(
        scenario["world"], tmp_path / "ZAM_MergePairs-1_1_T-1.xml", scenario["lanelets"], dt=0.1
    )
    _check_roles(find_merges(svo.read_tracks(xml)), scenario["pairs"])


def test_merge_pairs_modes_share_draws_and_coin_decides():
    """The three modes draw the same α, Δx0, Δv0; in "coin" the outcome is the coin."""
    out = {m: merge_pairs(6, seed=3, mode=m, duration=14.0)[2] for m in ("svo", "coin")}
    for c in ("alpha", "dx0", "dv0"):
        assert np.allclose(out["svo"][c], out["coin"][c])
    coin = out["coin"]
    assert ((coin["intent"] == "ahead") == coin["yielded"]).all()
    # antithetic couples: the same kinematics, α mirrored in alpha_range
    a = out["svo"]["alpha"].to_numpy()
    assert np.allclose(a[0::2] + a[1::2], -np.pi / 4 + np.pi / 2)
    with pytest.raises(ValueError, match="mode"):
        merge_pairs(2, mode="nope")
