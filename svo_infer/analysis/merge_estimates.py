"""The SVO estimates behind the validity report (:mod:`svo_infer.analysis.validity`, whose module
docstring defines the window sets): per merge event, the pooled posterior of the lag vehicle F
over its ``pre`` and ``early`` windows and of the merging vehicle M before its crossing, and the
pooled SVO of the vehicles the merging ones are compared with."""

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


def _pooled(wins, lik, sets, prior, seed):
    """Pooled exact posterior (mean, sd) of each set of window rows (module docstring)."""
    from svo_infer.infer.estimate import estimate
    from svo_infer.infer.samplers import Grid
    from svo_infer.temporal.sequential import overlap_weights

    sets = [np.asarray(s, np.int64) for s in sets]
    n = len(sets)
    mean = np.full(n, np.nan)
    sd = np.full(n, np.nan)
    live = [i for i, s in enumerate(sets) if len(s)]
    if not live:
        return mean, sd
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
        sampler=Grid(num_chains=2, num_samples=50),
        seed=seed,
        progress=False,
        warn=False,
    )
    mean[live] = post.mean
    sd[live] = post.sd
    return mean, sd


def _select(t_end, a, b):
    """Rows with a < t_end <= b [s]."""
    return np.flatnonzero((t_end > a + _EPS_T) & (t_end <= b + _EPS_T))



def _estimate_table(tracks, events, spec, p0, opts, merge_options):
    """Events of one table with the SVO columns, the compared vehicles, and counts."""
    from svo_infer.data import resample
    from svo_infer.data import windows as make_windows
    from svo_infer.infer.estimate import estimate
    from svo_infer.infer.samplers import Grid

    length, stride, seed = opts["length"], opts["stride"], opts["seed"]
    low, high = float(p0.low), float(p0.high)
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
    lagged = (events["lag_id"] > 0).to_numpy()
    lag_keys = [
        (str(r), int(v)) for r, v in zip(events["recording"], events["lag_id"], strict=True)
    ]
    need = {k for k, m in zip(lag_keys, lagged, strict=True) if m}
    need |= {
        (str(r), int(v)) for r, v in zip(events["recording"], events["merging_id"], strict=True)
    }
    ok = _runs_ok(t5, need, length) if need else set()
    for c in (
        "alpha_pre",
        "sd_pre",
        "n_pre",
        "alpha_early",
        "sd_early",
        "n_early",
        "alpha_pre_wmean",
        "alpha_merging",
        "sd_merging",
        "n_merging",
    ):
        events[c] = np.nan
    logger.info("validate: %s: %d event(s); windows of %d vehicle(s)", tracks.attrs.get("source", ""),
                len(events), len(ok))
    sets = {"pre": [], "early": [], "merging": []}
    wins = None
    if ok:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            wins = make_windows(
                t5,
                vehicle_id=sorted(ok),
                length=length,
                stride=stride,
                desired_speed=opts["desired_speed"],
            )
        rec = np.asarray(wins.recording).astype(str)
        vid = np.asarray(wins.vehicle_id)
        t_end = np.asarray(wins.t_end, np.float64)
        rows_of = {
            (str(k[0]), int(k[1])): np.asarray(v)
            for k, v in pd.Series(np.arange(len(wins)))
            .groupby([rec, vid])
            .apply(np.asarray)
            .items()
        }
    first_cross = {
        (str(k[0]), int(k[1])): float(v)
        for k, v in events.groupby(["recording", "merging_id"])["t_cross"].min().items()
    }
    empty = np.zeros(0, np.int64)
    for e, lag_key in zip(events.itertuples(index=False), lag_keys, strict=True):
        for key in sets:
            sets[key].append(empty)
        m_key = (str(e.recording), int(e.merging_id))
        if wins is not None and m_key in ok:
            rows = rows_of.get(m_key, empty)
            sets["merging"][-1] = rows[_select(t_end[rows], -np.inf, first_cross[m_key])]
        if e.lag_id <= 0 or lag_key not in ok or wins is None:
            continue
        rows = rows_of.get(lag_key, empty)
        te = t_end[rows]
        pre = rows[_select(te, e.t_start, e.t_cross)]
        if not len(pre):  # none ends inside the interaction: the last one before the crossing
            before = rows[te <= e.t_cross + _EPS_T]
            pre = before[np.argsort(t_end[before])[-1:]]
        sets["pre"][-1] = pre
        inside = te[(te >= e.t_start - _EPS_T) & (te <= e.t_cross + _EPS_T)]
        if len(inside):
            e0 = inside.min()
            sets["early"][-1] = rows[
                _select(te, e0 - 2 * _EPS_T, min(e0 + opts["early_s"], e.t_cross))
            ]
    vehicles = pd.DataFrame(
        columns=["recording", "vehicle_id", "group", "alpha", "sd", "n_windows"]
    )
    if wins is not None:
        used = np.unique(np.concatenate([np.concatenate(v) for v in sets.values()])).astype(
            np.int64
        )
        if len(used):
            logger.info("validate: likelihood of %d window(s)", len(used))
            pos = np.full(len(wins), -1, np.int64)
            pos[used] = np.arange(len(used))
            wu = wins[used]
            lik = spec.build(wu, low, high)
            lik.interpolant()
            per = estimate(
                wu,
                prior=p0,
                likelihood=lik,
                sampler=Grid(num_chains=2, num_samples=20),
                seed=seed,
                progress=False,
                warn=False,
            ).mean
            for key in sets:
                idx = [pos[x] for x in sets[key]]
                m, sd = _pooled(wu, lik, idx, p0, seed)
                events[f"alpha_{key}"] = m
                events[f"sd_{key}"] = sd
                events[f"n_{key}"] = [len(x) for x in idx]
                if key == "pre":
                    events["alpha_pre_wmean"] = [
                        float(per[x].mean()) if len(x) else np.nan for x in idx
                    ]
    if opts["compare"]:
        vehicles = _compare(
            t5,
            events,
            length,
            opts["compare_stride"],
            opts["desired_speed"],
            spec,
            p0,
            low,
            high,
            seed,
            opts["progress"],
        )
    short = sum(1 for k, m in zip(lag_keys, lagged, strict=True) if m and k not in ok)
    counts["left_out"] = {
        "no lag vehicle within the interaction distance": int((~lagged).sum()),
        "the lag vehicle's track is shorter than one window": int(short),
        "no window of the lag vehicle ends before the crossing": int(
            (lagged & events["alpha_pre"].isna().to_numpy()).sum() - short
        ),
    }
    return events, vehicles, counts



def _compare(t5, events, length, stride, desired_speed, spec, p0, low, high, seed, progress):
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
        m, s = _pooled(w, lik, list(groups.to_numpy()), p0, seed)
        for (r, v), mm, ss, idx in zip(groups.index, m, s, groups.to_numpy(), strict=True):
            rows.append((str(r), int(v), "non_merging", float(mm), float(ss), int(len(idx))))
    return pd.DataFrame(
        rows, columns=["recording", "vehicle_id", "group", "alpha", "sd", "n_windows"]
    )

