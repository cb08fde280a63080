"""Windows, clips and the grouped split on 5 Hz synthetic tracks."""

import warnings

import numpy as np
import pytest
import torch

from svo_infer import data as D
from svo_infer.data.dynamics import rollout


@pytest.fixture(scope="module")
def tr5(make_tracks):
    return D.resample(make_tracks(10.0, duration=16.0), 5)


def test_window_shapes_and_values(tr5, track_model):
    w = D.windows(tr5)
    n_per = 80 - 15 + 1
    assert len(w) == 5 * n_per
    assert w.states.shape == (len(w), 15, 4) and w.actions.shape == (len(w), 14, 2)
    assert w.neighbours.shape == (len(w), 8, 15, 4) and w.neighbour_mask.shape == (len(w), 8, 15)
    assert w.states.dtype == torch.float64 and w.dt == 0.2
    assert w.residual.max() < 0.01
    # actions reproduce the states
    pred = rollout(w.states[:, 0], w.actions)
    assert (pred[..., :2] - w.states[:, 1:, :2]).abs().max() < 0.05
    i = np.flatnonzero(w.vehicle_id == 1)[0]
    x = track_model.analytic(1, tr5[tr5.vehicle_id == 1]["t"].to_numpy()[:15])[0]
    assert np.abs(w.states[i, :, 0].numpy() - x).max() < 0.01
    assert w.end_frame[i] - w.start_frame[i] == 14 * 2  # original 10 Hz frame numbers
    # vehicle 2's neighbours include its leader 1, nearest first, with sizes
    j = np.flatnonzero(w.vehicle_id == 2)[0]
    assert w.neighbour_mask[j].any(-1).sum() >= 3
    assert (w.neighbour_size[j][w.neighbour_mask[j].any(-1)] > 0).all()
    d = [(w.neighbours[j, k, :, :2] - w.states[j, :, :2]).norm(dim=-1).mean() for k in range(3)]
    assert d[0] <= d[1] <= d[2]
    # desired speed: per recording 85th percentile
    assert torch.allclose(
        w.desired_speed, torch.tensor(float(np.percentile(tr5["speed"], 85)), dtype=torch.float64)
    )
    assert w.report["vehicles_too_short"] == 0


def test_window_options(tr5):
    w = D.windows(tr5, vehicle_id=[1, 3], stride=5, max_neighbours=2, desired_speed=30.0)
    assert set(w.vehicle_id) == {1, 3} and len(w) == 2 * 14
    assert w.neighbours.shape[1] == 2 and w.report["neighbours_truncated"] > 0
    assert (w.desired_speed == 30.0).all()
    import pandas as pd

    w2 = D.windows(tr5, vehicle_id=2, desired_speed=pd.Series({2: 27.0}))
    assert (w2.desired_speed == 27.0).all()


def test_short_vehicle_dropped_and_counted(make_tracks):
    tr = D.resample(make_tracks(10.0, short_vehicle=True), 5)
    with pytest.warns(UserWarning, match="1 vehicle"):
        w = D.windows(tr)
    assert w.report["vehicles_too_short"] == 1 and 9 not in set(w.vehicle_id)


def test_windows_need_5hz(make_tracks):
    with pytest.raises(D.DataError, match="resample"):
        D.windows(make_tracks(10.0))


def test_windows_do_not_span_gaps(tr5):
    gap = tr5[~((tr5.vehicle_id == 1) & tr5.frame.between(150, 160))].reset_index(drop=True)
    gap.attrs = tr5.attrs
    w = D.windows(gap, vehicle_id=1)
    assert all((e < 150) or (s > 160) for s, e in zip(w.start_frame, w.end_frame, strict=False))
    assert ((w.end_frame - w.start_frame) == 28).all()


def test_clip_shapes(tr5):
    c = D.clips(tr5)
    assert len(c) > 0
    assert c.target_history.shape[1:] == (15, 6) and c.target_future.shape[1:] == (25, 2)
    assert c.ego_history.shape[1:] == (15, 6) and c.ego_future.shape[1:] == (25, 2)
    assert c.neighbour_history.shape[2:] == (15, 6)
    assert (c.ego_id != c.target_id).all()
    # ego excluded from the neighbours; ego prefers the follower
    row = tr5[(tr5.vehicle_id == c.target_id[0]) & (tr5.t == c.t0[0])].iloc[0]
    if row.following_id:
        assert c.ego_id[0] == row.following_id
    np.testing.assert_allclose(c.t0 - c.start_frame / 10.0, 14 * 0.2)
    assert c.report["clips_without_ego"] >= 0


def test_split_grouped(tr5):
    w = D.windows(tr5)
    parts = D.split(w, seed=3)
    assert sum(len(p) for p in parts) == len(w)
    sets = [set(zip(p.recording, p.vehicle_id, strict=False)) for p in parts]
    assert not (sets[0] & sets[1] or sets[0] & sets[2] or sets[1] & sets[2])
    share = 1 / 5  # one vehicle's share of the windows
    for p, r in zip(parts, (0.7, 0.1, 0.2), strict=False):
        assert abs(len(p) / len(w) - r) <= share + 1e-9
    again = D.split(w, seed=3)
    assert all((a.vehicle_id == b.vehicle_id).all() for a, b in zip(parts, again, strict=False))
    c = D.clips(tr5)
    cp = D.split(c)
    s = [set(p.target_id) for p in cp]
    assert not (s[0] & s[1] or s[0] & s[2] or s[1] & s[2])


def test_split_many_vehicles_ratios(make_tracks):
    import pandas as pd

    frames = []
    for rec in range(4):
        t = make_tracks(10.0, duration=8.0, recording=f"r{rec}")
        frames.append(t)
    tr = pd.concat(frames, ignore_index=True)
    tr.attrs = frames[0].attrs
    w = D.windows(D.resample(tr, 5), stride=2)
    parts = D.split(w)
    share = 1 / 20
    for p, r in zip(parts, (0.7, 0.1, 0.2), strict=False):
        assert abs(len(p) / len(w) - r) <= share + 1e-9
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        D.split(w, ratios=(1, 0, 0))


# ---------------------------------------------------------------------- .npz round trip
def _assert_same_container(a, b):
    from dataclasses import fields

    assert type(a) is type(b)
    for f in fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, torch.Tensor):
            assert isinstance(y, torch.Tensor) and x.dtype == y.dtype, f.name
            assert torch.equal(x, y), f.name
        elif isinstance(x, np.ndarray):
            assert isinstance(y, np.ndarray) and x.dtype == y.dtype, f.name
            np.testing.assert_array_equal(x, y, err_msg=f.name)
        else:
            assert type(x) is type(y) and x == y, f.name


@pytest.mark.parametrize("kind", ["windows", "clips"])
@pytest.mark.parametrize("compress", [False, True])
def test_container_npz_round_trip(tr5, tmp_path, kind, compress):
    c = D.windows(tr5, stride=7) if kind == "windows" else D.clips(tr5, stride=9)
    c.report["note"] = "kept"  # any JSON-able report survives
    c.dt = 0.2
    path = tmp_path / "c.npz"
    c.save(path, compress=compress)
    back = type(c).load(path)
    _assert_same_container(c, back)  # every field, dtype, dt and report
    _assert_same_container(c[3:5], back[3:5])
    # the file is plain arrays: readable without pickles, strings as unicode
    with np.load(path, allow_pickle=False) as z:
        assert z["recording"].dtype.kind == "U"


def test_container_npz_keeps_object_strings_and_refuses_other_files(tr5, tmp_path):
    w = D.windows(tr5, stride=11)
    w.recording = w.recording.astype(object)
    w.save(tmp_path / "w.npz")
    back = D.Windows.load(tmp_path / "w.npz")
    assert back.recording.dtype == object and list(back.recording) == list(w.recording)
    with pytest.raises(ValueError, match="holds Windows, expected Clips"):
        D.Clips.load(tmp_path / "w.npz")
    np.savez(tmp_path / "plain.npz", states=np.zeros(3))
    with pytest.raises(ValueError, match="plain.npz: not a Windows .npz file"):
        D.Windows.load(tmp_path / "plain.npz")
    w.recording = np.array([object()] * len(w), dtype=object)
    with pytest.raises(TypeError, match="non-string objects"):
        w.save(tmp_path / "bad.npz")


def test_initial_accel_is_the_action_before_the_window_not_its_own():
    """The jerk term's previous acceleration: in a simulator's table ``ax`` at frame k is the
    action applied from k on — the window's own first action — so it must not be read as the
    one before. Every window with a frame before it in its segment gets (v_k − v_{k−1})/dt,
    which for the simulator's double integrator is the previous window's first action; a
    segment's first window keeps the recorded value and is counted; a gap starts a segment."""
    from svo_infer.sim import highway

    tracks, _ = highway(n_lanes=2, length_s=10.0, n_vehicles=6, n_controlled=2, seed=3, hz=5.0)
    vid = int(tracks.attrs["controlled"][0])
    w = D.windows(tracks, vehicle_id=vid)
    assert w.report["initial_accel_recorded"] == 1
    own = tracks[tracks.vehicle_id == vid].set_index("frame")
    np.testing.assert_allclose(w.initial_accel[0].numpy(), own.loc[w.start_frame[0], ["ax", "ay"]].to_numpy())
    torch.testing.assert_close(w.initial_accel[1:, 0], w.actions[:-1, 0, 0], rtol=0, atol=1e-9)
    assert float((w.initial_accel[1:, 0] - w.actions[1:, 0, 0]).abs().max()) > 0.05  # not its own action
    gap = tracks[~((tracks.vehicle_id == vid) & (tracks.frame == 20))].reset_index(drop=True)
    gap.attrs = tracks.attrs
    wg = D.windows(gap, vehicle_id=vid)
    assert wg.report["initial_accel_recorded"] == 2  # the track's start and the frame after the gap
