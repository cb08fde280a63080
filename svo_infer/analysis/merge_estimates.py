"""The SVO estimates behind the validity report (:mod:`svo_infer.analysis.validity`, whose module
docstring defines the window sets): per merge event, the times to the conflict point, the lag
vehicle F's consecutive frames up to the crossing, the pooled posterior of F over its ``pre``
and ``early`` windows (``length`` frames, or ``min_length`` frames where F has no full window in
a set) and of the merging vehicle M before its crossing, and the pooled SVO of the vehicles the
merging ones are compared with."""

from __future__ import annotations

import logging
import warnings

import numpy as np
import pandas as pd

from svo_infer.analysis.events import bare_table, find_merges

__all__: list[str] = []  # used by svo_infer.analysis.validity only

logger = logging.getLogger(__name__)

_EPS_T = 1e-6  # [s] tolerance on window end times


def _runs_ok(t5: pd.DataFrame, keys, length: int):
    """The (recording, vehicle) keys with at least ``length`` consecutive 5 Hz frames."""
    step = int(t5.attrs.get("frame_step", 1)) or 1
    out = set()
    for (rec, vid), g in t5.groupby(["recording", "vehicle_id"], sort=False):
        if (str(rec), int(vid)) not in keys:
            continue
        f = g["frame"].to_numpy()
        brk = np.flatnonzero(np.diff(f) != step)
        lens = np.diff(np.r_[0, brk + 1, len(f)])
        if len(lens) and lens.max() >= length:
            out.add((str(rec), int(vid)))
    return out


def _grid(num_samples):
    from svo_infer.infer.samplers import Grid

    return Grid(num_chains=2, num_samples=num_samples)


def _pooled(wins, lik, sets, prior, seed, *, sampler=None, with_kl: bool = False):
    """Pooled posterior (mean, sd [rad]; and ``kl_data`` [nats] with ``with_kl``) of each set of
    window rows (module docstring of :mod:`svo_infer.analysis.validity`); NaN for an empty set.
    ``sampler``: default the exact grid."""
    from svo_infer.infer.estimate import estimate
    from svo_infer.temporal.sequential import overlap_weights

    sets = [np.asarray(s, np.int64) for s in sets]
    n = len(sets)
    mean = np.full(n, np.nan)
    sd = np.full(n, np.nan)
    kl = np.full(n, np.nan)
    live = [i for i, s in enumerate(sets) if len(s)]
    if not live:
        return (mean, sd, kl) if with_kl else (mean, sd)
    flat = np.concatenate([sets[i] for i in live])
    sub = wins[flat]
    # each set as its own sequence: consecutive positions in the concatenation
    bounds = np.cumsum([0] + [len(sets[i]) for i in live])
    seqs = [np.arange(bounds[j], bounds[j + 1]) for j in range(len(live))]
    scored = lik.subset(flat)
    if getattr(lik, "scoring", "window") != "first-action":  # as track_windows: each action once
        scored = scored.scaled(overlap_weights(sub, seqs, "share"))
    comp = scored.composite(seqs, 1.0)
    last = bounds[1:] - 1
    post = estimate(
        sub[last],
        prior=prior,
        likelihood=comp.subset(last),
        sampler=_grid(50) if sampler is None else sampler,
        seed=seed,
        progress=False,
        warn=False,
    )
    mean[live] = post.mean
    sd[live] = post.sd
    if "kl_data" in post.extra:
        kl[live] = post.extra["kl_data"]
    return (mean, sd, kl) if with_kl else (mean, sd)


def _select(t_end, a, b):
    """Rows with a < t_end <= b [s]."""
    return np.flatnonzero((t_end > a + _EPS_T) & (t_end <= b + _EPS_T))



_SVO_COLUMNS = (
    "alpha_pre",
    "sd_pre",
    "kl_pre",
    "n_pre",
    "length_pre",
    "alpha_early",
    "sd_early",
    "kl_early",
    "n_early",
    "length_early",
    "alpha_pre_wmean",
    "alpha_merging",
    "sd_merging",
    "n_merging",
)

MIN_SPEED = 0.5  # [m/s] speeds below this count as this in the times to the conflict point


def _conflict_times(tracks: pd.DataFrame, events: pd.DataFrame) -> pd.DataFrame:
    """``x_conflict`` [m] (M's ``x`` at the crossing), ``ttc_lag``, ``ttc_merging`` [s] (F's and
    M's time to it at ``t_start`` at constant speed, ``(x_conflict − x) / max(vx, MIN_SPEED)``)
    and ``dt_conflict = ttc_lag − ttc_merging`` [s] (positive: M would reach it first), added to
    a copy of ``events`` unless present; NaN where a vehicle is not seen at the frame."""
    out = events.copy()
    if all(c in out.columns for c in ("x_conflict", "ttc_lag", "ttc_merging", "dt_conflict")):
        return out
    n = len(out)
    if not n:
        for c in ("x_conflict", "ttc_lag", "ttc_merging", "dt_conflict"):
            out[c] = np.zeros(0)
        return out
    tab = pd.DataFrame(
        {
            "recording": tracks["recording"].astype(str).to_numpy(),
            "vehicle_id": tracks["vehicle_id"].to_numpy(np.int64),
            "frame": tracks["frame"].to_numpy(np.int64),
            "x": tracks["x"].to_numpy(np.float64),
            "vx": tracks["vx"].to_numpy(np.float64),
        }
    )
    tab = tab[~tab.duplicated(["recording", "vehicle_id", "frame"])]
    idx = tab.set_index(["recording", "vehicle_id", "frame"])

    def look(ids, frames):
        def ints(v):  # a missing id or frame (no partner) looks up nothing
            return pd.to_numeric(pd.Series(v), errors="coerce").fillna(-1).to_numpy(np.int64)

        keys = pd.MultiIndex.from_arrays(
            [out["recording"].astype(str).to_numpy(), ints(ids), ints(frames)]
        )
        return idx.reindex(keys)[["x", "vx"]].to_numpy(np.float64)

    xc = look(out["merging_id"], out["frame_cross"])[:, 0]
    mf = look(out["merging_id"], out["frame_start"])
    ff = look(out["lag_id"], out["frame_start"])
    ttc_m = (xc - mf[:, 0]) / np.maximum(mf[:, 1], MIN_SPEED)
    ttc_f = (xc - ff[:, 0]) / np.maximum(ff[:, 1], MIN_SPEED)
    out["x_conflict"] = xc
    out["ttc_lag"] = ttc_f
    out["ttc_merging"] = ttc_m
    out["dt_conflict"] = ttc_f - ttc_m
    return out


def _frames_before(t5: pd.DataFrame, keys, t_cross) -> np.ndarray:
    """Per event: the consecutive 5 Hz frames of vehicle ``keys[i]`` (``(recording, id)``) in
    the run that holds its last frame at or before ``t_cross[i]`` [s] (0: not seen by then)."""
    step = int(t5.attrs.get("frame_step", 1)) or 1
    want = set(keys)
    runs = {}
    for (rec, vid), g in t5.groupby(["recording", "vehicle_id"], sort=False):
        k = (str(rec), int(vid))
        if k in want:
            g = g.sort_values("frame")
            runs[k] = (g["t"].to_numpy(np.float64), g["frame"].to_numpy(np.int64))
    out = np.zeros(len(keys), np.int64)
    for i, (k, tc) in enumerate(zip(keys, t_cross, strict=True)):
        if k not in runs:
            continue
        t, f = runs[k]
        j = int(np.searchsorted(t, tc + _EPS_T, side="right"))
        if j == 0:
            continue
        brk = np.flatnonzero(np.diff(f[:j]) != step)
        out[i] = j - (brk[-1] + 1 if len(brk) else 0)
    return out


def _make_windows(t5, keys, length, stride, desired_speed):
    """Windows of ``keys`` with their rows per vehicle: ``(wins, t_end, rows_of)``, or
    ``(None, None, {})`` when there are none."""
    from svo_infer.data import windows as make_windows

    if not keys:
        return None, None, {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        wins = make_windows(
            t5, vehicle_id=sorted(keys), length=length, stride=stride, desired_speed=desired_speed
        )
    rec = np.asarray(wins.recording).astype(str)
    vid = np.asarray(wins.vehicle_id)
    t_end = np.asarray(wins.t_end, np.float64)
    rows_of = {
        (str(k[0]), int(k[1])): np.asarray(v)
        for k, v in pd.Series(np.arange(len(wins))).groupby([rec, vid]).apply(np.asarray).items()
    }
    return wins, t_end, rows_of


def _lag_sets(rows, te, t_start, t_cross, early_s):
    """F's ``pre`` and ``early`` window rows (validity module docstring) among ``rows`` with
    end times ``te`` [s]."""
    pre = rows[_select(te, t_start, t_cross)]
    if not len(pre):  # none ends inside the interaction: the last one before the crossing
        before = rows[te <= t_cross + _EPS_T]
        pre = before[np.argsort(te[te <= t_cross + _EPS_T])[-1:]]
    early = rows[:0]
    inside = te[(te >= t_start - _EPS_T) & (te <= t_cross + _EPS_T)]
    if len(inside):
        e0 = inside.min()
        early = rows[_select(te, e0 - 2 * _EPS_T, min(e0 + early_s, t_cross))]
    return pre, early


def _score_sets(wins, sets, spec, p0, seed, sampler):
    """Per set name: pooled (mean, sd, kl_data) of each event's rows of ``wins``, and the mean of
    the per-window posterior means of each ``pre`` set."""
    from svo_infer.infer.estimate import estimate

    out = {}
    n = len(next(iter(sets.values())))
    used = np.unique(np.concatenate([np.concatenate(v) for v in sets.values()] + [np.zeros(0)]))
    used = used.astype(np.int64)
    if not len(used):
        nan = np.full(n, np.nan)
        return {k: (nan, nan, nan) for k in sets}, nan
    logger.info("validate: likelihood of %d window(s)", len(used))
    pos = np.full(len(wins), -1, np.int64)
    pos[used] = np.arange(len(used))
    wu = wins[used]
    lik = spec.build(wu, float(p0.low), float(p0.high))
    lik.interpolant()
    per = estimate(
        wu,
        prior=p0,
        likelihood=lik,
        sampler=_grid(20) if sampler is None else sampler,
        seed=seed,
        progress=False,
        warn=False,
    ).mean
    wmean = np.full(n, np.nan)
    for key, rows in sets.items():
        idx = [pos[x] for x in rows]
        out[key] = _pooled(wu, lik, idx, p0, seed, sampler=sampler, with_kl=True)
        if key == "pre":
            wmean = np.array([float(per[x].mean()) if len(x) else np.nan for x in idx])
    return out, wmean


def _estimate_table(tracks, events, spec, p0, opts, merge_options):
    """Events of one table with the SVO columns, the compared vehicles, and counts."""
    from svo_infer.data import resample

    length, stride, seed = opts["length"], opts["stride"], opts["seed"]
    min_length = int(opts.get("min_length", length))
    sampler = opts.get("sampler")
    if events is None:
        events = find_merges(tracks, **merge_options)
    events = events.copy()
    fr = float(tracks.attrs.get("frame_rate", 5.0))
    bare = bare_table(tracks)  # pandas copies attrs on every operation: keep only the small ones
    t5 = bare if abs(fr - 5.0) < 1e-9 else resample(bare, hz=5)
    counts = {
        "events": int(len(events)),
        "on_ramp": int((events["kind"] == "on_ramp").sum()),
        "lane_change": int((events["kind"] == "lane_change").sum()),
        "with_lag": int((events["lag_id"] > 0).sum()),
        "yield": int((events["outcome"] == "yield").sum()),
        "merge_behind": int((events["outcome"] == "merge_behind").sum()),
        "none": int((events["outcome"] == "none").sum()),
    }
    events = _conflict_times(bare, events)
    lagged = (events["lag_id"] > 0).to_numpy()
    lag_keys = [
        (str(r), int(v)) for r, v in zip(events["recording"], events["lag_id"], strict=True)
    ]
    t_cross = events["t_cross"].to_numpy(np.float64)
    events["frames_before"] = np.where(
        lagged, _frames_before(t5, lag_keys, t_cross), 0
    )
    need = {k for k, m in zip(lag_keys, lagged, strict=True) if m}
    need |= {
        (str(r), int(v)) for r, v in zip(events["recording"], events["merging_id"], strict=True)
    }
    ok = _runs_ok(t5, need, length) if need else set()
    for c in _SVO_COLUMNS:
        events[c] = np.nan
    logger.info(
        "validate: %s: %d event(s); windows of %d vehicle(s)",
        tracks.attrs.get("source", ""),
        len(events),
        len(ok),
    )
    n_ev = len(events)
    empty = np.zeros(0, np.int64)
    full = {k: [empty] * n_ev for k in ("pre", "early", "merging")}
    short = {k: [empty] * n_ev for k in ("pre", "early")}
    wins, t_end, rows_of = _make_windows(t5, ok, length, stride, opts["desired_speed"])
    first_cross = {
        (str(k[0]), int(k[1])): float(v)
        for k, v in events.groupby(["recording", "merging_id"])["t_cross"].min().items()
    }
    for i, (e, lag_key) in enumerate(zip(events.itertuples(index=False), lag_keys, strict=True)):
        m_key = (str(e.recording), int(e.merging_id))
        if wins is not None and m_key in ok:
            rows = rows_of.get(m_key, empty)
            full["merging"][i] = rows[_select(t_end[rows], -np.inf, first_cross[m_key])]
        if e.lag_id <= 0 or lag_key not in ok:
            continue
        rows = rows_of.get(lag_key, empty)
        full["pre"][i], full["early"][i] = _lag_sets(
            rows, t_end[rows], e.t_start, e.t_cross, opts["early_s"]
        )
    # lag vehicles without a full window in a set: windows of min_length frames
    fb = events["frames_before"].to_numpy()
    want = [
        i
        for i in range(n_ev)
        if lagged[i]
        and fb[i] >= min_length
        and (not len(full["pre"][i]) or not len(full["early"][i]))
    ]
    if min_length < length and want:
        keys_s = _runs_ok(t5, {lag_keys[i] for i in want}, min_length)
        ws, te_s, rows_s = _make_windows(t5, keys_s, min_length, stride, opts["desired_speed"])
        for i in want:
            if lag_keys[i] not in keys_s:
                continue
            e = events.iloc[i]
            rows = rows_s.get(lag_keys[i], empty)
            pre, early = _lag_sets(rows, te_s[rows], e["t_start"], e["t_cross"], opts["early_s"])
            if not len(full["pre"][i]):
                short["pre"][i] = pre
            if not len(full["early"][i]):
                short["early"][i] = early
        if ws is not None:
            scored_s, wmean_s = _score_sets(ws, short, spec, p0, seed, sampler)
            _assign(events, scored_s, wmean_s, short, min_length)
    if wins is not None:
        scored, wmean = _score_sets(wins, full, spec, p0, seed, sampler)
        _assign(events, scored, wmean, full, length)
    n_short = {
        k: int(sum(1 for i in range(n_ev) if len(short[k][i]))) for k in ("pre", "early")
    }
    logger.info(
        "validate: lag vehicles seen for less than one window: %d event(s) scored on windows of "
        "%d frames (pre), %d (early)",
        n_short["pre"],
        min_length,
        n_short["early"],
    )
    vehicles = pd.DataFrame(
        columns=["recording", "vehicle_id", "group", "alpha", "sd", "n_windows"]
    )
    if opts["compare"]:
        vehicles = _compare(
            t5,
            events,
            length,
            opts["compare_stride"],
            opts["desired_speed"],
            spec,
            p0,
            float(p0.low),
            float(p0.high),
            seed,
            opts["progress"],
            sampler,
        )
    return events, vehicles, counts


def _assign(events, scored, wmean, sets, length):
    """Write the sets' pooled estimates into ``events`` where a set is not empty."""
    for key, (m, sd, kl) in scored.items():
        has = np.array([len(x) > 0 for x in sets[key]], bool)
        if not has.any():
            continue
        events.loc[has, f"alpha_{key}"] = m[has]
        events.loc[has, f"sd_{key}"] = sd[has]
        events.loc[has, f"n_{key}"] = [len(x) for x, h in zip(sets[key], has, strict=True) if h]
        if key in ("pre", "early"):
            events.loc[has, f"kl_{key}"] = kl[has]
            events.loc[has, f"length_{key}"] = float(length)
        if key == "pre":
            events.loc[has, "alpha_pre_wmean"] = wmean[has]


def _compare(
    t5, events, length, stride, desired_speed, spec, p0, low, high, seed, progress, sampler=None
):
    """Pooled SVO of merging vehicles (before their first crossing) and of vehicles that never
    change lanes (all their windows at ``stride``)."""
    from svo_infer.data import windows as make_windows

    rows = []
    merging = events.dropna(subset=["alpha_merging"]).drop_duplicates(["recording", "merging_id"])
    for _, e in merging.iterrows():
        rows.append(
            (
                str(e["recording"]),
                int(e["merging_id"]),
                "merging",
                float(e["alpha_merging"]),
                float(e["sd_merging"]),
                int(e["n_merging"]),
            )
        )
    if not rows:  # no merging vehicle to compare with
        return pd.DataFrame(
            rows, columns=["recording", "vehicle_id", "group", "alpha", "sd", "n_windows"]
        )
    changed = set()
    for (rec, vid), g in t5.groupby(["recording", "vehicle_id"], sort=False):
        if g["lane_id"].nunique() > 1:
            changed.add((str(rec), int(vid)))
    keys = {
        (str(r), int(v))
        for r, v in t5[["recording", "vehicle_id"]].drop_duplicates().itertuples(index=False)
    }
    keys -= changed
    ok = sorted(_runs_ok(t5, keys, length))
    if ok:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            w = make_windows(
                t5, vehicle_id=ok, length=length, stride=stride, desired_speed=desired_speed
            )
        logger.info("validate: %d non-merging vehicle(s), %d window(s)", len(ok), len(w))
        lik = spec.build(w, low, high)
        rec = np.asarray(w.recording).astype(str)
        vid = np.asarray(w.vehicle_id)
        groups = pd.Series(np.arange(len(w))).groupby([rec, vid]).apply(np.asarray)
        m, s = _pooled(w, lik, list(groups.to_numpy()), p0, seed, sampler=sampler)
        for (r, v), mm, ss, idx in zip(groups.index, m, s, groups.to_numpy(), strict=True):
            rows.append((str(r), int(v), "non_merging", float(mm), float(ss), int(len(idx))))
    return pd.DataFrame(
        rows, columns=["recording", "vehicle_id", "group", "alpha", "sd", "n_windows"]
    )

