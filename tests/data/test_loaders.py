"""Writers -> files in the real formats -> loaders: SI units, axes, centres, mirroring."""

import numpy as np
import pandas as pd
import pytest

from svo_infer import data as D
from svo_infer.data.loaders.ngsim import FT

# Tolerances (measured on these trajectories: x 0.0004 m, y 0.013 m, vx 0.005 m/s,
# vy 0.037 m/s, ax 0.024 m/s^2, ay 0.38 m/s^2 at the lane change's jerk steps): the
# Savitzky-Golay smoothing (2.1 s, cubic) of NGSIM positions changes them a little.
NGSIM_TOL = {"x": 0.02, "y": 0.03, "vx": 0.02, "vy": 0.06, "ax": 0.05, "ay": 0.5, "speed": 0.02}
HIGHD_TOL = 1e-5  # six decimals in the csv


@pytest.fixture(scope="module")
def tr10(make_tracks):
    return make_tracks(10.0)


@pytest.fixture(scope="module")
def tr25(make_tracks):
    return make_tracks(25.0)


def _cmp(a, b, tol):
    assert len(a) == len(b)
    for c, t in tol.items():
        err = np.abs(a[c].to_numpy() - b[c].to_numpy()).max()
        assert err < t, f"{c}: max error {err} >= {t}"


@pytest.mark.parametrize("fmt", ["txt", "csv"])
def test_ngsim_roundtrip(tmp_path, tr10, fmt):
    p = D.write_ngsim(tr10, tmp_path / f"rec1.{fmt}", fmt=fmt)
    back = D.read_ngsim(p)
    assert back.attrs["format"] == f"ngsim-{fmt}" and back.attrs["frame_rate"] == 10.0
    assert back.attrs["dropped"] == {}
    assert list(back.columns) == D.CANONICAL_COLUMNS
    for c, dt in D.DTYPES.items():
        if dt != "str":
            assert str(back[c].dtype) == dt, c
    _cmp(back, tr10, NGSIM_TOL)
    assert (back["lane_id"].to_numpy() == tr10["lane_id"].to_numpy()).all()
    assert (back[D.NEIGHBOUR_COLUMNS].to_numpy() == tr10[D.NEIGHBOUR_COLUMNS].to_numpy()).all()
    np.testing.assert_allclose(back["t"], back["frame"] / 10.0)


def test_ngsim_units_and_axes(tmp_path, tr10, track_model):
    p = D.write_ngsim(tr10, tmp_path / "a.txt")
    raw = pd.read_csv(p, sep=r"\s+", header=None)
    truck = raw[raw[0] == track_model.TRUCK].iloc[0]
    row = tr10[tr10.vehicle_id == track_model.TRUCK].iloc[0]
    # Local_Y is the front centre in feet; Local_X is to the right in feet
    assert truck[5] == pytest.approx((row.x + 5.0) / FT, abs=1e-3)
    assert truck[4] == pytest.approx(-row.y / FT, abs=1e-3)
    assert truck[8] == pytest.approx(10.0 / FT, abs=1e-3)
    back = D.read_ngsim(p)
    # SI: ~24 m/s, not ~80 ft/s; lane 1 (leftmost) has the largest y
    assert 20 < back["speed"].mean() < 27
    by_lane = back[back.vehicle_id != track_model.LC_VEHICLE].groupby("lane_id")["y"].mean()
    assert by_lane[1] > by_lane[2] > by_lane[3]
    assert by_lane[1] == pytest.approx(track_model.lane_centre(1), abs=0.02)
    # the lane change goes to the left: vy > 0 during it
    lc = back[(back.vehicle_id == track_model.LC_VEHICLE) & (back.t.between(14, 16))]
    assert (lc["vy"] > 0.3).all()


def test_ngsim_csv_locations_and_case(tmp_path, make_tracks):
    a = make_tracks(10.0, recording="us-101", vehicles=[1, 2])
    b = make_tracks(10.0, recording="i-80", vehicles=[1, 3])
    both = pd.concat([a, b], ignore_index=True)
    both.attrs = a.attrs
    p = D.write_ngsim(both, tmp_path / "x.csv", fmt="csv")
    raw = pd.read_csv(p)
    assert {"Location", "O_Zone", "Int_ID", "Movement"} <= set(raw.columns)
    raw.columns = [c.upper() if c.startswith("v_") else c.lower() for c in raw.columns]
    raw.to_csv(p, index=False)
    back = D.read_ngsim(p)
    assert sorted(back["recording"].unique()) == ["i-80", "us-101"]
    assert len(back) == len(both)


def test_ngsim_unsorted_csv_needs_sort(tmp_path, tr10):
    p = D.write_ngsim(tr10, tmp_path / "x.csv", fmt="csv")
    raw = pd.read_csv(p).sample(frac=1.0, random_state=1)
    raw.to_csv(p, index=False)
    with pytest.raises(D.DataError, match="backwards"):
        D.read_ngsim(p)
    back = D.read_ngsim(p, sort=True)
    _cmp(back, tr10, NGSIM_TOL)


@pytest.mark.parametrize("direction", [1, 2])
def test_highd_roundtrip_and_mirror(tmp_path, tr25, direction, track_model):
    p = D.write_highd(tr25, tmp_path, recording_id=3, driving_direction=direction)
    assert p.name == "03_tracks.csv"
    raw = pd.read_csv(p)
    meta = pd.read_csv(tmp_path / "03_tracksMeta.csv")
    rec = pd.read_csv(tmp_path / "03_recordingMeta.csv")
    assert list(raw.columns) == D.loaders.highd.HIGHD_TRACK_COLUMNS
    assert list(meta.columns) == D.loaders.highd.HIGHD_META_COLUMNS
    assert list(rec.columns) == D.loaders.highd.HIGHD_RECORDING_COLUMNS
    assert rec["frameRate"].iloc[0] == 25
    # box: width along x = length; corner + half = centre; direction 1 drives toward -x
    t = raw[raw.id == track_model.TRUCK].iloc[0]
    row = tr25[tr25.vehicle_id == track_model.TRUCK].iloc[0]
    sign = -1 if direction == 1 else 1
    assert t.width == pytest.approx(10.0) and t.height == pytest.approx(2.5)
    assert t.x + t.width / 2 == pytest.approx(sign * row.x, abs=1e-5)
    assert t.y + t.height / 2 == pytest.approx(-sign * row.y, abs=1e-5)
    assert np.sign(t.xVelocity) == sign
    back = D.read_highd(p)
    assert back.attrs["frame_rate"] == 25.0 and back.attrs["format"] == "highd"
    assert back["recording"].iloc[0] == "03"
    _cmp(
        back,
        tr25,
        {c: HIGHD_TOL for c in ["x", "y", "vx", "vy", "ax", "ay", "length", "width", "speed"]},
    )
    assert (back["vx"] > 0).all()
    assert (back[D.NEIGHBOUR_COLUMNS].to_numpy() == tr25[D.NEIGHBOUR_COLUMNS].to_numpy()).all()
    # write -> read -> write -> read
    p2 = D.write_highd(back, tmp_path / "again", recording_id=3, driving_direction=direction)
    _cmp(D.read_highd(p2), back, {c: 2 * HIGHD_TOL for c in ["x", "y", "vx", "vy"]})


@pytest.mark.parametrize("version", ["5", "7.3"])
def test_csp_mat_roundtrip(tmp_path, tr10, version):
    p = D.write_csp_mat(tr10, tmp_path / "TestSet.mat", version=version)
    if version == "7.3":
        import h5py

        assert h5py.is_hdf5(p)
        with open(p, "rb") as fh:
            assert fh.read(19) == b"MATLAB 7.3 MAT-file"
    back = D.read_csp_mat(p)
    assert back.attrs["format"] == "csp-mat" and back.attrs["frame_rate"] == 10.0
    # no sizes in the file: 4.5 m assumed, so compare the front for the truck
    front_b = back["x"] + back["length"] / 2
    front_t = tr10["x"] + tr10["length"] / 2
    assert np.abs(front_b - front_t).max() < NGSIM_TOL["x"]
    _cmp(back, tr10, {k: v for k, v in NGSIM_TOL.items() if k != "x"})
    assert (back["lane_id"].to_numpy() == tr10["lane_id"].to_numpy()).all()
    assert sum(back.attrs["filled"].values()) > 0  # traj rows filtered at the edges


def test_csp_mat_layout(tmp_path, tr10, track_model):
    import scipy.io as sio

    p = D.write_csp_mat(tr10, tmp_path / "TrainSet.mat", filter_edges=False)
    m = sio.loadmat(p)
    traj, T = m["traj"], m["tracks"]
    assert traj.shape == (len(tr10), 47)
    r = traj[(traj[:, 1] == 1) & (traj[:, 2] == 100)][0]
    # vehicle 3 is alongside vehicle 1 in the left lane: left-lane cells 1-13, cell 7 = alongside
    assert r[0] == 1 and r[5] == 2
    assert r[8 + 6] == 3 and (r[21:34] == 0).all()
    track = T[0, 1]
    assert track.shape[0] == 3 and track[0, 0] == 100
    assert track[2, 0] == pytest.approx(
        (tr10[tr10.vehicle_id == 2].x.iloc[0] + 2.25) / FT, abs=1e-6
    )
    # lateral maneuver 2 (left) around the lane change of vehicle 5
    lc = traj[(traj[:, 1] == track_model.LC_VEHICLE) & (traj[:, 2] == 150)][0]
    assert lc[6] == 2


@pytest.mark.parametrize("kind", ["txt", "csv", "highd", "mat"])
def test_read_tracks_detects(tmp_path, tr10, tr25, kind):
    if kind == "highd":
        p = D.write_highd(tr25, tmp_path)
        expect = "highd"
    elif kind == "mat":
        p = D.write_csp_mat(tr10, tmp_path / "ValSet.mat")
        expect = "csp-mat"
    else:
        p = D.write_ngsim(tr10, tmp_path / f"a.{kind}", fmt=kind)
        expect = f"ngsim-{kind}"
    back = D.read_tracks(p)
    assert back.attrs["format"] == expect
    text = D.format_description(D.describe(back))
    assert "vehicle" in text and "Hz" in text and "rows filtered" in text


def test_resample_25_to_5(tr25, track_model):
    r = D.resample(tr25, 5)
    assert r.attrs["frame_rate"] == 5 and r.attrs["source_frame_rate"] == 25.0
    assert len(r) == len(tr25) // 5
    assert (r["frame"] % 5 == 0).all()
    assert (r.groupby("vehicle_id")["frame"].diff().dropna() == 5).all()
    for vid, g in r.groupby("vehicle_id"):
        x, y, vx, vy, ax, ay = track_model.analytic(vid, g["t"].to_numpy())
        # 5-sample (0.2 s) moving average: error ~ a * (0.2 s)^2 / 24
        assert np.abs(g["x"] - x).max() < 0.01
        assert np.abs(g["vx"] - vx).max() < 0.01
        assert np.abs(g["y"] - y).max() < 0.01


def test_resample_10_to_5_and_non_integer(tr10, make_tracks, track_model):
    r = D.resample(tr10, 5)
    assert len(r) == len(tr10) // 2 and (r["frame"] % 2 == 0).all()
    np.testing.assert_allclose(r["t"], r["frame"] / 10.0)
    x = track_model.analytic(1, r[r.vehicle_id == 1]["t"].to_numpy())[0]
    assert np.abs(r[r.vehicle_id == 1]["x"] - x).max() < 0.01
    q = D.resample(make_tracks(25.0), 10)  # ratio 2.5: interpolation onto t = k / 10
    assert q.attrs["frame_rate"] == 10
    np.testing.assert_allclose(q["t"], q["frame"] / 10.0)
    g = q[q.vehicle_id == 3]
    assert np.abs(g["x"] - track_model.analytic(3, g["t"].to_numpy())[0]).max() < 0.02


def test_resample_gap_splits_segments(tr10, track_model):
    gap = tr10[~tr10.frame.between(150, 152)].reset_index(drop=True)
    gap.attrs = tr10.attrs
    r = D.resample(gap, 5)
    assert not r.frame.between(150, 152).any()
    g = r[r.vehicle_id == 1]
    assert np.abs(g["x"] - track_model.analytic(1, g["t"].to_numpy())[0]).max() < 0.01


def test_assign_neighbours(tr10, track_model):
    row = tr10[(tr10.vehicle_id == 2) & (tr10.frame == 120)].iloc[0]
    assert row.preceding_id == 1 and row.following_id == track_model.LC_VEHICLE
    assert row.left_preceding_id == 3
    assert (
        row.right_following_id == track_model.TRUCK and row.right_preceding_id == 0
    )  # truck front 298.1 m < rear 300.1 m
    truck = tr10[(tr10.vehicle_id == track_model.TRUCK) & (tr10.frame == 120)].iloc[0]
    assert truck.left_preceding_id == 2 and truck.left_following_id == track_model.LC_VEHICLE
    # alongside: vehicles 1 and 3 overlap at t = 10 s
    r1 = tr10[(tr10.vehicle_id == 1) & (tr10.frame == 100)].iloc[0]
    assert r1.left_alongside_id == 3 and r1.left_preceding_id != 3
