"""INTERACTION recordings as published, simulated: a merge location written in the dataset's
layout with the published quirks (:func:`svo_infer.sim.location.write_merge_location`:
tracks beginning before the map and leaving it, a ramp whose lanelet converges into the main
lane, oncoming cars on a one-direction map, a flipped heading) and read back with defaults,
against the simulator's truth."""

from __future__ import annotations

import logging
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import svo_infer.data as D
from svo_infer.data import DataError
from svo_infer.data.lanes import RoadMap, lanelet2_available
from svo_infer.data.loaders.coverage import travel_directions
from svo_infer.sim.core import LANE_WIDTH
from svo_infer.sim.location import write_merge_location

N_FILES = 4  # file 1 has the oncoming cars, file 2 the flipped heading
BACKENDS = ["xml"] + (["lanelet2"] if lanelet2_available() else [])


@pytest.fixture(scope="module")
def truth(tmp_path_factory):
    return write_merge_location(tmp_path_factory.mktemp("location"), n_files=N_FILES, seed=0)


@pytest.fixture(scope="module")
def loaded(truth):
    return D.read_tracks(truth.attrs["tracks_dir"], map_osm=truth.attrs["map"])


def _sim(truth):
    return pd.concat(truth.attrs["sim"].values(), ignore_index=True)


def _joined(truth, tracks):
    return tracks.merge(_sim(truth), on=["recording", "vehicle_id", "frame"], suffixes=("", "_sim"))


def test_every_vehicle_read_with_defaults(truth, loaded):
    sim = _sim(truth)
    on = {tuple(x) for x in truth.attrs["oncoming"]}
    key = list(zip(sim["recording"], sim["vehicle_id"], strict=True))
    main_sim = sim[[k not in on for k in key]]
    got = loaded[~loaded["recording"].str.endswith("_reverse")]
    assert set(zip(got["recording"], got["vehicle_id"], strict=True)) == set(
        zip(main_sim["recording"], main_sim["vehicle_id"], strict=True)
    )
    # rows left out: only beyond the mapped road's end + map_tolerance_s (10 m), and counted
    m = main_sim.merge(got[["recording", "vehicle_id", "frame"]], how="left", indicator=True)
    s = m["x"] + truth.attrs["s0"]
    end = truth.attrs["map_end_s"] + 10.0
    missing = m["_merge"] == "left_only"
    assert missing.sum() > 0 and (s[missing] > end - 0.05).all()
    assert missing[s > end + 0.05].all()
    assert loaded.attrs["dropped"] == {"rows_after_the_mapped_road": int(missing.sum())}
    # the first tracks begin before the map (the published quirk) and are read, in their lanes
    before = got[got["x"] < 0.0]
    assert len(before) > 0 and before["x"].min() == pytest.approx(-5.6, abs=0.05)
    assert before["vehicle_id"].nunique() >= 2  # pair 0's follower, the entering cars


def test_frame_and_lanes_match_the_simulator(truth, loaded):
    m = _joined(truth, loaded[~loaded["recording"].str.endswith("_reverse")])
    assert len(m) == len(loaded[~loaded["recording"].str.endswith("_reverse")])
    assert np.abs(m["x"] - m["x_sim"] - truth.attrs["s0"]).max() < 0.05
    assert np.abs(m["y"] - m["y_sim"]).max() < 0.1  # smoothing over the taper's start
    # lanes: the simulator's, row by row (rows within 2 mm of a boundary excepted)
    wrong = m["lane_id"] != m["lane_true"]
    print(f"lane mismatches: {int(wrong.sum())} of {len(m)} rows")
    assert wrong.sum() <= 5
    for _, r in m[wrong].iterrows():  # each one a row whose centre lay within 2 mm of the line
        y0 = _boundary_distance(truth, r)
        assert y0 < 2e-3, (r["vehicle_id"], r["frame"], y0)


def _boundary_distance(truth, r):
    """|y + 2w| [m] of a merging car's simulated (untapered) centre at row ``r``: recomputed
    from the laid-out offset and the taper's shift."""
    from svo_infer.sim.location import _shift

    t = truth[(truth["recording"] == r["recording"]) & (truth["merging_id"] == r["vehicle_id"])]
    if not len(t):
        return np.inf
    end = float(t["ramp_end_s"].iloc[0]) - truth.attrs["s0"]
    sigma = float(_shift(r["x_sim"], end, 60.0, 0.4))
    lo = -2.0 * LANE_WIDTH
    # the map sends y <= lo to y + sigma, and lo .. -1.5w linearly onto lo + sigma .. -1.5w
    return abs(r["y_sim"] - (lo + sigma))


def test_ramp_lane_kept_until_the_taper(truth, loaded):
    """Merging cars are in lane 3 (the ramp) until they leave it — also in the taper, where
    the ramp lanelet overlaps lane 2 — and in lane 2 after."""
    merged = truth[truth["merged"]]
    assert len(merged) > 0
    n_taper = 0
    for _, t in merged.iterrows():
        v = loaded[(loaded["recording"] == t["recording"]) & (loaded["vehicle_id"] == t["merging_id"])]
        before = v[v["frame"] < t["frame_cross"] - 1]
        after = v[v["frame"] > t["frame_cross"]]
        assert (before["lane_id"] == 3).all() and (after["lane_id"] == 2).all()
        n_taper += int((before["x"] > t["taper_start_s"]).sum())
    assert n_taper > 50  # rows on the ramp inside the taper (where the lanelets overlap)
    lanes = pd.DataFrame(loaded.attrs["lanes"])
    main = lanes[~lanes["recording"].str.endswith("_reverse")]
    assert set(main.loc[main["lane_id"] == 3, "through"]) == {False}
    assert set(main.loc[main["lane_id"].isin([1, 2]), "through"]) == {True}


def test_best_margin_alone_would_renumber(truth):
    """The geometry reproduces the published quirk: without the lanelet graph (the lanelet a
    point lies deepest inside) merging cars in the taper get lane 2 before they leave the
    ramp."""
    lanelets, _ = D.read_lanelet_osm(truth.attrs["map"], backend="xml")
    road = RoadMap(lanelets).directions[1]
    sim = _sim(truth)
    early = 0
    for _, t in truth[truth["merged"]].iterrows():
        v = sim[(sim["recording"] == t["recording"]) & (sim["vehicle_id"] == t["merging_id"])]
        v = v[v["frame"] < t["frame_cross"] - 1]
        s, d = v["x"].to_numpy() + truth.attrs["s0"], v["y"].to_numpy()
        lane_graph = road.locate(s, d, 1.0, vehicle=np.zeros(len(s)))[0]
        lane_best = road.locate(s, d, 1.0)[0]
        assert (lane_graph == 3).all()
        early += int((lane_best == 2).sum())
    assert early > 0


def test_oncoming_cars_in_reverse_recording(truth, loaded):
    rev = loaded[loaded["recording"].str.endswith("_reverse")]
    assert {(r[: -len("_reverse")], int(v)) for r, v in zip(rev["recording"], rev["vehicle_id"], strict=True)} == {
        tuple(x) for x in truth.attrs["oncoming"]
    }
    assert np.abs(rev["vx"] - 13.0).max() < 0.05 and np.abs(rev["vy"]).max() < 0.05
    info = loaded.attrs["road"]["recordings"][rev["recording"].iloc[0]]
    assert info["reference"].startswith("fitted") and "no lanelets in this direction" in info["map"]
    assert loaded.attrs["road"]["vehicles_reverse_direction"] == len(truth.attrs["oncoming"])


def test_flipped_heading_read_by_motion(truth, caplog):
    with caplog.at_level(logging.WARNING):
        tr = D.read_tracks(truth.attrs["tracks_dir"], map_osm=truth.attrs["map"])
    (rec, vid), = truth.attrs["flipped_heading"]
    assert tr.attrs["flipped_heading"] == [[rec, vid]]
    assert any("move against their heading" in r.getMessage() and rec in r.getMessage() for r in caplog.records)
    v = tr[(tr["recording"] == rec) & (tr["vehicle_id"] == vid)]
    sim = truth.attrs["sim"][rec]
    sv = sim[sim["vehicle_id"] == vid]
    assert len(v) == len(sv[sv["x"] + truth.attrs["s0"] <= truth.attrs["map_end_s"] + 10.0])
    assert (v["vx"] > 5.0).all() and (v["lane_id"] == 2).all()


@pytest.mark.parametrize("backend", BACKENDS)
def test_pooled_recordings_and_backends(truth, loaded, backend):
    tr = D.read_tracks(truth.attrs["tracks_dir"], map_osm=truth.attrs["map"], map_backend=backend)
    recs = sorted(set(tr["recording"]))
    assert [r for r in recs if not r.endswith("_reverse")] == truth.attrs["recordings"]
    assert not tr.duplicated(["recording", "vehicle_id", "frame"]).any()
    files = sorted(p for p in Path(truth.attrs["tracks_dir"]).glob("vehicle_tracks_*.csv"))
    one = D.read_interaction(files[3], truth.attrs["map"], map_backend=backend)
    a = tr[tr["recording"] == truth.attrs["recordings"][3]].reset_index(drop=True)
    b = one.reset_index(drop=True)
    assert np.allclose(a[["x", "y", "vx", "vy"]], b[["x", "y", "vx", "vy"]], atol=1e-9)
    assert (a["lane_id"] == b["lane_id"]).all()
    assert (tr["lane_id"].to_numpy() == loaded["lane_id"].to_numpy()).all()


def test_row_beside_the_road_mid_track(truth, tmp_path):
    src = sorted(Path(truth.attrs["tracks_dir"]).glob("vehicle_tracks_*.csv"))[0]
    d = pd.read_csv(src)
    sel = (d["track_id"] == 1) & (d["frame_id"] == 100)
    d.loc[sel, "y"] += 12.0  # one row 12 m beside the road
    folder = tmp_path / "DR_BAD"
    folder.mkdir()
    bad = folder / "vehicle_tracks_000.csv"
    d.to_csv(bad, index=False)
    with pytest.raises(
        DataError,
        match=r"vehicle_tracks_000.csv, line (\d+): vehicle 1 at .* \(frame 100\) lies outside every lanelet .* in the middle of its track",
    ) as e:
        D.read_tracks(folder, map_osm=truth.attrs["map"])
    line = int(re.search(r"line (\d+)", str(e.value)).group(1))
    assert bad.read_text().splitlines()[line - 1].startswith("1,100,")


def test_empty_and_mixed_folders(truth, tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(DataError, match=r"empty.*: an empty folder"):
        D.read_tracks(empty, map_osm=truth.attrs["map"])
    mixed = tmp_path / "mixed"
    mixed.mkdir()
    src = sorted(Path(truth.attrs["tracks_dir"]).glob("vehicle_tracks_*.csv"))[0]
    (mixed / "vehicle_tracks_000.csv").write_text(src.read_text())
    (mixed / "01_tracks.csv").write_text("frame,id,x,y\n1,1,0,0\n")
    with pytest.raises(DataError, match=r"mixed.*: mixed formats: .*01_tracks.csv"):
        D.read_tracks(mixed, map_osm=truth.attrs["map"])


def test_travel_directions_closed_form():
    s = np.r_[np.arange(10.0), 100.0 - np.arange(10.0), np.full(10, 5.0) + 0.01 * np.arange(10)]
    veh = np.repeat([1, 2, 3], 10)
    hs = np.repeat([-1, -1, -1], 10)  # every heading says "against"
    sign, flipped = travel_directions(s, veh, hs)
    # 1 moves along (9 m): flipped; 2 moves against: agrees; 3 stands (0.09 m): heading decides
    assert list(sign[::10]) == [1, -1, -1] and flipped == [1]


def test_converging_ramp_lanelet_graph():
    """A ramp lanelet converging fully into lane 2 (the two share their end points and a
    successor): the ramp is not through, lane 2 is; a car on the ramp's centre keeps lane 3
    until the ramp lanelet ends, then is in lane 2 — the lanelet a point lies deepest in
    would switch half-way through the convergence."""
    from svo_infer.sim.curved import curved_reference, road_lanelets

    w = LANE_WIDTH
    edge = curved_reference(300.0)
    ls = road_lanelets(edge, [(1, 0.0, 300.0), (2, 0.0, 300.0), (3, 0.0, 100.0), (3, 100.0, 160.0)])
    for ll in ls:  # the ramp's last piece shifts by a lane width: it ends on lane 2's bounds
        if ll.attributes["lane"] == "3":
            ss, _ = edge.to_frenet(ll.left)
            if ss[0] > 99.0:
                sig = w * (ss - 100.0) / 60.0
                ll.left = np.stack(edge.to_cartesian(ss, -2 * w + sig), 1)
                ll.right = np.stack(edge.to_cartesian(ss, -3 * w + sig), 1)
    dr = RoadMap(ls).directions[1]
    through = {dr.lane_of[i]: set() for i in dr.through}
    for i, t in dr.through.items():
        through[dr.lane_of[i]].add(t)
    assert through == {1: {True}, 2: {True}, 3: {False}}
    taper = [ls[-1].id]  # road_lanelets: lane 3 last, its last piece the converging one
    assert [dr.lane_of[i] for i in taper] == [3]  # by geometry alone it would be lane 2
    # a car on the left half of the ramp (0.3 w left of its centre), following it
    s = np.arange(10.0, 200.0, 1.0)
    d = np.where(s < 100, -2.2 * w, np.where(s < 160, -2.2 * w + w * (s - 100) / 60, -1.5 * w))
    lane = dr.locate(s, d, 1.0, vehicle=np.zeros(len(s)))[0]
    assert (lane[s < 160] == 3).all() and (lane[s > 161] == 2).all()
    best = dr.locate(s, d, 1.0)[0]
    assert (best[(s > 126) & (s < 160)] == 2).all()


@pytest.mark.skipif(not lanelet2_available(), reason="lanelet2 not installed")
def test_routing_graph_and_geometry_agree(truth):
    a, _ = D.read_lanelet_osm(truth.attrs["map"], backend="lanelet2")
    b, _ = D.read_lanelet_osm(truth.attrs["map"], backend="xml")
    ra, rb = RoadMap(a).directions[1], RoadMap(b).directions[1]
    assert ra.graph == "lanelet2 routing graph" and rb.graph == "shared end points"
    assert ra.successors == rb.successors and sum(map(len, ra.successors)) > 0
    assert ra.lane_of == rb.lane_of and ra.through == rb.through


def test_trimmed_at_track_ends_by_reason(truth, tmp_path):
    """A shorter longitudinal tolerance trims the start rows before the map (counted as such);
    a track whose last rows leave the road sideways loses them (counted as beside)."""
    src = sorted(Path(truth.attrs["tracks_dir"]).glob("vehicle_tracks_*.csv"))[0]
    d = pd.read_csv(src)
    last = d.loc[d["track_id"] == 1, "frame_id"].max()
    sel = (d["track_id"] == 1) & (d["frame_id"] > last - 5)
    d.loc[sel, "y"] += 12.0
    folder = tmp_path / "DR_ENDS"
    folder.mkdir()
    d.to_csv(folder / "vehicle_tracks_000.csv", index=False)
    tol = 2.5
    tr = D.read_tracks(folder, map_osm=truth.attrs["map"], map_tolerance_s=tol)
    sim = truth.attrs["sim"][truth.attrs["recordings"][0]]
    s = sim["x"] + truth.attrs["s0"]
    lo, hi = -tol, truth.attrs["map_end_s"] + tol
    assert (np.abs(s - lo) > 0.05).all() and (np.abs(s - hi) > 0.05).all()  # no row on the line
    n_before = int((s < lo).sum())
    n_after = int((s > hi).sum())
    assert n_before > 0
    dropped = tr.attrs["dropped"]
    assert dropped["rows_before_the_mapped_road"] == n_before
    assert dropped["rows_beside_the_road_at_track_ends"] == 5
    # vehicle 1's last 5 rows: beside, not after (it has not reached the map's end)
    assert dropped["rows_after_the_mapped_road"] == n_after
    assert len(tr[tr["recording"] == "DR_ENDS_000"]) == len(d) - n_before - n_after - 5
