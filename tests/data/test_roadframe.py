"""Road frames: the reference line's Frenet projection, the shared Savitzky-Golay step, the
fitted reference line, UTM and lanelet2 OSM parsing."""

from __future__ import annotations

import numpy as np
import pytest

import svo_infer.data as D
from svo_infer.data.lanes import (
    RoadMap,
    lanelet2_available,
    latlon_to_local,
    local_to_latlon,
    orient_lanelet,
    read_lanelet_osm,
)
from svo_infer.data.roadframe import (
    ReferenceLine,
    fit_reference,
    lane_peaks,
    savgol_segments,
    segment_starts,
    window_frames,
)
from svo_infer.data.smoothline import smooth_reference
from svo_infer.sim.curved import curved_reference

R, C = 150.0, np.array([1000.0, 1150.0])  # circle of radius R about C, counter-clockwise


def _arc(th):
    return np.stack([C[0] + R * np.sin(th), C[1] - R * np.cos(th)], -1)


def test_reference_line_on_a_circle():
    th = np.linspace(-0.3, 1.2, 100)
    ref = ReferenceLine(_arc(th))  # nodes every 2.3 m
    assert ref.length == pytest.approx(R * 1.5, abs=1e-4)
    s = np.linspace(0.0, ref.length, 300)
    d = np.linspace(-9.0, 9.0, 300)
    x, y = ref.to_cartesian(s, d)
    # exact Frenet coordinates on the circle: s = R (angle - angle0), d = R - distance to C
    ang = np.arctan2(x - C[0], C[1] - y)
    assert np.abs(R * (ang + 0.3) - s).max() < 1e-4
    assert np.abs(R - np.hypot(x - C[0], y - C[1]) - d).max() < 1e-5
    s2, d2 = ref.to_frenet(x, y)
    assert np.abs(s2 - s).max() < 1e-8 and np.abs(d2 - d).max() < 1e-8
    assert np.abs(ref.curvature(s[5:-5]) - 1 / R).max() < 1e-4
    assert np.abs(np.angle(np.exp(1j * (ref.heading(s) - (th[0] + s / R))))).max() < 1e-5
    # velocities: a vehicle at constant offset d and ds/dt = v moves at (1 - d/R) v in the world
    vx, vy = ref.velocity_to_cartesian(s, d, 20.0, 0.5)
    assert np.abs(np.hypot(vx, vy) - np.hypot((1 - d / R) * 20.0, 0.5)).max() < 1e-3
    vs, vd = ref.velocity_to_frenet(s, d, vx, vy)
    assert np.abs(vs - 20.0).max() < 1e-9 and np.abs(vd - 0.5).max() < 1e-9


def test_reference_line_beyond_ends_and_derived_lines():
    ref = ReferenceLine([[0.0, 0.0], [10.0, 0.0]])
    s, d = ref.to_frenet([-5.0, 15.0, 5.0], [1.0, -2.0, 0.5])
    assert np.allclose(s, [-5.0, 15.0, 5.0]) and np.allclose(d, [1.0, -2.0, 0.5])
    assert np.allclose(ref.to_cartesian(-5.0, 1.0), (-5.0, 1.0))
    r = ref.reversed()
    assert np.allclose(r.to_frenet(2.0, 1.0), (8.0, -1.0))
    o = ref.offset(-3.0)
    assert np.allclose(o.to_frenet(5.0, 0.0), (5.0, 3.0))
    with pytest.raises(ValueError):
        ReferenceLine([[1.0, 1.0], [1.0, 1.0]])


def test_savgol_segments_is_the_ngsim_filter():
    from scipy.signal import savgol_filter

    rng = np.random.default_rng(0)
    v = np.cumsum(rng.normal(size=60))
    starts = segment_starts([np.r_[np.zeros(30), np.ones(30)]], np.r_[np.arange(30), np.arange(30)])
    assert list(starts) == [0, 30]
    p, v1, v2 = savgol_segments(v, starts, 21, 0.1)
    # where the centred window fits (rows 10..19 of each segment): the filter itself
    assert np.array_equal(p[10:20], savgol_filter(v[:30], 21, 3, mode="interp")[10:20])
    assert np.array_equal(
        v1[40:50], savgol_filter(v[30:], 21, 3, deriv=1, delta=0.1, mode="interp")[10:20]
    )
    assert np.array_equal(
        v2[10:20], savgol_filter(v[:30], 21, 3, deriv=2, delta=0.1, mode="interp")[10:20]
    )
    # the first and last 10 rows: quadratic fits to the frames of their window that exist
    t = np.arange(30) * 0.1
    for i in (0, 3, 9):
        c = np.polyfit(t[: i + 11], v[: i + 11], 2)  # row i of segment 1: frames 0 .. i + 10
        assert p[i] == pytest.approx(np.polyval(c, t[i]), abs=1e-9)
        assert v1[i] == pytest.approx(np.polyval(np.polyder(c), t[i]), abs=1e-8)
        assert v2[i] == pytest.approx(2 * c[0], abs=1e-7)
        j = 29 - i  # row j of segment 2: frames j - 10 .. 29
        c = np.polyfit(t[j - 10 :], v[30 + j - 10 :], 2)
        assert p[30 + j] == pytest.approx(np.polyval(c, t[j]), abs=1e-9)
        assert v1[30 + j] == pytest.approx(np.polyval(np.polyder(c), t[j]), abs=1e-8)
        assert v2[30 + j] == pytest.approx(2 * c[0], abs=1e-7)
    assert (
        window_frames(2.1, 10.0) == 21
        and window_frames(1.0, 10.0) == 11
        and window_frames(0.1, 10) == 5
    )
    # a gap starts a segment
    assert list(segment_starts([np.zeros(6)], [0, 1, 2, 5, 6, 7])) == [0, 3]


def test_savgol_ends_exact_on_constant_acceleration():
    """Closed forms: a quadratic track is reproduced with its derivatives at every frame (ends
    included); a cubic one wherever the centred window fits, as savgol_filter does."""
    from scipy.signal import savgol_filter

    dt = 0.1
    for m in (5, 6, 8, 11, 12, 40):  # shorter and longer than the window
        t = 2.0 + np.arange(m) * dt
        x = 150.0 + 18.0 * t - 1.25 * t**2
        p, v, a = savgol_segments(x, [0], 11, dt)
        assert np.abs(p - x).max() < 1e-9
        assert np.abs(v - (18.0 - 2.5 * t)).max() < 1e-9
        assert np.abs(a + 2.5).max() < 1e-9
        xc = x + 0.4 * t**3
        p, v, a = savgol_segments(xc, [0], 11, dt)
        w = min(11, m if m % 2 else m - 1)
        inner = slice(w // 2, m - w // 2)
        assert np.abs(v[inner] - (18.0 - 2.5 * t + 1.2 * t**2)[inner]).max() < 1e-9
        assert np.abs(a[inner] - (-2.5 + 2.4 * t)[inner]).max() < 1e-9
        ref = savgol_filter(xc, w, 3, deriv=2, delta=dt, mode="interp")
        assert np.array_equal(a[inner], ref[inner])


def test_savgol_end_noise():
    """White noise in, the noise of the estimates out (the filters are linear: the norms of
    their responses to unit impulses; window 11). At the end frame the acceleration carries
    4.8x the interior's noise (savgol_filter's interp mode: 5.7x), one to three frames from
    the end two thirds of interp's; the velocity 3.5x at the end frame (interp: 3.3x; a
    quadratic through the 6 frames that exist trades a little noise there for less bias)."""
    from scipy.signal import savgol_filter

    n, dt = 40, 0.1
    eye = np.eye(n)

    def noise(f):
        out = np.stack([np.stack(f(e)) for e in eye])  # (impulse, estimate, frame)
        return np.sqrt((out**2).sum(0))  # (estimate, frame)

    new = noise(lambda e: savgol_segments(e, [0], 11, dt))
    old = noise(
        lambda e: [savgol_filter(e, 11, 3, deriv=k, delta=dt, mode="interp") for k in range(3)]
    )
    assert np.allclose(new[:, 5:35], old[:, 5:35], rtol=1e-12)  # interior: the same filter
    ratio = new[:, :5] / new[:, 20:21]  # end frames over the interior
    old_ratio = old[:, :5] / old[:, 20:21]
    print("acceleration noise / interior, frames 0-4:", ratio[2].round(2), old_ratio[2].round(2))
    assert ratio[2, 0] == pytest.approx(4.79, abs=0.01) and (ratio[2] <= old_ratio[2]).all()
    assert (ratio[2, 1:4] <= 0.75 * old_ratio[2, 1:4]).all()
    assert ratio[1, 0] == pytest.approx(3.47, abs=0.01)
    assert np.allclose(new[:, 35:], new[:, 4::-1], rtol=1e-12)  # the other end: the same
    assert old[2, 0] / old[2, 20] == pytest.approx(5.68, abs=0.01)
    assert old[1, 0] / old[1, 20] == pytest.approx(3.29, abs=0.01)


def test_smooth_reference_keeps_a_circle_and_removes_a_zigzag():
    """A 300 m-radius arc whose vertices zigzag by +-0.1 m with a 15 m period (as the US-101
    lanelet bounds do): the smoothed line has the circle's curvature within 2 % beyond 24 m
    (3 smoothing lengths) of its ends and 12 % at the ends (one-sided there: the zigzag's
    phase is not averaged out), and stays within 3 cm of the true arc; the spline through
    the vertices is off by a factor 7. Without the zigzag: 0.1 % inside, 0.5 % at the ends."""
    radius, c = 300.0, np.array([0.0, 300.0])
    u = np.arange(0.0, 400.0, 2.5)  # arc length of the vertices
    th = u / radius
    for amp, inner, ends in ((0.1, 0.02, 0.12), (0.0, 1e-3, 5e-3)):
        r = radius - amp * np.cos(2 * np.pi * u / 15.0)
        xy = np.stack([c[0] + r * np.sin(th), c[1] - r * np.cos(th)], 1)
        ref, info = smooth_reference(xy)
        s = np.linspace(0.0, ref.length, 801)
        err = np.abs(ref.curvature(s) * radius - 1.0)
        away = (s > 24.0) & (s < ref.length - 24.0)
        print(
            f"zigzag {amp} m: curvature error {err[away].max():.4f} inside, {err.max():.4f} in all"
        )
        assert err[away].max() < inner and err.max() < ends
        x, y = ref.to_cartesian(s, 0.0)
        assert np.abs(np.hypot(x - c[0], y - c[1]) - radius).max() < 0.03
        assert info["max_deviation_m"] == pytest.approx(amp, abs=0.03)
        assert info["max_abs_kappa"] * radius == pytest.approx(1.0, abs=ends)
    r = radius - 0.1 * np.cos(2 * np.pi * u / 15.0)
    zig = np.stack([c[0] + r * np.sin(th), c[1] - r * np.cos(th)], 1)
    raw = ReferenceLine(zig)
    assert np.abs(raw.curvature(np.linspace(24.0, raw.length - 24.0, 400)) * radius - 1).max() > 5
    # no smoothing: the spline through the vertices; a straight polyline stays exact
    assert np.array_equal(smooth_reference(zig, None)[0].vertices, raw.vertices)
    line, _ = smooth_reference([[0.0, 0.0], [5.0, 5.0], [30.0, 30.0]])
    s2, d2 = line.to_frenet([10.0, 20.0], [11.0, 19.0])
    assert np.allclose(s2, [10.5 * np.sqrt(2), 19.5 * np.sqrt(2)], atol=1e-9)
    assert np.allclose(d2, [np.sqrt(0.5), -np.sqrt(0.5)], atol=1e-9)


def test_lane_peaks():
    rng = np.random.default_rng(1)
    d = np.concatenate([c + 0.1 * rng.normal(size=400) for c in (-1.85, -5.55, -9.25)])
    assert np.allclose(lane_peaks(d), [-1.85, -5.55, -9.25], atol=0.05)
    assert np.allclose(lane_peaks(np.full(10, 0.3)), [0.3], atol=1e-9)


def test_fit_reference_on_curved_lanes():
    edge = curved_reference(300.0)
    rng = np.random.default_rng(2)
    s = rng.uniform(0, 300, 3000)
    lane = rng.integers(1, 4, 3000)
    lane[s > 150] = np.minimum(lane[s > 150], 2)  # lane 3 ends: the mix of lanes changes
    d = -(lane - 0.5) * 3.7 + 0.05 * rng.normal(size=3000)
    x, y = edge.to_cartesian(s, d)
    ref, info = fit_reference(x, y, heading=edge.heading(s))
    s2, d2 = ref.to_frenet(x, y)
    assert np.abs(d2 - d).max() < 0.3
    assert np.ptp(s2 - s) < 0.5
    assert np.allclose(info["lane_centres_m"], [-1.85, -5.55, -9.25], atol=0.15)
    assert info["rms_residual_m"] < 0.1
    # headings against the fit reverse it
    rev, _ = fit_reference(x, y, heading=edge.heading(s) + np.pi)
    assert np.cos(rev.heading(0.0) - (edge.heading(300.0) + np.pi)) > 0.99


def test_utm_matches_lanelet2():
    lat = np.array([0.0, 0.00903, 0.01, 0.0005])
    lon = np.array([0.0, 0.00897, 0.02, 0.0001])
    x, y = latlon_to_local(lat, lon)
    la, lo = local_to_latlon(x, y)
    assert np.abs(la - lat).max() < 1e-12 and np.abs(lo - lon).max() < 1e-12
    assert abs(x[1] - 999.0) < 5.0 and abs(y[1] - 998.5) < 5.0  # ~1 km from the origin
    if not lanelet2_available():
        pytest.skip("lanelet2 not installed")
    import lanelet2
    from lanelet2.io import Origin
    from lanelet2.projection import UtmProjector

    proj = UtmProjector(Origin(0.0, 0.0))
    for a, b, px, py in zip(lat, lon, x, y, strict=True):
        p = proj.forward(lanelet2.core.GPSPoint(a, b))
        assert abs(p.x - px) < 1e-6 and abs(p.y - py) < 1e-6


# the INTERACTION repository's own test map (.TestScenarioForScripts.osm): two lanelets sharing
# way 11; lanelet 21's bounds run against its direction of travel
_TEST_OSM = """<?xml version="1.0"?>
<osm version="0.6" generator="lanelet2">
  <node id="1" visible="true" version="1" lat="0.00000903483" lon="0.00000897435" />
  <node id="2" visible="true" version="1" lat="0.00000903484" lon="0.00090640957" />
  <node id="3" visible="true" version="1" lat="0.00003613932" lon="0.00000897435" />
  <node id="4" visible="true" version="1" lat="0.00003613935" lon="0.00090640957" />
  <node id="5" visible="true" version="1" lat="0.00006324382" lon="0.00000897435" />
  <node id="6" visible="true" version="1" lat="0.00006324382" lon="0.00090640957" />
  <way id="10" visible="true" version="1"><nd ref="1" /><nd ref="2" /><tag k="type" v="road_border" /></way>
  <way id="11" visible="true" version="1"><nd ref="3" /><nd ref="4" /><tag k="subtype" v="dashed" /><tag k="type" v="line_thin" /></way>
  <way id="12" visible="true" version="1"><nd ref="5" /><nd ref="6" /><tag k="type" v="road_border" /></way>
  <relation id="20" visible="true" version="1">
    <member type="way" ref="11" role="left" /><member type="way" ref="10" role="right" />
    <tag k="subtype" v="road" /><tag k="type" v="lanelet" />
  </relation>
  <relation id="21" visible="true" version="1">
    <member type="way" ref="11" role="left" /><member type="way" ref="12" role="right" />
    <tag k="subtype" v="road" /><tag k="type" v="lanelet" />
  </relation>
</osm>
"""


@pytest.mark.parametrize("backend", ["xml", "lanelet2"])
def test_osm_orientation_as_lanelet2(tmp_path, backend):
    if backend == "lanelet2" and not lanelet2_available():
        pytest.skip("lanelet2 not installed")
    p = tmp_path / "test.osm"
    p.write_text(_TEST_OSM)
    lls, info = read_lanelet_osm(p, backend=backend)
    assert info["backend"] == backend and [ll.id for ll in lls] == [20, 21]
    a, b = lls
    assert a.left[0] == pytest.approx([1.0, 4.0], abs=1e-5) and a.left[-1] == pytest.approx(
        [101.0, 4.0], abs=1e-5
    )
    assert b.left[0] == pytest.approx([101.0, 4.0], abs=1e-5)  # reversed: drives toward -x
    assert b.right[0] == pytest.approx([101.0, 7.0], abs=1e-5)
    road = RoadMap(lls)
    fwd, rev = (road.directions[k] for k in (1, -1))
    if 20 not in fwd.lanelet_ids:  # directions are relative to the seed chain
        fwd, rev = rev, fwd
    assert list(fwd.lanelet_ids) == [20] and list(rev.lanelet_ids) == [21]
    # the INTERACTION test track 1 (y = 2.5, toward +x) and 2 (y = 5.5, toward -x)
    s, d = fwd.ref.to_frenet(50.0, 2.5)
    assert fwd.locate(np.atleast_1d(s), np.atleast_1d(d))[0][0] == 1 and d == pytest.approx(
        -1.5, abs=1e-5
    )
    s, d = rev.ref.to_frenet(50.0, 5.5)
    assert d == pytest.approx(-1.5, abs=1e-5) and s == pytest.approx(51.0, abs=1e-4)
    assert rev.locate(np.atleast_1d(s), np.atleast_1d(d))[0][0] == 1


def test_osm_local_xy_tags_and_errors(tmp_path):
    p = tmp_path / "local.osm"
    p.write_text(
        """<?xml version="1.0"?><osm version="0.6">
        <node id="1"><tag k="local_x" v="0"/><tag k="local_y" v="0"/></node>
        <node id="2"><tag k="local_x" v="50"/><tag k="local_y" v="0"/></node>
        <node id="3"><tag k="local_x" v="0"/><tag k="local_y" v="-3.5"/></node>
        <node id="4"><tag k="local_x" v="50"/><tag k="local_y" v="-3.5"/></node>
        <way id="10"><nd ref="1"/><nd ref="2"/></way><way id="11"><nd ref="3"/><nd ref="4"/></way>
        <relation id="5"><member type="way" ref="10" role="left"/><member type="way" ref="11" role="right"/>
        <tag k="type" v="lanelet"/></relation></osm>"""
    )
    (ll,), info = read_lanelet_osm(p)
    assert info["backend"] == "xml" and ll.right[-1] == pytest.approx([50.0, -3.5])
    bad = tmp_path / "bad.osm"
    bad.write_text(
        '<osm><relation id="5"><member type="way" ref="10" role="left"/><tag k="type" v="lanelet"/></relation></osm>'
    )
    with pytest.raises(D.DataError, match="lanelet relation 5 lacks a left or right way member"):
        read_lanelet_osm(bad)
    empty = tmp_path / "empty.osm"
    empty.write_text("<osm/>")
    with pytest.raises(D.DataError, match="holds no lanelets"):
        read_lanelet_osm(empty)


def test_orient_lanelet():
    L = np.array([[0.0, 0.0], [10.0, 0.0]])
    R = np.array([[10.0, -3.0], [0.0, -3.0]])  # right bound drawn backwards
    l2, r2 = orient_lanelet(L, R)
    assert np.allclose(l2, L) and np.allclose(r2, R[::-1])
    l3, r3 = orient_lanelet(L, np.array([[0.0, 3.0], [10.0, 3.0]]))  # left bound on the right
    assert np.allclose(l3, L[::-1]) and l3[0, 0] == 10.0


def test_road_map_lanes_split_at_different_places():
    from svo_infer.sim.curved import road_lanelets

    edge = curved_reference(300.0)
    l1 = road_lanelets(edge, [(1, float(a), float(a + 25)) for a in range(0, 300, 25)], first_id=1)
    l2 = road_lanelets(
        edge, [(2, float(a), min(a + 30.0, 300.0)) for a in range(0, 300, 30)], first_id=100
    )
    l3 = road_lanelets(edge, [(3, 0.0, 120.0)], first_id=200)  # a lane that ends
    road = RoadMap(l1 + l2 + l3)
    assert list(road.directions) == [1] and not road.ignored
    dr = road.directions[1]
    assert {dr.lane_of[i] for i in range(1, 13)} == {1}
    assert {dr.lane_of[i] for i in range(100, 110)} == {2} and dr.lane_of[200] == 3
    s = np.array([10.0, 150.0, 100.0, 130.0])
    d = np.array([-1.85, -5.55, -9.25, -9.25])
    s2, d2 = dr.ref.to_frenet(*edge.to_cartesian(s, d))  # the frame is the road's left edge
    assert np.abs(s2 - s).max() < 1e-6 and np.abs(d2 - d).max() < 1e-6
    lane, lanelet, margin = dr.locate(s2, d2, tol=1.0)
    assert list(lane[:3]) == [1, 2, 3] and lanelet[1] in range(100, 110)
    assert lane[3] == 0 and margin[3] < -1.0  # beyond the end of lane 3
    table = dr.lane_table()
    l3t = table[table["lane_id"] == 3]
    assert l3t["s_end"].max() == pytest.approx(120.0, abs=1e-6)
    # bounds are straight between nodes 2 m apart: chords 2 mm inside the arc at most
    assert np.allclose(l3t["d_centre"], -9.25, atol=3e-3) and np.allclose(
        l3t["width"], 3.7, atol=3e-3
    )


def test_fit_reference_two_directions_seed():
    """Half the traffic driving the other way: the heading-based first line uses headings
    modulo pi, so the pooled fit still follows the road."""
    edge = curved_reference(300.0)
    rng = np.random.default_rng(3)
    s = rng.uniform(0, 300, 4000)
    back = rng.random(4000) < 0.5
    d = np.where(back, 1.85, -1.85) + 0.05 * rng.normal(size=4000)
    x, y = edge.to_cartesian(s, d)
    h = edge.heading(s) + np.where(back, np.pi, 0.0)
    ref, info = fit_reference(x, y, heading=h)
    s2, d2 = ref.to_frenet(x, y)
    assert np.allclose(sorted(info["lane_centres_m"]), [-5.55, -1.85], atol=0.15)
    # half the traffic each way: the line may run either way along the road
    sign = np.sign(np.median(np.cos(ref.heading(s2) - edge.heading(s))))
    r = sign * d2 - d
    assert np.abs(r - np.median(r)).max() < 0.3
