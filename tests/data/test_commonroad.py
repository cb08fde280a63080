"""CommonRoad loader: the simulator's merge on a curved road, written as CommonRoad XML by
commonroad-io's own CommonRoadFileWriter, read back into the canonical frame."""

from __future__ import annotations

import subprocess
import sys

import _curved
import numpy as np
import pandas as pd
import pytest

import svo_infer.data as D
from svo_infer.data import DataError
from svo_infer.data.roadframe import ReferenceLine

pytest.importorskip("commonroad")


@pytest.fixture(scope="module")
def xml(tmp_path_factory):
    sc = _curved.scenario()
    path = tmp_path_factory.mktemp("commonroad") / "ZAM_Curve-1_1_T-1.xml"
    return D.write_commonroad(
        sc["world"],
        path,
        sc["lanelets"],
        dt=0.1,
        static_obstacles=[(900, 1150.0, 1010.0, 0.3, 4.5, 1.8)],
    )


@pytest.fixture(scope="module")
def loaded(xml):
    return D.read_commonroad(xml)


def test_round_trip(loaded):
    sc = _curved.scenario()
    tr = loaded
    rec = "ZAM_SvoInfer-1_1_T-1"
    assert set(tr["recording"]) == {rec, rec + "_reverse"}
    m = tr.merge(sc["tracks"], on=["vehicle_id", "frame"], suffixes=("", "_sim"))
    main = m[m["recording"] == rec]
    err = {
        "s": np.abs(main["x"] - sc["s0"] - main["x_sim"]).max(),
        "d": np.abs(main["y"] - main["y_sim"]).max(),
        "vx": np.abs(main["vx"] - main["vx_sim"]).max(),
        "vy": np.abs(main["vy"] - main["vy_sim"]).max(),
        "speed": np.abs(main["speed"] - main["speed_sim"]).max(),
    }
    print("CommonRoad round trip:", {k: round(float(v), 4) for k, v in err.items()})
    assert err["s"] <= 0.05 and err["d"] <= 0.05
    assert err["vx"] <= 0.05 and err["vy"] <= 0.05 and err["speed"] <= 0.05
    assert (main["lane_id"] == main["lane_id_sim"]).all()
    assert (main["preceding_id"] == main["preceding_id_sim"]).all()
    assert tr.attrs["format"] == "commonroad"
    assert tr.attrs["frame_rate"] == pytest.approx(10.0) and tr.attrs["dt"] == pytest.approx(0.1)
    assert tr.attrs["dropped"]["static_obstacles"] == 1  # counted, not mixed in
    assert 900 not in set(tr["vehicle_id"])
    D.validate_tracks(tr)


def test_same_frame_as_interaction(loaded, tmp_path):
    csv, osm = _curved.interaction_files(tmp_path)
    a = D.read_interaction(csv, osm)
    b = loaded
    a = a[~a["recording"].str.endswith("_reverse")].reset_index(drop=True)
    b = b[~b["recording"].str.endswith("_reverse")].reset_index(drop=True)
    assert np.abs(a["x"].to_numpy() - b["x"].to_numpy()).max() < 5e-3
    assert np.abs(a["vx"].to_numpy() - b["vx"].to_numpy()).max() < 5e-3


def test_read_tracks_detects_xml(xml):
    tr = D.read_tracks(xml)
    assert tr.attrs["format"] == "commonroad"


def test_planning_problem_only(tmp_path):
    sc = _curved.scenario()
    p = D.write_commonroad(None, tmp_path / "pp.xml", sc["lanelets"], planning_problem=True)
    with pytest.raises(
        DataError, match=r"pp.xml: no dynamic obstacles .*1 planning problem\(s\) only"
    ):
        D.read_commonroad(p)


def test_unknown_obstacle_type(tmp_path):
    sc = _curved.scenario()
    w = sc["world"].copy()
    w["agent_type"] = np.where(w["vehicle_id"] == 4, "pedestrian", w["agent_type"])
    p = D.write_commonroad(w, tmp_path / "ped.xml", sc["lanelets"])
    with pytest.raises(DataError, match=r"ped.xml, obstacle 4: unknown agent type 'pedestrian'"):
        D.read_commonroad(p)
    tr = D.read_commonroad(p, other_types="drop")
    assert 4 not in set(tr["vehicle_id"]) and tr.attrs["dropped"]["obstacles_of_other_types"] == 1


def test_tracks_outside_lanelets(tmp_path):
    sc = _curved.scenario()
    w = sc["world"].copy()
    w.loc[w["vehicle_id"] == 5, "y"] += 30.0
    p = D.write_commonroad(w, tmp_path / "off.xml", sc["lanelets"])
    with pytest.raises(
        DataError,
        match=r"off.xml, obstacle 5, time step \d+: vehicle 5 .* lies outside every lanelet",
    ):
        D.read_commonroad(p)


def test_not_a_scenario(tmp_path):
    p = tmp_path / "x.xml"
    p.write_text("<root/>")
    with pytest.raises(DataError, match="cannot read as a CommonRoad XML scenario"):
        D.read_commonroad(p)


def test_import_does_not_need_commonroad():
    code = "import sys, svo_infer, svo_infer.data; print('commonroad' in sys.modules, 'lanelet2' in sys.modules)"
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout
    assert out.split() == ["False", "False"]


def test_curved_road_with_digitisation_noise(tmp_path):
    """A 300 m-radius road whose lanelet bounds zigzag by +-0.1 m (15 m period) and jog by
    3 cm at every lanelet join, as the NGSIM US-101 maps do, written by write_commonroad; three
    vehicles drive the lane centres at 20 m/s. The smoothed reference has the circle's
    curvature (within 3 %) and gives the vehicles' true offsets and rates; the spline through
    the bounds' vertices does not."""
    from svo_infer.data.lanes import Lanelet
    from svo_infer.sim.curved import curved_reference

    radius, w = 300.0, 3.7
    edge = curved_reference(400.0, radius=radius, straight=0.0, transition=0.0)
    lanelets = []
    for k in (1, 2, 3):
        for j, a in enumerate(range(0, 400, 100)):
            s = np.arange(a, a + 100.0 + 1e-9, 2.0)
            noise = 0.1 * np.cos(2 * np.pi * s / 15.0) + 0.03 * (j % 2)
            left = np.stack(edge.to_cartesian(s, -(k - 1) * w + noise), 1)
            right = np.stack(edge.to_cartesian(s, -k * w + noise), 1)
            lanelets.append(Lanelet(100 * k + j, left, right))
    t = np.arange(151) * 0.1
    rows = []
    for k in (1, 2, 3):
        s, d = 40.0 + 20.0 * t, np.full_like(t, -(k - 0.5) * w)
        x, y = edge.to_cartesian(s, d)
        vx, vy = edge.velocity_to_cartesian(s, d, 20.0, 0.0)
        rows.append(
            pd.DataFrame(
                {
                    "vehicle_id": k,
                    "frame": np.arange(len(t)),
                    "x": x,
                    "y": y,
                    "vx": vx,
                    "vy": vy,
                    "psi": np.arctan2(vy, vx),
                    "length": 4.5,
                    "width": 1.8,
                }
            )
        )
    path = D.write_commonroad(pd.concat(rows, ignore_index=True), tmp_path / "arc.xml", lanelets)
    tr = D.read_commonroad(path)
    info = tr.attrs["road"]["recordings"]["ZAM_SvoInfer-1_1_T-1"]
    # local curvature of the reported reference: circles through its points 10 m either side
    # (the points are rounded to 0.1 mm: too coarse for second differences 1 m apart)
    xy = np.asarray(info["reference_xy"])
    a, b, c = xy[:-20], xy[10:-10], xy[20:]
    la, lb, lc = (np.linalg.norm(p - q, axis=1) for p, q in ((b, c), (a, c), (a, b)))
    cross = (b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0]
    kappa = 2.0 * cross / (la * lb * lc)
    ref = ReferenceLine(xy)
    s_mid = ref.to_frenet(b)[0]
    on_road = (s_mid >= tr["x"].min()) & (s_mid <= tr["x"].max())
    kappa = kappa[on_road]
    print(
        f"curvature x R: {kappa.min() * radius:.4f} .. {kappa.max() * radius:.4f} "
        f"(max |kappa| x R {info['max_abs_kappa'] * radius:.4f}); "
        f"|vx - 20| {np.abs(tr['vx'] - 20).max():.4f}; max |kappa d| {info['max_abs_kappa_d']:.4f}"
    )
    assert np.abs(kappa * radius - 1.0).max() < 0.03
    assert info["max_abs_kappa"] * radius == pytest.approx(1.0, abs=0.03)
    assert info["max_abs_kappa_d"] == pytest.approx(2.5 * w / radius, rel=0.05)
    assert np.abs(tr["y"] + (tr["lane_id"] - 0.5) * w).max() < 0.05
    assert np.abs(tr["vx"] - 20.0).max() < 0.05 and np.abs(tr["vy"]).max() < 0.05
    assert sorted(tr["lane_id"].unique()) == [1, 2, 3]
    raw = D.read_commonroad(path, smooth_reference_m=None, check=False)
    raw_info = raw.attrs["road"]["recordings"]["ZAM_SvoInfer-1_1_T-1"]
    assert raw_info["max_abs_kappa"] * radius > 5  # the kinked line: curvature far off
    assert np.abs(raw["vx"] - 20.0).max() > 0.5
