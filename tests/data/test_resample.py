"""resample's anti-alias filter: applied where a table can alias, skipped where it is band limited."""

import math

import numpy as np
import pytest

from svo_infer import data as D
from svo_infer.data.resample import band_limited
from svo_infer.sim import MERGE_TARGET, merge

_COLS = ["x", "y", "vx", "vy", "ax", "ay"]
_SCHED = ((0.0, 3 * math.pi / 4), (4.0, math.pi / 8))


@pytest.fixture(scope="module")
def sim_pair():
    """The same simulated merge (receding horizon) output at 10 Hz and at the simulator's own 5 Hz."""
    ten, _ = merge(seed=11, target_alpha=_SCHED, commit=1, hz=10.0, duration=8.0)
    five, _ = merge(seed=11, target_alpha=_SCHED, commit=1, hz=5.0, duration=8.0)
    return ten, five


def test_simulator_table_thins_to_its_knots_exactly(sim_pair):
    ten, five = sim_pair
    r = D.resample(ten, hz=5)
    assert r.attrs["antialias"]["applied"] is False
    assert "simulator" in r.attrs["antialias"]["reason"]
    assert len(r) == len(five)
    # the 10 Hz frames are the exact motion between the 0.2 s knots: thinning returns the knots
    np.testing.assert_allclose(r[_COLS].to_numpy(), five[_COLS].to_numpy(), rtol=0, atol=1e-9)


def test_filtered_simulator_table_mixes_neighbouring_actions(sim_pair):
    """What the filter did to a simulator's table (before it was skipped there): the recovered
    actions of the target blend adjacent knots' actions."""
    ten, five = sim_pair
    r = D.resample(ten, hz=5, antialias=True)
    assert r.attrs["antialias"]["applied"] is True
    a = r[r.vehicle_id == MERGE_TARGET]["ax"].to_numpy()
    b = five[five.vehicle_id == MERGE_TARGET]["ax"].to_numpy()
    assert np.abs(a - b).max() > 0.05  # [m/s²] of the order of the action noise
    wa = D.windows(r, vehicle_id=MERGE_TARGET, stride=1)
    wb = D.windows(D.resample(ten, hz=5), vehicle_id=MERGE_TARGET, stride=1)
    wc = D.windows(five, vehicle_id=MERGE_TARGET, stride=1)
    np.testing.assert_allclose(wb.actions.numpy(), wc.actions.numpy(), atol=1e-8)
    assert float((wa.actions - wc.actions).abs().max()) > 0.05


def test_loader_tables_smoothed_beyond_the_new_nyquist_are_not_filtered_again(make_tracks, tmp_path):
    tr10 = make_tracks(10.0)
    ngsim = D.read_ngsim(D.write_ngsim(tr10, tmp_path / "rec.csv", fmt="csv"))
    assert ngsim.attrs["smooth_s"] == pytest.approx(2.1)
    r = D.resample(ngsim, hz=5)
    assert r.attrs["antialias"]["applied"] is False and "2.1 s" in r.attrs["antialias"]["reason"]
    thinned = ngsim[ngsim["frame"] % 2 == 0].reset_index(drop=True)
    np.testing.assert_allclose(r[_COLS].to_numpy(), thinned[_COLS].to_numpy())
    # a smoothing window shorter than 4 new samples (0.8 s at 5 Hz) does not band-limit enough
    assert band_limited({"smooth_s": 0.6}, 5.0) is None
    assert band_limited({"smooth_s": 1.0}, 5.0) is not None
    assert band_limited({"smooth_s": 1.0}, 2.0) is None  # 4 samples at 2 Hz = 2 s
    # a simulator's table thinned to a rate off its knots (0.2 s steps, 0.3 s samples) is filtered
    assert band_limited({"format": "sim", "sim_dt": 0.2}, 1 / 0.3) is None
    assert band_limited({"format": "sim", "sim_dt": 0.2}, 2.5) is not None  # every second knot


def test_unsmoothed_tables_are_still_filtered(make_tracks):
    tr25 = make_tracks(25.0)  # HighD-like: no loader smoothing recorded
    assert "smooth_s" not in tr25.attrs
    r = D.resample(tr25, hz=5)
    assert r.attrs["antialias"]["applied"] is True
    np.testing.assert_allclose(r[_COLS].to_numpy(), D.resample(tr25, hz=5, antialias=True)[_COLS].to_numpy())
    thinned = tr25[tr25["frame"] % 5 == 0].reset_index(drop=True)
    assert np.abs(r["vx"].to_numpy() - thinned["vx"].to_numpy()).max() > 0  # the filter did act
    with pytest.raises(ValueError, match="antialias"):
        D.resample(tr25, hz=5, antialias="yes")
