"""Merge events (svo_infer.analysis.events.merges): roles, outcomes and times on hand-made tables, on
the simulator's merges (svo_infer.sim.merges) and on those merges written as INTERACTION
(CSV + lanelet2 map) and CommonRoad (XML) files and read back."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import torch

import svo_infer as svo
import svo_infer.data as D
from svo_infer.analysis.events import EVENT_COLUMNS, merges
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


def _table(vehicles, hz=10.0, n=100):
    """A canonical table from ``{id: (x0 [m], v [m/s], y(t) function [m])}``; lane from y."""
    rows = []
    t = np.arange(n) / hz
    for vid, (x0, v, yf) in vehicles.items():
        y = np.broadcast_to(np.asarray(yf(t), np.float64), t.shape)
        rows.append(
            pd.DataFrame(
                {
                    "recording": "hand",
                    "vehicle_id": vid,
                    "frame": np.arange(n),
                    "t": t,
                    "x": x0 + v * t,
                    "y": y,
                    "vx": v,
                    "vy": np.gradient(y, t),
                    "ax": 0.0,
                    "ay": 0.0,
                    "speed": v,
                    "length": 4.5,
                    "width": 1.8,
                    "lane_id": 1 + np.floor(-y / W).astype(np.int64),
                }
            )
        )
    return finalize_tracks(
        pd.concat(rows, ignore_index=True), source="hand", fmt="sim", frame_rate=hz
    )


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
    ev = merges(tr)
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
    e = merges(tr).iloc[0]
    assert e.outcome == "merge_behind" and not bool(e.yielded) and e.lag_id == 2
    assert e.dx_cross == pytest.approx(-(5.0 + 2.0 * e.t_cross))


def test_interaction_start_is_the_first_frame_within_distance():
    # A starts 60 m behind M and closes at 6 m/s: within 40 m from t = 20/6 s
    tr = _table({1: (0.0, 10.0, _lc(7.0)), 2: (-60.0, 16.0, _lane(2))}, n=120)
    e = merges(tr, distance=40.0).iloc[0]
    assert e.t_start == pytest.approx(20.0 / 6.0, abs=0.1) and not e.start_censored
    assert abs(e.dx_start) <= 40.0
    assert merges(tr, distance=5.0).iloc[0].outcome == "none"  # 9 m behind M at the crossing


def test_the_contested_vehicle_is_the_lag_vehicle():
    # lane 2: L 12 m ahead of M, F alongside M then dropping back; M merges between them.
    # At the crossing both bracket M; F came closest to M before the crossing -> lag = F.
    tr = _table({1: (0.0, 12.0, _lc(3.0)), 2: (14.0, 12.0, _lane(2)), 3: (0.5, 10.0, _lane(2))})
    e = merges(tr).iloc[0]
    assert (e.lag_id, e.other_id, e.outcome) == (3, 2, "yield")


def test_flicker_and_renumbering_are_not_lane_changes():
    # a centre on the boundary (lane id flickering) and a lane renumbering without lateral motion
    y_flick = lambda t: -2 * W + 0.05 * np.sin(40 * t)  # noqa: E731
    tr = _table({1: (0.0, 12.0, y_flick), 2: (0.0, 12.0, _lane(2))})
    assert len(merges(tr)) == 0
    tr = _table({1: (0.0, 12.0, _lane(2))})
    tr.loc[tr["t"] >= 5.0, "lane_id"] = 3  # renumbered: a lane added on the left
    assert len(merges(tr)) == 0


def test_no_partner_gives_outcome_none():
    e = merges(_table({1: (0.0, 12.0, _lc(3.0))})).iloc[0]
    assert e.outcome == "none" and e.lag_id == 0 and pd.isna(e.yielded)


def test_bundled_merge_sample():
    """The bundled merge (svo_infer.sim.merge): the ego 2 merges in front of the target 1."""
    tr = svo.read_tracks(svo.sample_data_path("merge/ngsim_merge.txt"))
    ev = merges(tr)
    assert len(ev) == 1
    e = ev.iloc[0]
    assert (e.merging_id, e.lag_id, e.outcome, e.from_lane, e.to_lane) == (2, 1, "yield", 3, 2)


@pytest.fixture(scope="module")
def scenario():
    return curved_merge_pairs(8, seed=0, mode="svo")


def _check_roles(ev, pairs, shift=0.0):
    m = ev.merge(pairs, on="merging_id", how="outer", suffixes=("", "_true"), validate="1:1")
    assert len(ev) == len(pairs)
    assert (m["lag_id"] == m["lag_id_true"]).all(), m[["merging_id", "lag_id", "lag_id_true"]]
    assert (m["yielded"].astype(bool) == m["yielded_true"]).all()
    # the simulator's crossing: the first 0.2 s step with M's centre in lane 2; the table's: the
    # first frame (10 Hz) in lane 2, which the loaders' smoothing may move by a frame
    assert np.abs(m["t_cross"] - m["t_cross_true"]).max() <= 0.25
    assert (
        (ev["kind"] == "on_ramp").all()
        and (ev["from_lane"] == 3).all()
        and (ev["to_lane"] == 2).all()
    )


def test_simulated_merges_roles_and_outcomes(scenario):
    pairs = scenario["pairs"]
    assert 0 < pairs["yielded"].sum() < len(pairs)  # both outcomes occur
    _check_roles(merges(scenario["tracks"]), pairs)
    # at 5 Hz (as the estimator sees them) the same events
    ev5 = merges(D.resample(scenario["tracks"], hz=5))
    _check_roles(ev5, pairs)


def test_interaction_files_roles_and_outcomes(scenario, tmp_path):
    csv, osm = D.write_interaction(
        scenario["world"],
        tmp_path / "recorded_trackfiles" / "DR_SIM_MergePairs" / "vehicle_tracks_000.csv",
        tmp_path / "maps" / "DR_SIM_MergePairs.osm",
        scenario["lanelets"],
    )
    tr = svo.read_tracks(csv, map_osm=osm)
    ev = merges(tr)
    _check_roles(ev, scenario["pairs"])
    assert set(ev["recording"]) == {"DR_SIM_MergePairs_000"}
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
    _check_roles(merges(svo.read_tracks(xml)), scenario["pairs"])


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
