"""Real recordings as published: three CommonRoad scenarios converted from NGSIM US-101
(``../shared/data/commonroad_us101`` beside the project root), read with the defaults and
checked against the files' own positions (parsed here with ``xml.etree``, not the loader)."""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import svo_infer.data as D
from svo_infer.data import DataError
from svo_infer.data.roadframe import ReferenceLine

pytest.importorskip("commonroad")

US101 = (
    Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "commonroad_us101"
).resolve()
FILES = ["USA_US101-1_1_T-1.xml", "USA_US101-15_1_T-1.xml", "USA_US101-24_2_T-1.xml"]
DISAGREES = {"USA_US101-1_1_T-1.xml"}  # stored velocities ~0.4 m/s above the positions' speed

pytestmark = pytest.mark.skipif(
    not US101.is_dir(),
    reason=f"the shared real recordings are absent ({US101}: CI has ../shared beside the project)",
)


def file_states(path) -> pd.DataFrame:
    """Every dynamic obstacle's states: ``vehicle_id, frame, X, Y, v_file`` and ``v_pos``, the
    central difference ``|p[k+1] - p[k-1]| / (2 dt)`` of the positions (NaN where a neighbour
    frame is missing), parsed from the XML."""
    root = ET.parse(path).getroot()
    dt = float(root.get("timeStepSize"))
    rows = []
    for ob in root.iter("dynamicObstacle"):
        states = [ob.find("initialState")] + list(ob.find("trajectory").iter("state"))
        for st in states:
            rows.append(
                (
                    int(ob.get("id")),
                    int(st.find("time/exact").text),
                    float(st.find("position/point/x").text),
                    float(st.find("position/point/y").text),
                    float(st.find("velocity/exact").text),
                )
            )
    df = pd.DataFrame(rows, columns=["vehicle_id", "frame", "X", "Y", "v_file"])
    df = df.sort_values(["vehicle_id", "frame"]).reset_index(drop=True)
    g = df.groupby("vehicle_id")
    nxt = (g["frame"].shift(-1) == df["frame"] + 1) & (g["frame"].shift(1) == df["frame"] - 1)
    v = np.hypot(g["X"].shift(-1) - g["X"].shift(1), g["Y"].shift(-1) - g["Y"].shift(1)) / (2 * dt)
    df["v_pos"] = np.where(nxt, v, np.nan)
    return df


@pytest.fixture(scope="module", params=FILES)
def scenario(request):
    path = US101 / request.param
    return request.param, path, D.read_commonroad(path), file_states(path)


def test_reads_with_defaults_and_counts_what_it_drops(scenario):
    name, _, tr, fs = scenario
    dropped = tr.attrs["dropped"]
    assert set(dropped) <= {"rows_in_segments_shorter_than_5_frames"}
    assert len(tr) + sum(dropped.values()) == len(fs)  # nothing left out silently
    D.validate_tracks(tr)


def test_frenet_distortion_small(scenario):
    _, _, tr, _ = scenario
    for rec, info in tr.attrs["road"]["recordings"].items():
        assert info["max_abs_kappa_d"] <= 0.05
        # the same from the reference line the loader reports, rebuilt here
        ref = ReferenceLine(np.asarray(info["reference_xy"]))
        rows = tr[tr["recording"] == rec]
        kd = np.abs(ref.curvature(rows["x"].to_numpy()) * rows["y"].to_numpy())
        print(f"{rec}: max |kappa d| {kd.max():.4f} (loader {info['max_abs_kappa_d']:.4f})")
        assert kd.max() <= 0.05


def test_speed_matches_the_positions(scenario):
    name, _, tr, fs = scenario
    m = tr.merge(fs, on=["vehicle_id", "frame"], how="left", validate="one_to_one")
    ok = m["v_pos"].notna()
    dv = np.abs(m["speed"] - m["v_pos"])[ok]
    p99 = float(np.quantile(dv, 0.99))
    print(
        f"{name}: |speed - position speed| p50 {dv.median():.3f} p99 {p99:.3f} m/s, {ok.sum()} rows"
    )
    assert ok.sum() > 0.9 * len(m) and p99 <= 0.3


def test_stored_velocity_disagreement_is_reported(scenario):
    name, path, tr, fs = scenario
    d = np.abs(fs["v_file"] - fs["v_pos"]).dropna()
    desc = D.describe(tr)
    (rec,) = desc["recordings"]
    sv = desc["recordings"][rec]["stored_velocity"]
    assert sv["rows"] == len(d)
    assert sv["median_abs_mps"] == pytest.approx(float(np.median(d)), abs=1e-9)
    assert sv["p99_abs_mps"] == pytest.approx(float(np.quantile(d, 0.99)), abs=1e-9)
    text = D.format_description(desc)
    line = next(ln for ln in text.splitlines() if ln.strip().startswith("stored velocity"))
    print(line)
    assert (
        f"median {np.median(d):.2f} m/s" in line and f"p99 {np.quantile(d, 0.99):.2f} m/s" in line
    )
    if name in DISAGREES:
        assert 0.3 < np.median(d) < 0.5
        assert "DISAGREES with the file's own positions" in line and "higher" in line
    else:
        assert "agrees with the positions" in line


def test_a_real_error_is_still_refused(tmp_path):
    """A 30 m jump along the road in the middle of one vehicle's track (the vehicle farthest
    upstream, so the jump stays on the map): refused, naming file, obstacle and time step."""
    src = US101 / "USA_US101-24_2_T-1.xml"
    tree = ET.parse(src)

    def mid(ob):
        states = list(ob.find("trajectory").iter("state"))
        return states, states[len(states) // 2]

    def along(ob):
        st = mid(ob)[1]
        h = float(st.find("orientation/exact").text)
        x, y = (float(st.find(f"position/point/{c}").text) for c in "xy")
        return x * np.cos(h) + y * np.sin(h)

    ob = min(tree.getroot().iter("dynamicObstacle"), key=along)
    oid = int(ob.get("id"))
    states, first = mid(ob)
    k0 = int(first.find("time/exact").text)
    h = float(first.find("orientation/exact").text)
    for st in states[len(states) // 2 :]:
        for c, u in (("x", np.cos(h)), ("y", np.sin(h))):
            e = st.find(f"position/point/{c}")
            e.text = f"{float(e.text) + 30.0 * u:.4f}"
    bad = tmp_path / "USA_US101-24_2_T-1.xml"
    tree.write(bad)
    with pytest.raises(DataError) as e:
        D.read_commonroad(bad)
    msg = str(e.value)
    print(msg[:400])
    assert msg.startswith(f"{bad}: implausible motion")
    assert "acceleration" in msg and f"vehicle {oid}" in msg
    steps = [int(k) for k in re.findall(rf"obstacle {oid}, time step (\d+)", msg)]
    assert steps and all(abs(k - k0) <= 6 for k in steps)  # within the smoothing window
