"""Guards every loader shares: plausibility checks, (recording, id) addressing, lane tables in
the neighbour search, and the free-flow desired speed."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

import svo_infer.data as D
from svo_infer.data import DataError
from svo_infer.data.schema import finalize_tracks

SAMPLES = [
    "svo_infer/sample_data/merge/ngsim_merge.txt",
    "svo_infer/sample_data/merge/ngsim_merge.csv",
    "svo_infer/sample_data/highd/01_tracks.csv",
]


@pytest.mark.parametrize("path", SAMPLES)
def test_samples_are_plausible(path):
    assert D.check_plausible(D.read_tracks(path)) is None


def test_check_plausible_names_vehicles_and_rows(make_tracks):
    tr = make_tracks(10.0).copy()
    i = np.flatnonzero(tr["vehicle_id"].to_numpy() == 3)[40]
    tr.loc[i, "ax"] = 30.0
    tr.loc[tr["vehicle_id"] == 2, "vx"] = -3.0
    tr.loc[tr["vehicle_id"] == 2, "speed"] = 3.0
    with pytest.raises(DataError) as e:
        D.check_plausible(tr, where=[f"line {k + 2}" for k in range(len(tr))])
    msg = str(e.value)
    assert (
        "|acceleration| above max_accel (15 m/s²): 1 row(s) of 1 vehicle(s) [3 (recording rec1)]"
        in msg
    )
    assert f"line {i + 2} (vehicle 3" in msg
    assert "vx below min_vx (driving backwards)" in msg and "[2 (recording rec1)]" in msg
    assert "|jerk| above max_jerk" in msg  # the 30 m/s² spike between two frames
    rep = D.check_plausible(tr, errors="report")
    assert set(rep["check"]) == {
        "|acceleration| above max_accel",
        "vx below min_vx (driving backwards)",
        "|jerk| above max_jerk",
    }
    assert D.check_plausible(make_tracks(10.0), errors="report").empty


def _two_recordings(make_tracks):
    a = make_tracks(5.0, recording="A")
    b = make_tracks(5.0, recording="B", vehicles=[1, 2])
    tr = pd.concat([a, b], ignore_index=True)
    tr.attrs = dict(a.attrs)
    return tr


def test_vehicle_addressed_by_recording_and_id(make_tracks):
    tr = _two_recordings(make_tracks)
    with pytest.raises(
        DataError, match=r"vehicle 1 exists in recordings A, B: pass \(recording, id\)"
    ):
        D.windows(tr, vehicle_id=1, desired_speed=25.0)
    with pytest.raises(DataError, match="vehicle 2 exists in recordings A, B"):
        D.windows(tr, vehicle_id=[3, 2], desired_speed=25.0)
    w = D.windows(tr, vehicle_id=[("A", 5)], desired_speed=25.0)
    assert set(w.recording) == {"A"} and set(w.vehicle_id) == {5}
    w = D.windows(tr, vehicle_id=[("B", 1), ("A", 1)], desired_speed=25.0)
    assert sorted(set(zip(w.recording, w.vehicle_id, strict=True))) == [("A", 1), ("B", 1)]
    assert set(D.windows(tr, vehicle_id=("B", 2), desired_speed=25.0).recording) == {"B"}
    assert set(D.windows(tr, vehicle_id=3, desired_speed=25.0).vehicle_id) == {3}  # only in A
    with pytest.raises(
        DataError, match=r"unknown vehicle \('B', 3\); vehicle 3 exists in recording\(s\) A"
    ):
        D.windows(tr, vehicle_id=[("B", 3)])
    # a desired speed per (recording, vehicle)
    ds = pd.Series({("A", 1): 20.0, ("B", 1): 30.0})
    w = D.windows(tr, vehicle_id=[("A", 1), ("B", 1)], desired_speed=ds)
    assert set(w.desired_speed[w.recording == "B"].tolist()) == {30.0}


def _road(n=60, hz=5.0):
    """Two lanes; vehicle 1 leads 2 in lane 1 at 1 s headway (congested, 15 m/s); vehicle 3
    in lane 2 drives free at 28 m/s for its first 4 s, then closes up on vehicle 4."""
    t = np.arange(n) / hz
    rows = []

    def add(vid, x, v, lane, prec):
        rows.append(
            pd.DataFrame(
                dict(
                    recording="r",
                    vehicle_id=vid,
                    frame=np.arange(n),
                    t=t,
                    x=x,
                    y=-(lane - 0.5) * 3.7,
                    vx=v,
                    vy=0.0,
                    ax=0.0,
                    ay=0.0,
                    speed=v,
                    length=4.5,
                    width=1.8,
                    lane_id=lane,
                    preceding_id=prec,
                )
            )
        )

    add(1, 100 + 15 * t, np.full(n, 15.0), 1, 0)
    add(2, 85 + 15 * t - 4.5 + 4.5, np.full(n, 15.0), 1, 1)  # front-to-front 15 m: headway 1 s
    v3 = np.where(t < 4, 28.0, 16.0)
    add(3, 0 + np.cumsum(v3) / hz, v3, 2, np.where(t < 4, 0, 4))
    add(4, 60 + 16 * t, np.full(n, 16.0), 2, 0)
    df = pd.concat(rows, ignore_index=True)
    return finalize_tracks(df, source="<road>", fmt="synthetic", frame_rate=hz)


def test_free_flow_desired_speed():
    tr = _road()
    ff = D.free_flow_speed(tr)
    assert ff.loc[("r", 3), "desired_speed"] == pytest.approx(28.0)  # its free frames only
    assert ff.loc[("r", 3), "source"] == "own"
    assert ff.loc[("r", 2), "source"] == "recording-free"  # always at 1 s headway
    # the fallback: the recording's 85th percentile over the free frames of all drivers
    free_speeds = np.r_[np.full(60, 15.0), np.full(20, 28.0), np.full(60, 16.0)]
    assert ff.loc[("r", 2), "desired_speed"] == pytest.approx(np.quantile(free_speeds, 0.85))
    w = D.windows(tr, desired_speed="free-flow")
    assert np.allclose(w.desired_speed[w.vehicle_id == 3].numpy(), 28.0)
    assert w.report["desired_speed_fallback_windows"] == int((w.vehicle_id == 2).sum())
    # the default is unchanged: the recording's 85th percentile over all rows
    w0 = D.windows(tr)
    assert np.allclose(w0.desired_speed.numpy(), np.quantile(tr["speed"], 0.85))
    with pytest.raises(ValueError, match="free-flow"):
        D.windows(tr, desired_speed="fast")


def test_lane_table_in_neighbours(make_tracks):
    tr = make_tracks(10.0)
    default = D.assign_neighbours(tr, only_missing=False)
    lanes = pd.DataFrame(
        dict(lane_id=[1, 2, 3], s_start=-1e4, s_end=1e4, d_centre=[-1.85, -5.55, -9.25], width=3.7)
    )
    same = D.assign_neighbours(tr, only_missing=False, lanes=lanes)
    pd.testing.assert_frame_equal(same, default)
    # lane 3 ends at x = 200 m: no right neighbours of lane 2 beyond (x + 1 m margin)
    ends = lanes.assign(s_end=[1e4, 1e4, 200.0])
    cut = D.assign_neighbours(tr, only_missing=False, lanes=ends)
    lane2 = cut["lane_id"].to_numpy() == 2
    far = lane2 & (cut["x"].to_numpy() > 200.0)
    near = lane2 & (cut["x"].to_numpy() < 150.0)
    assert (cut.loc[far, "right_following_id"] == 0).all() and (
        cut.loc[far, "right_preceding_id"] == 0
    ).all()
    assert (
        (cut.loc[near, D.NEIGHBOUR_COLUMNS] == default.loc[near, D.NEIGHBOUR_COLUMNS]).all().all()
    )
    # unknown lanes from a table with unequal widths: the nearest lane centre
    wide = pd.DataFrame(
        dict(lane_id=[1, 2], s_start=-1e4, s_end=1e4, d_centre=[-2.5, -7.0], width=[5.0, 4.0])
    )
    unk = tr.assign(lane_id=0, y=np.where(tr["vehicle_id"] == 1, -4.8, -2.0))
    got = D.assign_neighbours(unk, only_missing=False, lanes=wide)
    # vehicle 1 (y = -4.8) is in lane 1 by the table (its edge at -5.0), in lane 2 with 3.7 m
    # lanes: then the others (y = -2, lane 1) are its left neighbours
    fixed = D.assign_neighbours(unk, only_missing=False)
    v1 = (got["vehicle_id"] == 1).to_numpy()
    left = ["left_preceding_id", "left_alongside_id", "left_following_id"]
    assert (got.loc[v1, left] == 0).all().all()  # nothing left of lane 1
    assert (fixed.loc[v1, left] != 0).any().any()
