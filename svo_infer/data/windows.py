"""Builders of the two units of work from a 5 Hz canonical table: SVO-estimation
:class:`~svo_infer.data.containers.Windows` and prediction
:class:`~svo_infer.data.containers.Clips`, and a grouped :func:`split`."""

from __future__ import annotations

import warnings

import numpy as np
import pandas as pd
import torch

from svo_infer.data.containers import Clips, Windows
from svo_infer.data.dynamics import recover_actions
from svo_infer.data.resample import segment_ids
from svo_infer.data.schema import NEIGHBOUR_COLUMNS, DataError

__all__ = ["windows", "clips", "split"]

_STATE = ["x", "y", "vx", "vy"]
_STATE6 = ["x", "y", "vx", "vy", "ax", "ay"]


def _check_rate(tracks, hz=5.0):
    fr = tracks.attrs.get("frame_rate")
    if fr is None or abs(float(fr) - hz) > 1e-9:
        raise DataError(
            f"{tracks.attrs.get('source', '<table>')}: windows and clips need {hz:g} Hz tracks "
            f"(dt = {1 / hz:g} s); found frame_rate = {fr}. Call "
            f"svo_infer.data.resample(tracks, hz={hz:g}) first."
        )


class _Index:
    """Row lookup by (recording, vehicle_id, sample k) on a sorted canonical table."""

    def __init__(self, tracks):
        self.df = tracks.reset_index(drop=True)
        fr = float(tracks.attrs["frame_rate"])
        self.k = np.rint(self.df["t"].to_numpy() * fr).astype(np.int64)
        self.rec_codes, self.rec_names = pd.factorize(self.df["recording"])
        self.veh = self.df["vehicle_id"].to_numpy(np.int64)
        self.kmin = int(self.k.min()) if len(self.k) else 0
        span = int(self.k.max() - self.kmin + 1) if len(self.k) else 1
        self.vspan = int(self.veh.max() + 1) if len(self.veh) else 1
        self.span = span
        self.key = (self.rec_codes.astype(np.int64) * self.vspan + self.veh) * span + (
            self.k - self.kmin
        )
        order = np.argsort(self.key, kind="stable")
        self.order = order
        self.sorted_key = self.key[order]
        self.seg = segment_ids(self.df, fr)

    def lookup(self, rec_code, veh, k):
        """Row indices (-1 where absent) for broadcastable arrays rec_code, veh, k."""
        veh = np.asarray(veh, np.int64)
        kk = np.asarray(k, np.int64) - self.kmin
        valid = (veh > 0) & (veh < self.vspan) & (kk >= 0) & (kk < self.span)
        q = (
            np.asarray(rec_code, np.int64) * self.vspan + np.where(valid, veh, 0)
        ) * self.span + np.where(valid, kk, 0)
        pos = np.searchsorted(self.sorted_key, q)
        pos = np.clip(pos, 0, len(self.sorted_key) - 1)
        found = valid & (self.sorted_key[pos] == q)
        return np.where(found, self.order[pos], -1)

    def runs(self, rows, length, stride):
        """Start positions (into ``rows``) of windows of ``length`` consecutive samples, with
        ``stride`` counted from each segment's start."""
        seg = self.seg[rows]
        n = len(rows)
        if n < length:
            return np.zeros(0, np.int64), 0
        starts = np.flatnonzero(np.r_[True, seg[1:] != seg[:-1]])
        lens = np.diff(np.r_[starts, n])
        s0 = np.repeat(starts, lens)
        m = np.repeat(lens, lens)
        i = np.arange(n) - s0
        ok = (i + length <= m) & (i % stride == 0)
        return np.flatnonzero(ok), int(lens.max())


def _unique_rows(ids):
    """(W, M) int ids -> (W, C) unique nonzero ids per row, 0-padded, C = max count."""
    s = np.sort(ids, axis=1)
    dup = np.zeros_like(s, dtype=bool)
    dup[:, 1:] = s[:, 1:] == s[:, :-1]
    s = np.where(dup | (s == 0), 0, s)
    s = -np.sort(-s, axis=1)  # nonzero first (ids are positive)
    c = int((s != 0).sum(1).max()) if s.size else 0
    return s[:, : max(c, 0)]


def _neighbour_block(ix, rec_code, idx, exclude, K, feats, report, tag):
    """Neighbours over the frames of each item.

    idx : (W, H) rows of the vehicle at the item frames; exclude : (W,) id to leave out or None.
    Returns states (W, K, H, F), mask (W, K, H), size (W, K, 2).
    """
    W, H = idx.shape
    cols = ix.df[NEIGHBOUR_COLUMNS].to_numpy(np.int64)
    cand = _unique_rows(cols[idx].reshape(W, -1)) if W else np.zeros((0, 0), np.int64)
    if exclude is not None and cand.size:
        cand = np.where(cand == exclude[:, None], 0, cand)
    C = cand.shape[1]
    F = len(feats)
    out = np.zeros((W, K, H, F))
    mask = np.zeros((W, K, H), bool)
    size = np.zeros((W, K, 2))
    if C == 0 or W == 0:
        return out, mask, size
    k = ix.k[idx]  # (W, H)
    rows = ix.lookup(rec_code, cand[:, :, None], k[:, None, :])  # (W, C, H)
    present = rows >= 0
    xy = ix.df[["x", "y"]].to_numpy()
    ego_xy = xy[idx]  # (W, H, 2)
    nb_xy = xy[np.where(present, rows, 0)]  # (W, C, H, 2)
    d = np.linalg.norm(nb_xy - ego_xy[:, None], axis=-1)
    cnt = present.sum(-1)
    mean_d = np.where(cnt > 0, (d * present).sum(-1) / np.maximum(cnt, 1), np.inf)
    order = np.argsort(mean_d, axis=1, kind="stable")
    n_valid = np.isfinite(mean_d).sum(1)
    trunc = n_valid > K
    report[f"{tag}_truncated"] = report.get(f"{tag}_truncated", 0) + int(trunc.sum())
    report[f"{tag}_dropped"] = report.get(f"{tag}_dropped", 0) + int(
        np.maximum(n_valid - K, 0).sum()
    )
    take = order[:, :K]
    kk = take.shape[1]
    sel_rows = np.take_along_axis(rows, take[:, :, None], axis=1)  # (W, kk, H)
    sel_ok = sel_rows >= 0
    vals = ix.df[feats].to_numpy()[np.where(sel_ok, sel_rows, 0)]
    out[:, :kk] = np.where(sel_ok[..., None], vals, 0.0)
    mask[:, :kk] = sel_ok
    lw = ix.df[["length", "width"]].to_numpy()[np.where(sel_ok, sel_rows, 0)]  # (W, kk, H, 2)
    c = sel_ok.sum(-1, keepdims=True)
    size[:, :kk] = np.where(c > 0, (lw * sel_ok[..., None]).sum(2) / np.maximum(c, 1), 0.0)
    return out, mask, size


def _select(ix, vehicle_id, need):
    """[(rec_code, veh, rows)] per requested (or every) vehicle; checks ids and lengths."""
    df = ix.df
    groups = df.groupby([ix.rec_codes, ix.veh], sort=True).indices
    src = df.attrs.get("source", "<table>")
    if vehicle_id is None:
        return [(rc, v, rows, False) for (rc, v), rows in groups.items()]
    req = _requested(vehicle_id)
    have = np.unique(ix.veh)
    names = [str(r) for r in ix.rec_names]
    out = []
    for v in req:
        if isinstance(v, tuple):  # (recording, id)
            r, vid = v
            hits = [
                (rc, vv, rows, True)
                for (rc, vv), rows in groups.items()
                if vv == vid and names[rc] == r
            ]
            if not hits:
                where = [names[rc] for (rc, vv) in groups if vv == vid]
                raise DataError(
                    f"{src}: unknown vehicle ({r!r}, {vid})"
                    + (
                        f"; vehicle {vid} exists in recording(s) {', '.join(where)}"
                        if where
                        else f"; recordings: {', '.join(names)}"
                    )
                )
            out.extend(hits)
            continue
        hits = [(rc, vv, rows, True) for (rc, vv), rows in groups.items() if vv == int(v)]
        if not hits:
            few = ", ".join(map(str, have[:10])) + (" ..." if len(have) > 10 else "")
            raise DataError(
                f"{src}: unknown vehicle id {v}; valid ids include {few} ({len(have)} vehicles)"
            )
        if len(hits) > 1:
            recs = [names[h[0]] for h in hits]
            raise DataError(
                f"{src}: vehicle {int(v)} exists in recordings {', '.join(recs)}: pass "
                f"(recording, id), e.g. vehicle_id=[({recs[0]!r}, {int(v)})]"
            )
        out.extend(hits)
    return out


def _requested(vehicle_id):
    """Requested vehicles as ints (an id) or (recording, id) tuples."""

    def key(v):
        if isinstance(v, (tuple, list)) and len(v) == 2 and isinstance(v[0], str):
            return (str(v[0]), int(v[1]))
        return int(v)

    if isinstance(vehicle_id, tuple) and len(vehicle_id) == 2 and isinstance(vehicle_id[0], str):
        return [key(vehicle_id)]
    if np.isscalar(vehicle_id):
        return [key(vehicle_id)]
    return [key(v) for v in vehicle_id]


def _constant_velocity(nb: np.ndarray, mask: np.ndarray, dt: float):
    """Neighbour blocks (N, K, T+1, 4), masks (N, K, T+1) as predicted at frame 0 with constant
    velocity; returns them and the number of (window, slot) pairs present later but not at frame 0."""
    nb = np.array(nb, dtype=np.float64, copy=True)
    mask = np.asarray(mask, dtype=bool)
    first = mask[:, :, 0]
    unseen = int((mask.any(-1) & ~first).sum())
    t = dt * np.arange(nb.shape[2])
    s0 = nb[:, :, 0]  # (N, K, 4)
    nb[..., 0] = s0[..., 0:1] + s0[..., 2:3] * t
    nb[..., 1] = s0[..., 1:2] + s0[..., 3:4] * t
    nb[..., 2] = s0[..., 2:3]
    nb[..., 3] = s0[..., 3:4]
    keep = np.repeat(first[:, :, None], nb.shape[2], axis=2)
    nb = np.where(keep[..., None], nb, 0.0)
    return nb, keep, unseen


def _desired(tracks, ix, desired_speed, rec_codes, vehs, report=None):
    if isinstance(desired_speed, str):
        if desired_speed != "free-flow":
            raise ValueError(
                f"windows: desired_speed must be None, 'free-flow', a number or a Series, got {desired_speed!r}"
            )
        from svo_infer.data.freeflow import free_flow_speed

        ff = free_flow_speed(tracks)
        keys = pd.MultiIndex.from_arrays([np.asarray(ix.rec_names[rec_codes]).astype(str), vehs])
        got = ff.reindex(keys)
        if report is not None:
            report["desired_speed_fallback_windows"] = int((got["source"] != "own").sum())
        return np.array(got["desired_speed"].to_numpy(np.float64))
    if isinstance(desired_speed, pd.Series) and desired_speed.index.nlevels == 2:
        keys = pd.MultiIndex.from_arrays([np.asarray(ix.rec_names[rec_codes]).astype(str), vehs])
        vals = desired_speed.reindex(keys)
        if vals.isna().any():
            i = np.flatnonzero(vals.isna().to_numpy())[0]
            raise DataError(f"windows: desired_speed has no value for vehicle {keys[i]}")
        return np.array(vals.to_numpy(np.float64))
    if desired_speed is None:
        p85 = tracks.groupby(ix.rec_codes)["speed"].quantile(0.85)
        return np.array(p85.reindex(rec_codes).to_numpy(np.float64))
    if isinstance(desired_speed, pd.Series):
        vals = desired_speed.reindex(vehs)
        if vals.isna().any():
            missing = vehs[np.flatnonzero(vals.isna().to_numpy())[0]]
            raise DataError(f"windows: desired_speed has no value for vehicle {missing}")
        return np.array(vals.to_numpy(np.float64))
    return np.full(len(vehs), float(desired_speed))


def windows(
    tracks: pd.DataFrame,
    vehicle_id=None,
    length: int = 15,
    stride: int = 1,
    max_neighbours: int = 8,
    desired_speed=None,
    neighbour_motion: str = "observed",
) -> Windows:
    """SVO-estimation windows of ``length`` consecutive 5 Hz frames (dt = 0.2 s).

    Parameters
    ----------
    tracks : canonical table at 5 Hz (:func:`svo_infer.data.resample` first).
    vehicle_id : None (every vehicle), an id, a ``(recording, id)`` tuple, or a list of
        either. A bare id present in several recordings (INTERACTION restarts ids in every
        file) raises :class:`DataError` naming them: pass ``(recording, id)``. An unknown id,
        or a requested vehicle without ``length`` consecutive frames, raises
        :class:`DataError`. Unrequested vehicles that are too short are dropped, counted in
        ``report["vehicles_too_short"]`` and named in a warning.
    length, stride : frames per window and the step between window starts (within each
        contiguous segment; windows never span a gap).
    max_neighbours : K; neighbours are the union of the vehicle's neighbour ids over the
        window's frames, ordered by mean centre distance; beyond K they are dropped and counted
        (``report["neighbours_truncated"]`` windows, ``report["neighbours_dropped"]``).
    desired_speed : None — per recording, the 85th percentile of ``speed`` over all rows (a
        free-flow-speed proxy, as in traffic engineering's "85th-percentile speed"); a float
        for every window; a pandas Series indexed by vehicle_id or by (recording,
        vehicle_id); or ``"free-flow"`` — per driver, the 85th percentile of its own speed
        over its free frames (no leader, or time headway above 4 s), falling back to the
        recording's (:func:`svo_infer.data.freeflow.free_flow_speed`; windows of drivers
        with a fallback are counted in ``report["desired_speed_fallback_windows"]``).
    neighbour_motion : ``"observed"`` (default) — the neighbours move as recorded over the
        window (the driver foresees them); ``"constant-velocity"`` — as the driver could predict
        them at the window's first frame: each neighbour present then keeps its first-frame
        velocity (x, y advance by vx·t, vy·t), and neighbours that appear later in the window
        are not in it (counted in ``report["neighbours_unseen_at_start"]``). A receding-horizon
        driver plans with predictions, not with the future.

    ``states`` are ``x, y, vx, vy``; ``actions, residual =
    svo_infer.data.dynamics.recover_actions(states)``; ``initial_accel`` is the acceleration
    over the frame interval before the first frame (:func:`_accel_before`; the recorded ``ax,
    ay`` at the first frame where there is no frame before, counted in
    ``report["initial_accel_recorded"]``); ``ego_size`` the mean length/width over the window.
    """
    _check_rate(tracks)
    if length < 2:
        raise ValueError(f"windows: length must be >= 2, got {length}")
    ix = _Index(tracks)
    report: dict = {"vehicles_too_short": 0, "neighbours_truncated": 0, "neighbours_dropped": 0}
    src = tracks.attrs.get("source", "<table>")
    all_idx, rec_of, too_short = [], [], []
    for rc, v, rows, requested in _select(ix, vehicle_id, length):
        starts, longest = ix.runs(rows, length, stride)
        if len(starts) == 0:
            if requested:
                raise DataError(
                    f"{src}: vehicle {v} in recording {ix.rec_names[rc]!r} has at most {longest or len(rows)} "
                    f"consecutive frames at 5 Hz; a window needs {length}"
                )
            too_short.append(v)
            continue
        all_idx.append(rows[starts[:, None] + np.arange(length)])
        rec_of.append(np.full(len(starts), rc))
    report["vehicles_too_short"] = len(too_short)
    if too_short:
        warnings.warn(
            f"windows: {len(too_short)} vehicle(s) shorter than one window of {length} frames were dropped "
            f"(e.g. {', '.join(map(str, too_short[:5]))}); see Windows.report",
            stacklevel=2,
        )
    if not all_idx:
        raise DataError(f"{src}: no vehicle has {length} consecutive frames at 5 Hz")
    idx = np.concatenate(all_idx)
    rc = np.concatenate(rec_of)
    df = ix.df
    states = torch.as_tensor(df[_STATE].to_numpy(np.float64)[idx])
    actions, residual = recover_actions(states, dt=0.2)
    nb, mask, nsize = _neighbour_block(
        ix, rc[:, None, None], idx, None, max_neighbours, _STATE, report, "neighbours"
    )
    if neighbour_motion == "constant-velocity":
        nb, mask, unseen = _constant_velocity(nb, mask, 0.2)
        report["neighbours_unseen_at_start"] = unseen
    elif neighbour_motion != "observed":
        raise ValueError(f"windows: neighbour_motion must be 'observed' or 'constant-velocity', got "
                         f"{neighbour_motion!r}")
    vehs = ix.veh[idx[:, 0]]
    ego_size = df[["length", "width"]].to_numpy(np.float64)[idx].mean(1)
    ds = _desired(df, ix, desired_speed, rc, vehs, report)
    initial_accel = _accel_before(ix, rc, idx, report)
    return Windows(
        states=states,
        actions=actions,
        initial_accel=torch.as_tensor(initial_accel),
        neighbours=torch.as_tensor(nb),
        neighbour_mask=torch.as_tensor(mask),
        neighbour_size=torch.as_tensor(nsize),
        ego_size=torch.as_tensor(ego_size),
        desired_speed=torch.as_tensor(ds),
        residual=residual,
        recording=np.asarray(ix.rec_names[rc]).astype(str),
        vehicle_id=vehs,
        start_frame=df["frame"].to_numpy()[idx[:, 0]],
        end_frame=df["frame"].to_numpy()[idx[:, -1]],
        t_end=df["t"].to_numpy()[idx[:, -1]],
        dt=0.2,
        report=report,
    )


def _accel_before(ix, rc, idx, report) -> np.ndarray:
    """(W, 2) the acceleration applied over the frame interval before each window's first frame
    [m/s²] (the jerk term's previous action): ``(v_k − v_{k−1}) / dt`` from the vehicle's
    states at the frame before the window and its first, the double integrator's action over
    that interval. Not the recorded ``ax, ay`` at the first frame: in a simulator's tables that
    is the action applied from that frame on — the window's own first action — and in recorded
    data a centred derivative that half holds it, so the scored action would leak into its own
    prediction. Where the frame before is not in the same contiguous segment (a track's first
    window), the recorded ``ax, ay`` at the first frame; counted in
    ``report["initial_accel_recorded"]``."""
    df = ix.df
    first = idx[:, 0]
    prev = ix.lookup(rc, ix.veh[first], ix.k[first] - 1)
    ok = prev >= 0
    ok[ok] = ix.seg[prev[ok]] == ix.seg[first[ok]]
    v = df[["vx", "vy"]].to_numpy(np.float64)
    out = df[["ax", "ay"]].to_numpy(np.float64)[first]
    out[ok] = (v[first[ok]] - v[prev[ok]]) / 0.2
    report["initial_accel_recorded"] = int((~ok).sum())
    return out


def clips(
    tracks: pd.DataFrame,
    history: int = 15,
    future: int = 25,
    stride: int = 5,
    max_neighbours: int = 8,
) -> Clips:
    """Prediction clips of ``history + future`` consecutive 5 Hz frames (default 3 s + 5 s).

    For each target vehicle and clip start (every ``stride`` frames within a contiguous
    segment) the ego is chosen among the target's neighbour ids at the last history frame
    (the prediction origin ``t0``): ``following_id`` first, then ``preceding_id``, then the
    others by distance at ``t0``; the first one present at every frame of the clip is the
    ego. Clips with no such vehicle are counted in ``report["clips_without_ego"]``; vehicles
    too short for one clip in ``report["vehicles_too_short"]``. ``neighbour_history``: the
    target's other neighbours (union over the history frames, the ego excluded), by mean
    distance, at most K (truncations counted).
    """
    _check_rate(tracks)
    L = history + future
    ix = _Index(tracks)
    df = ix.df
    report: dict = {
        "vehicles_too_short": 0,
        "clips_without_ego": 0,
        "neighbours_truncated": 0,
        "neighbours_dropped": 0,
    }
    all_idx, rec_of = [], []
    for rc, _v, rows, _ in _select(ix, None, L):
        starts, _ = ix.runs(rows, L, stride)
        if len(starts) == 0:
            report["vehicles_too_short"] += 1
            continue
        all_idx.append(rows[starts[:, None] + np.arange(L)])
        rec_of.append(np.full(len(starts), rc))
    if not all_idx:
        raise DataError(
            f"{tracks.attrs.get('source', '<table>')}: no vehicle has {L} consecutive frames at 5 Hz"
        )
    idx = np.concatenate(all_idx)
    rc = np.concatenate(rec_of)
    W = len(idx)
    o = idx[:, history - 1]  # origin rows
    cand = df[NEIGHBOUR_COLUMNS].to_numpy(np.int64)[o]  # (W, 8): preceding, following, ...
    cand = cand[:, [1, 0, 2, 3, 4, 5, 6, 7]]  # following first, then preceding
    rows = ix.lookup(rc[:, None, None], cand[:, :, None], ix.k[idx][:, None, :])  # (W, 8, L)
    full = (rows >= 0).all(-1) & (cand > 0)
    xy = df[["x", "y"]].to_numpy()
    d0 = np.linalg.norm(
        xy[np.where(rows[:, :, history - 1] >= 0, rows[:, :, history - 1], 0)] - xy[o][:, None],
        axis=-1,
    )
    prio = np.where(
        full,
        np.r_[0.0, 1.0, np.full(6, 2.0)][None, :] * 1e9 + d0 * np.r_[0, 0, np.ones(6)][None, :],
        np.inf,
    )
    best = np.argmin(prio, axis=1)
    has = np.isfinite(prio[np.arange(W), best])
    report["clips_without_ego"] = int((~has).sum())
    if not has.any():
        raise DataError(
            f"{tracks.attrs.get('source', '<table>')}: no clip has an ego vehicle present over all {L} frames"
        )
    idx, rc, best, rows = idx[has], rc[has], best[has], rows[has]
    ego_id = cand[has, best]
    ego_rows = rows[np.arange(len(idx)), best]  # (W, L)
    s6 = df[_STATE6].to_numpy(np.float64)
    nb, mask, _ = _neighbour_block(
        ix,
        rc[:, None, None],
        idx[:, :history],
        ego_id,
        max_neighbours,
        _STATE6,
        report,
        "neighbours",
    )
    return Clips(
        target_history=torch.as_tensor(s6[idx[:, :history]]),
        target_future=torch.as_tensor(s6[idx[:, history:], :2]),
        ego_history=torch.as_tensor(s6[ego_rows[:, :history]]),
        ego_future=torch.as_tensor(s6[ego_rows[:, history:], :2]),
        neighbour_history=torch.as_tensor(nb),
        neighbour_mask=torch.as_tensor(mask),
        recording=np.asarray(ix.rec_names[rc]).astype(str),
        target_id=ix.veh[idx[:, 0]],
        ego_id=ego_id,
        start_frame=df["frame"].to_numpy()[idx[:, 0]],
        t0=df["t"].to_numpy()[idx[:, history - 1]],
        dt=0.2,
        report=report,
    )


def split(items, ratios=(0.7, 0.1, 0.2), seed: int = 0):
    """Split Windows or Clips into three parts grouped by (recording, vehicle): no vehicle
    (``vehicle_id`` of Windows, ``target_id`` of Clips) is in two parts.

    Groups are shuffled with ``numpy.random.default_rng(seed)`` and assigned in turn to the
    part whose cumulative share of items the group's midpoint falls in, so each part's item
    share is within one vehicle's share of its ratio. Returns ``(train, val, test)``.
    """
    r = np.asarray(ratios, dtype=np.float64)
    if r.shape != (3,) or (r < 0).any() or r.sum() <= 0:
        raise ValueError(f"split: ratios must be three non-negative numbers, got {ratios}")
    r = r / r.sum()
    vid = items.target_id if isinstance(items, Clips) else items.vehicle_id
    key = pd.MultiIndex.from_arrays([np.asarray(items.recording).astype(str), np.asarray(vid)])
    codes, uniq = pd.factorize(key)
    counts = np.bincount(codes, minlength=len(uniq))
    perm = np.random.default_rng(seed).permutation(len(uniq))
    cum = np.cumsum(counts[perm])
    mid = (cum - counts[perm] / 2) / max(cum[-1], 1)
    part_of_perm = np.searchsorted(np.cumsum(r)[:-1], mid, side="right")
    part = np.empty(len(uniq), np.int64)
    part[perm] = part_of_perm
    item_part = part[codes]
    return tuple(items[np.flatnonzero(item_part == p)] for p in range(3))
