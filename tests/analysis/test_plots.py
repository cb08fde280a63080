"""svo_infer.analysis.plots on small synthetic inputs (headless; figures are Agg-rendered)."""

from __future__ import annotations

import math

import arviz as az
import numpy as np
import pandas as pd
import pytest
from matplotlib.axes._secondary_axes import SecondaryAxis
from matplotlib.collections import PolyCollection
from matplotlib.figure import Figure

from svo_infer.analysis import plots

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"

# ArviZ 0.23 calls a matplotlib API deprecated in 3.11; not ours to fix
pytestmark = pytest.mark.filterwarnings("ignore::matplotlib.MatplotlibDeprecationWarning")


def _png_ok(path):
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC and len(data) > 2000


@pytest.fixture(scope="module")
def tracks():
    """Two vehicles merging over ~10 s at 5 Hz plus two neighbours, in 3 lanes."""
    rows = []
    t = np.arange(0, 10.01, 0.2)
    for vid, x0, v0, y0, y1 in [(45, 0.0, 9.0, 3.6, 3.6), (46, -8.0, 10.0, 7.2, 3.6),
                               (47, 20.0, 9.5, 0.0, 0.0), (48, -30.0, 11.0, 7.2, 7.2)]:
        speed = v0 + 0.6 * np.sin(t / 3 + vid)
        x = x0 + np.cumsum(speed) * 0.2
        y = y0 + (y1 - y0) / (1 + np.exp(-(t - 5)))
        lane = np.where(y > 5.4, 3, np.where(y > 1.8, 2, 1))
        for i in range(len(t)):
            rows.append(dict(vehicle_id=vid, frame=i, t=t[i], x=x[i], y=y[i], speed=speed[i],
                             lane_id=lane[i]))
    return pd.DataFrame(rows)


@pytest.fixture(scope="module")
def table():
    rows = []
    for vid, base in [(45, 0.2), (46, 0.8)]:
        for k, t_end in enumerate(np.arange(3.0, 10.01, 0.2)):
            mean = base + 0.8 * math.tanh((t_end - 6) / 1.5)
            sd = 0.3 / math.sqrt(1 + k / 5)
            rows.append(dict(vehicle_id=vid, t_end=t_end, mean=mean, sd=sd,
                             hdi_low=mean - 1.64 * sd, hdi_high=mean + 1.64 * sd))
    return pd.DataFrame(rows)


@pytest.fixture(scope="module")
def truth(table):
    t = np.arange(0, 10.01, 0.2)
    return pd.concat([
        pd.DataFrame(dict(vehicle_id=vid, t=t, alpha=np.where(t < 6, base, base + 0.8)))
        for vid, base in [(45, 0.0), (46, 0.8)]
    ])


def _secondary(ax):
    return [c for c in ax.child_axes if isinstance(c, SecondaryAxis)]


def test_svo_trace_band_degrees_axis_references(table, truth, tmp_path):
    p = tmp_path / "trace.png"
    fig = plots.plot_svo_trace(table, truth=truth, path=p)
    assert isinstance(fig, Figure)
    _png_ok(p)
    ax = fig.axes[0]
    bands = [c for c in ax.collections if isinstance(c, PolyCollection)]
    assert len(bands) == 2  # one credible band per vehicle
    sec = _secondary(ax)
    assert len(sec) == 1 and "deg" in sec[0].get_ylabel()
    # degrees are the radians × 180/π
    assert sec[0]._functions[0](np.array([math.pi / 2]))[0] == pytest.approx(90.0)
    refs = sorted(round(line.get_ydata()[0], 6) for line in ax.lines
                  if line.get_linestyle() == ":")
    assert refs == [0.0, round(math.pi / 4, 6), round(math.pi / 2, 6)]
    texts = " ".join(t.get_text() for t in ax.texts)
    for word in ("individualistic", "prosocial", "altruistic"):
        assert word in texts
    dashed = [line for line in ax.lines if line.get_linestyle() == "--"]
    assert len(dashed) == 2  # truth per vehicle
    # truth in the same colour as the vehicle's mean line
    means = [line for line in ax.lines if line.get_label() == "vehicle 45"]
    truths = [line for line in ax.lines if line.get_label() == "vehicle 45 truth"]
    assert means[0].get_color() == truths[0].get_color()


def test_svo_trace_subset_custom_hdi_and_existing_ax(table):
    t2 = table.rename(columns={"hdi_low": "lo90", "hdi_high": "hi90"})
    fig = Figure()
    ax = fig.add_subplot()
    out = plots.plot_svo_trace(t2, vehicles=[46], ax=ax, hdi_cols=("lo90", "hi90"))
    assert out is fig
    assert len([c for c in ax.collections if isinstance(c, PolyCollection)]) == 1


def test_svo_trace_sign_not_identified(table, tmp_path):
    """Rows flagged sign_unidentified get the folded |α| band and its mirror, hatched, with one
    legend entry; unflagged tables draw exactly as before."""
    t2 = table.copy()
    t2["sign_unidentified"] = (t2["t_end"] > 5.0) & (t2["t_end"] < 8.0)
    t2["abs_hdi_low"], t2["abs_hdi_high"] = 0.1, 1.2
    p = tmp_path / "sign.png"
    fig = plots.plot_svo_trace(t2, path=p)
    _png_ok(p)
    ax = fig.axes[0]
    hatched = [c for c in ax.collections if isinstance(c, PolyCollection) and c.get_hatch()]
    assert len(hatched) == 4  # |α| band and its mirror, per vehicle
    paths = hatched[0].get_paths()
    xs = np.concatenate([pp.vertices[:, 0] for pp in paths])
    assert xs.min() >= 5.0 - 1e-9 and xs.max() <= 8.0 + 1e-9  # only the flagged stretch
    ys = np.concatenate([pp.vertices[:, 1] for pp in hatched[1].get_paths()])
    assert ys.min() == pytest.approx(-1.2) and ys.max() == pytest.approx(-0.1)
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert labels.count("sign not identified") == 1
    t2["sign_unidentified"] = False
    ax0 = plots.plot_svo_trace(t2).axes[0]
    assert not [c for c in ax0.collections if isinstance(c, PolyCollection) and c.get_hatch()]


def test_speed_profiles(tracks, tmp_path):
    p = tmp_path / "speed.png"
    fig = plots.plot_speed_profiles(tracks, [45, 46], path=p, t_range=(2.0, 8.0))
    _png_ok(p)
    ax = fig.axes[0]
    assert len(ax.lines) == 2
    assert ax.get_xlim() == (2.0, 8.0)
    assert all(line.get_xdata().min() >= 2.0 for line in ax.lines)
    assert "m/s" in ax.get_ylabel()


def test_road_snapshot(tracks, tmp_path):
    p = tmp_path / "road.png"
    fig = plots.plot_road_snapshot(tracks, [45, 46], path=p)
    _png_ok(p)
    ax = fig.axes[0]
    labels = [line.get_label() for line in ax.lines]
    assert "vehicle 45" in labels and "vehicle 46" in labels
    faint = [line for line in ax.lines if line.get_color() == "0.6"]
    assert len(faint) >= 1  # neighbours in range drawn faint


def test_case_study_three_panels_shared_time(table, tracks, truth, tmp_path):
    p = tmp_path / "case.png"
    fig = plots.plot_case_study(table, tracks, [45, 46], truth=truth, path=p,
                                title="simulated merge")
    _png_ok(p)
    main = [a for a in fig.axes if not isinstance(a, SecondaryAxis)]
    assert len(main) == 3
    road, svo, speed = main
    assert svo.get_shared_x_axes().joined(svo, speed)
    assert len(_secondary(svo)) == 1
    assert any(isinstance(c, PolyCollection) for c in svo.collections)
    assert fig.get_suptitle() == "simulated merge"


def _idata(n_windows=6):
    rng = np.random.default_rng(0)
    draws = rng.normal(0.5, 0.2, size=(4, 50, n_windows))
    return az.from_dict(posterior={"alpha": draws}, dims={"alpha": ["window"]},
                        coords={"window": np.arange(n_windows)})


def test_plot_posterior_limits_windows(tmp_path):
    p = tmp_path / "post.png"
    fig = plots.plot_posterior(_idata(6), path=p)
    _png_ok(p)
    assert len(fig.axes) == 8  # 4 windows × (density, trace)
    fig2 = plots.plot_posterior(np.random.default_rng(1).normal(size=(2, 30, 2)))
    assert len(fig2.axes) == 4


@pytest.mark.parametrize("drop", ["vehicle_id", "t_end", "mean", "hdi_low", "hdi_high"])
def test_svo_trace_missing_column(table, drop):
    with pytest.raises(ValueError, match=repr(drop)):
        plots.plot_svo_trace(table.drop(columns=[drop]))


@pytest.mark.parametrize("drop", ["t", "speed"])
def test_speed_missing_column(tracks, drop):
    with pytest.raises(ValueError, match=repr(drop)):
        plots.plot_speed_profiles(tracks.drop(columns=[drop]), [45])


@pytest.mark.parametrize("drop", ["x", "y"])
def test_road_and_case_missing_column(table, tracks, drop):
    with pytest.raises(ValueError, match=repr(drop)):
        plots.plot_road_snapshot(tracks.drop(columns=[drop]), [45])
    with pytest.raises(ValueError, match=repr(drop)):
        plots.plot_case_study(table, tracks.drop(columns=[drop]), [45])


def test_bad_inputs_other(table, truth):
    with pytest.raises(ValueError, match="'alpha'"):
        plots.plot_svo_trace(table, truth=truth.drop(columns=["alpha"]))
    with pytest.raises(ValueError, match="vehicle id"):
        plots.plot_svo_trace(table, vehicles=[999])
    with pytest.raises(ValueError, match="'beta'"):
        plots.plot_posterior(_idata(2), var_name="beta")
    with pytest.raises(ValueError, match="shape"):
        plots.plot_posterior(np.zeros((3, 4)))
