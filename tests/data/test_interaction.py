"""INTERACTION loader: the simulator's merge on a curved road, written as vehicle_tracks_000.csv
+ a lanelet2 .osm map by the project's own writer, read back into the canonical frame."""

from __future__ import annotations

import re
import shutil

import _curved
import numpy as np
import pandas as pd
import pytest

import svo_infer.data as D
from svo_infer.data import DataError
from svo_infer.data.lanes import lanelet2_available

NEIGH = [
    "preceding_id",
    "following_id",
    "left_preceding_id",
    "left_following_id",
    "left_alongside_id",
]
BACKENDS = ["xml"] + (["lanelet2"] if lanelet2_available() else [])


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    return _curved.interaction_files(tmp_path_factory.mktemp("interaction"))


@pytest.fixture(scope="module")
def loaded(files):
    csv, osm = files
    return {b: D.read_interaction(csv, osm, map_backend=b) for b in BACKENDS}


def _joined(tracks):
    sc = _curved.scenario()
    m = tracks.merge(sc["tracks"], on=["vehicle_id", "frame"], suffixes=("", "_sim"))
    return m[m["recording"] == _curved.recording()], m[m["recording"] != _curved.recording()], sc


@pytest.mark.parametrize("backend", BACKENDS)
def test_frenet_round_trip_with_map(loaded, backend):
    tr = loaded[backend]
    main, rev, sc = _joined(tr)
    assert len(main) == (sc["tracks"]["vehicle_id"] != _curved.ONCOMING).sum()
    err_s = np.abs(main["x"] - sc["s0"] - main["x_sim"]).max()
    err_d = np.abs(main["y"] - main["y_sim"]).max()
    err_v = np.abs(main["vx"] - main["vx_sim"]).max()
    err_vy = np.abs(main["vy"] - main["vy_sim"]).max()
    err_speed = np.abs(main["speed"] - main["speed_sim"]).max()
    print(
        f"round trip ({backend}): s {err_s:.4f} m, d {err_d:.4f} m, vx {err_v:.4f}, vy {err_vy:.4f}, speed {err_speed:.4f} m/s"
    )
    assert err_s <= 0.05 and err_d <= 0.05
    assert err_v <= 0.05 and err_vy <= 0.05 and err_speed <= 0.05
    assert (main["lane_id"] == main["lane_id_sim"]).all()
    for c in NEIGH:  # same lanes, same order: the simulator's neighbours
        assert (main[c] == main[c + "_sim"]).all(), c
    assert tr.attrs["format"] == "interaction" and tr.attrs["frame_rate"] == 10.0
    assert tr.attrs["road"]["reference"] == "map"
    assert tr.attrs["road"]["map"]["backend"] == backend
    info = tr.attrs["road"]["recordings"][_curved.recording()]
    assert info["lanes"] == [1, 2, 3]
    assert 0.0 < info["max_abs_kappa_d"] < 0.1
    D.validate_tracks(tr)


def test_backends_agree(files):
    if not lanelet2_available():
        pytest.skip("lanelet2 not installed")
    a, ia = D.read_lanelet_osm(files[1], backend="xml")
    b, ib = D.read_lanelet_osm(files[1], backend="lanelet2")
    assert (ia["backend"], ib["backend"]) == ("xml", "lanelet2")
    assert [x.id for x in a] == [x.id for x in b]
    for x, y in zip(a, b, strict=True):
        assert np.abs(x.left - y.left).max() < 1e-6 and np.abs(x.right - y.right).max() < 1e-6


def test_oncoming_vehicle_split_into_reverse_recording(loaded):
    tr = loaded["xml"]
    _, rev, _ = _joined(tr)
    assert set(rev["recording"]) == {_curved.recording() + "_reverse"}
    assert set(rev["vehicle_id"]) == {_curved.ONCOMING}
    # its own frame: toward +x at 12 m/s, in lane 1 of its direction
    assert np.abs(rev["vx"] - 12.0).max() < 0.02
    assert np.abs(rev["y"] + 1.85).max() < 0.02
    assert (rev["lane_id"] == 1).all()
    assert (rev[D.NEIGHBOUR_COLUMNS] == 0).all().all()  # nobody else drives its way
    assert tr.attrs["road"]["vehicles_reverse_direction"] == 1


def test_direction_options(files):
    csv, osm = files
    fwd = D.read_interaction(csv, osm, direction="forward")
    assert set(fwd["recording"]) == {_curved.recording()}
    assert fwd.attrs["dropped"]["vehicles_against_the_main_direction"] == 1
    with pytest.raises(DataError, match=r"vehicle 7 travels against .*mixed directions"):
        D.read_interaction(csv, osm, direction="error")


def test_without_map_same_frame(files, loaded):
    csv, _ = files
    fit = D.read_interaction(csv)
    ref = loaded["xml"]
    m = fit.merge(ref, on=["recording", "vehicle_id", "frame"], suffixes=("", "_map"))
    assert len(m) == len(ref)
    main = m[m["recording"] == _curved.recording()]
    ds = main["x"] - main["x_map"]
    ds_spread = float(ds.max() - ds.min())
    dd = float(np.abs(main["y"] - main["y_map"]).max())
    dv = float(np.abs(main["vx"] - main["vx_map"]).max())
    print(
        f"fitted vs map frame: s offset {ds.mean():.2f} m (spread {ds_spread:.3f}), d {dd:.3f} m, vx {dv:.3f} m/s"
    )
    assert ds_spread < 0.3 and dd < 0.25 and dv < 0.6
    assert (main["lane_id"] == main["lane_id_map"]).mean() > 0.98
    info = fit.attrs["road"]["recordings"][_curved.recording()]
    assert fit.attrs["road"]["reference"] == "fitted"
    assert 0 < info["rms_residual_m"] < 0.5
    assert len(info["lane_centres_m"]) == 3
    assert abs(info["lane_centres_m"][0] + 1.85) < 0.1


def test_read_tracks_detects_and_passes_map(files, capsys):
    csv, osm = files
    a = D.read_tracks(csv, map_osm=osm)
    assert a.attrs["format"] == "interaction" and a.attrs["road"]["reference"] == "map"
    b = D.read_tracks(csv)
    assert b.attrs["road"]["reference"] == "fitted"
    d = D.describe(a)
    assert set(d["recordings"]) == {_curved.recording(), _curved.recording() + "_reverse"}
    with pytest.raises(DataError, match="lanelet2 map, not tracks"):
        D.read_tracks(osm)
    from svo_infer.cli import main

    assert main(["data", "inspect", str(csv)]) == 0
    assert "interaction" in capsys.readouterr().out


def test_directory_two_recordings_and_addressing(tmp_path, files):
    csv, osm = files
    d = tmp_path / _curved.SCENARIO
    d.mkdir()
    shutil.copy(csv, d / "vehicle_tracks_000.csv")
    shutil.copy(csv, d / "vehicle_tracks_001.csv")
    pd.DataFrame(
        {
            "track_id": ["P1"],
            "frame_id": [1],
            "timestamp_ms": [100],
            "agent_type": ["pedestrian/bicycle"],
            "x": [0.0],
            "y": [0.0],
            "vx": [0.0],
            "vy": [0.0],
        }
    ).to_csv(d / "pedestrian_tracks_000.csv", index=False)
    with pytest.warns(UserWarning, match="pedestrian track file"):
        tr = D.read_interaction(d, osm, direction="forward")
    assert tr.attrs["skipped_files"] == ["pedestrian_tracks_000.csv"]
    recs = sorted(tr["recording"].unique())
    assert recs == [f"{_curved.SCENARIO}_000", f"{_curved.SCENARIO}_001"]
    tr5 = D.resample(tr, 5)
    with pytest.raises(
        DataError, match=r"vehicle 1 exists in recordings .*_000, .*_001: pass \(recording, id\)"
    ):
        D.windows(tr5, vehicle_id=1)
    w = D.windows(tr5, vehicle_id=[(recs[1], 1)], desired_speed=10.0)
    assert set(w.recording) == {recs[1]} and set(w.vehicle_id) == {1}
    w2 = D.windows(tr5, vehicle_id=(recs[0], 2), desired_speed=10.0)
    assert set(w2.recording) == {recs[0]} and set(w2.vehicle_id) == {2}
    with pytest.raises(DataError, match=r"unknown vehicle \('nope', 1\)"):
        D.windows(tr5, vehicle_id=[("nope", 1)])


def test_lane_that_ends_has_no_neighbours_beyond_its_end(loaded):
    tr = loaded["xml"]
    main = tr[tr["recording"] == _curved.recording()]
    sc = _curved.scenario()
    end = 110.0 + sc["s0"]  # curved_merge's lane 3 ends 110 m downstream (simulator x)
    lanes = pd.DataFrame(tr.attrs["lanes"])
    l3 = lanes[(lanes["lane_id"] == 3) & (lanes["recording"] == _curved.recording())]
    assert abs(l3["s_end"].max() - end) < 0.05
    beyond = main[(main["lane_id"] == 2) & (main["x"] > end + 5)]
    assert (
        len(beyond)
        and (beyond[["right_preceding_id", "right_alongside_id", "right_following_id"]] == 0)
        .all()
        .all()
    )


# ------------------------------------------------------------------------------ bad input
def _rewrite(csv, tmp_path, fn, name="vehicle_tracks_000.csv"):
    df = pd.read_csv(csv)
    df = fn(df)
    out = tmp_path / name
    df.to_csv(out, index=False)
    return out


def test_missing_column(files, tmp_path):
    bad = _rewrite(files[0], tmp_path, lambda d: d.drop(columns=["psi_rad"]))
    with pytest.raises(
        DataError, match=r"vehicle_tracks_000.csv: missing required column\(s\) 'psi_rad'"
    ):
        D.read_interaction(bad)


def test_nan_value(files, tmp_path):
    def f(d):
        d.loc[10, "x"] = np.nan
        return d

    bad = _rewrite(files[0], tmp_path, f)
    with pytest.raises(DataError, match=r"vehicle_tracks_000.csv, line 12, column 'x': NaN"):
        D.read_interaction(bad)


def test_duplicate_track_frame(files, tmp_path):
    bad = _rewrite(
        files[0],
        tmp_path,
        lambda d: pd.concat([d.iloc[:6], d.iloc[5:6], d.iloc[6:]], ignore_index=True),
    )
    with pytest.raises(
        DataError, match=r"line 8, columns 'track_id'/'frame_id': duplicate \(vehicle 1, frame 5\)"
    ):
        D.read_interaction(bad)


def test_unknown_agent_type(files, tmp_path):
    def f(d):
        d["agent_type"] = d["agent_type"].astype(object)
        d.loc[d["track_id"] == 4, "agent_type"] = "bicycle"
        return d

    bad = _rewrite(files[0], tmp_path, f)
    with pytest.raises(
        DataError, match=r"line \d+, column 'agent_type': unknown agent type 'bicycle' \(track 4"
    ):
        D.read_interaction(bad)
    tr = D.read_interaction(bad, other_agents="drop")
    assert (
        4 not in set(tr["vehicle_id"]) and tr.attrs["dropped"]["tracks_of_other_agent_types"] == 1
    )


def test_pedestrian_file(tmp_path):
    p = tmp_path / "pedestrian_tracks_000.csv"
    pd.DataFrame(
        {
            "track_id": ["P1"],
            "frame_id": [1],
            "timestamp_ms": [100],
            "agent_type": ["pedestrian/bicycle"],
            "x": [0.0],
            "y": [0.0],
            "vx": [0.0],
            "vy": [0.0],
        }
    ).to_csv(p, index=False)
    with pytest.raises(
        DataError, match="pedestrian_tracks_NNN.csv .* are skipped: SVO is estimated for vehicles"
    ):
        D.read_interaction(p)
    with pytest.raises(DataError, match="skipped"):
        D.read_tracks(p)


def test_mixed_directions(files, tmp_path):
    def f(d):
        sel = (d["track_id"] == 5) & (d["frame_id"] > 100)
        d.loc[sel, "psi_rad"] = d.loc[sel, "psi_rad"] + np.pi
        return d

    bad = _rewrite(files[0], tmp_path, f)
    with pytest.raises(
        DataError,
        match=r"vehicle_tracks_000.csv, line \d+: vehicle 5 travels in both directions \(mixed directions\)",
    ):
        D.read_interaction(bad, files[1])


def test_map_does_not_cover_tracks(files, tmp_path):
    def f(d):
        sel = (d["track_id"] == 3) & d["frame_id"].between(60, 80)
        d.loc[sel, "y"] += 25.0  # 25 m off the road in the middle of the track
        return d

    bad = _rewrite(files[0], tmp_path, f)
    with pytest.raises(
        DataError,
        match=r"line (\d+): vehicle 3 at \(.*\) \(frame 60\) lies outside every lanelet of .*\.osm .*21 such row\(s\)\) in the middle of its track",
    ) as e:
        D.read_interaction(bad, files[1])
    line = int(re.search(r"line (\d+)", str(e.value)).group(1))
    assert bad.read_text().splitlines()[line - 1].startswith("3,60,")
    # a map of another place (origin far away): nothing is covered
    with pytest.raises(DataError, match="do not cover the tracks"):
        D.read_interaction(files[0], files[1], origin=(0.001, 0.001))


def test_timestamp_not_matching_frame(files, tmp_path):
    def f(d):
        d.loc[20, "timestamp_ms"] += 50
        return d

    bad = _rewrite(files[0], tmp_path, f)
    with pytest.raises(
        DataError, match=r"line 22, column 'timestamp_ms': .* does not match frame_id"
    ):
        D.read_interaction(bad)


def test_implausible_motion_named(files, tmp_path):
    def f(d):
        sel = (d["track_id"] == 6) & (d["frame_id"] >= 80)
        d.loc[sel, "x"] += 8.0 * np.cos(d.loc[sel, "psi_rad"])  # an 8 m jump along the road
        d.loc[sel, "y"] += 8.0 * np.sin(d.loc[sel, "psi_rad"])
        return d

    bad = _rewrite(files[0], tmp_path, f)
    with pytest.raises(
        DataError,
        match=r"vehicle_tracks_000.csv: implausible motion — .*acceleration.*vehicle 6.*first: line \d+ \(vehicle 6, frame \d+",
    ) as e:
        D.read_interaction(bad, files[1])
    line, frame = map(
        int, re.search(r"first: line (\d+) \(vehicle 6, frame (\d+)", str(e.value)).groups()
    )
    assert (
        bad.read_text().splitlines()[line - 1].startswith(f"6,{frame},")
    )  # the row named is that row
    tr = D.read_interaction(bad, files[1], check=False)
    rep = D.check_plausible(tr, errors="report")
    assert set(rep["vehicle_id"]) == {6}


def test_writer_layout(files):
    csv, osm = files
    head = csv.read_text().splitlines()[:2]
    assert head[0] == "track_id,frame_id,timestamp_ms,agent_type,x,y,vx,vy,psi_rad,length,width"
    assert re.fullmatch(r"1,0,0,car,[-\d.]+,[-\d.]+,[-\d.]+,[-\d.]+,[-\d.]+,[\d.]+,[\d.]+", head[1])
    text = osm.read_text()
    assert '<osm version="0.6"' in text and 'k="type" v="lanelet"' in text and 'role="left"' in text
    assert re.search(r'<node id="1" visible="true" version="1" lat="[\d.]+" lon="[\d.]+"', text)
