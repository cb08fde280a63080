"""Merge events in a canonical track table: who merged, who was the lag vehicle, who went first.

:func:`merges` finds every lane change into an adjacent lane (on-ramp merges included: the
merging lane ends, the vehicle moves into the lane beside it) and, for each, the vehicle of
the target lane whose order relative to the merging vehicle was at stake.

Definitions (all distances along ``x``, centre to centre, in metres; times in seconds):

* **merging vehicle M** and **crossing**: M's ``lane_id`` changes from ``from_lane`` to an
  adjacent ``to_lane`` (``|to − from| = 1``, both known: ``lane_id ≥ 1``) between two
  consecutive frames, M had been in
  ``from_lane`` for at least ``min_dwell_s`` and stays in ``to_lane`` for at least
  ``min_dwell_s`` (observed at every frame of both), and its lateral position
  moves by at least ``min_lateral_m`` over ``min_dwell_s`` either side (so a lane renumbering —
  a lane added on the left — or flicker at a boundary is not a lane change; the direction is
  not checked, as HighD numbers the lanes of its two directions from opposite sides). ``lane_id`` is the lane holding the vehicle's centre in every loader, so
  ``t_cross``, the first frame in ``to_lane``, is when M's centre crosses the lane boundary.
* **kind**: ``"on_ramp"`` when ``from_lane`` ends within ``ramp_m`` (200 m) ahead of M at the
  crossing, else ``"lane_change"``. Where the lane ends comes from the map's lane table
  (``tracks.attrs["lanes"]``: INTERACTION with its ``.osm``, CommonRoad, the simulator's
  :func:`svo_infer.sim.merges.merge_pairs`); without one, from the data: the furthest ``x``
  at which any vehicle of the recording is seen in ``from_lane``, if the road (any lane) is
  seen to continue at least ``ramp_m`` beyond it (a heuristic: a lane nobody drives on
  further looks as if it ended).
* **lag vehicle F** (the interaction partner): at the crossing, the target lane's nearest
  vehicle ahead of M (``lead``) and nearest at or behind M (``lag``), each within
  ``distance`` (40 m). F is the one of the two that came closest to M over the ``ref_s``
  (3 s) before the crossing — the vehicle beside which M had to sort out the order; the other
  one is ``other_id``. Taking the vehicle behind M at the crossing, literally, would make the
  outcome the same ("yield") for every event.
* **outcome**: ``"yield"`` when F is behind M at the crossing (F let M in ahead of it),
  ``"merge_behind"`` when F is ahead (M merged behind F), ``"none"`` when no target-lane
  vehicle lies within ``distance`` (``lag_id = 0``).
* **interaction start** ``t_start``: the first frame of the uninterrupted run of frames, up to
  the crossing, in which both are observed and ``|x_M − x_F| ≤ distance``. The initial offset
  ``dx_start = x_M − x_F`` [m] (positive: M ahead) and relative speed ``dv_start = vx_M −
  vx_F`` [m/s] are taken there; ``dx_cross``, ``dv_cross`` at the crossing. When the run
  starts at the first frame of either track, the true start is unobserved
  (``start_censored``).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

__all__ = [
    "find_merges",
    "merges", "bare_table", "EVENT_COLUMNS", "OUTCOMES"]

OUTCOMES = ("yield", "merge_behind", "none")
EVENT_COLUMNS = [
    "recording",
    "merging_id",
    "lag_id",
    "other_id",
    "kind",
    "from_lane",
    "to_lane",
    "frame_start",
    "frame_cross",
    "t_start",
    "t_cross",
    "duration_s",
    "dx_start",
    "dv_start",
    "dx_cross",
    "dv_cross",
    "outcome",
    "yielded",
    "start_censored",
    "lane_end",
]


_SMALL_ATTRS = ("source", "format", "frame_rate", "source_frame_rate", "frame_step", "dropped")


def bare_table(tracks: pd.DataFrame) -> pd.DataFrame:
    """The table (not copied) with only its small ``attrs`` (``source, format, frame_rate,
    source_frame_rate, frame_step, dropped``): pandas deep-copies ``attrs`` on every
    operation, and a map loader's (reference vertices, lane tables) make that cost seconds."""
    out = pd.DataFrame(tracks, copy=False)
    out.attrs = {k: tracks.attrs[k] for k in _SMALL_ATTRS if k in tracks.attrs}
    return out


def _lane_ends(tracks: pd.DataFrame, rec: str):
    """A function ``(lane, x) -> x where that lane ends ahead of x`` [m] (inf: it continues;
    nan: unknown) from the lane table in ``attrs["lanes"]``, or None without one."""
    lanes = tracks.attrs.get("lanes")
    if not lanes:
        return None
    table = pd.DataFrame(lanes)
    if "recording" in table.columns:
        table = table[table["recording"].astype(str) == rec]
    if not len(table):
        return None
    road_end = float(table["s_end"].max())

    def end(lane, x):
        t = table[table["lane_id"] == lane].sort_values("s_start")
        if not len(t):
            return np.nan
        a, b = t["s_start"].to_numpy(), t["s_end"].to_numpy()
        inside = np.flatnonzero((a <= x + 1.0) & (b >= x - 1.0))
        if not len(inside):
            return np.nan
        e = b[inside].max()
        for s0, s1 in zip(a, b, strict=True):  # follow pieces that join (within 1 m)
            if s0 <= e + 1.0 and s1 > e:
                e = s1
        return np.inf if e >= road_end - 1.0 else float(e)

    return end


def _lane_ends_from_data(g: pd.DataFrame, ramp_m: float):
    road_end = float(g["x"].max())
    last = g.groupby("lane_id")["x"].max()

    def end(lane, x):
        e = float(last.get(lane, np.nan))
        return e if road_end - e >= ramp_m else np.inf

    return end


def find_merges(
    tracks: pd.DataFrame,
    *,
    distance: float = 40.0,
    ref_s: float = 3.0,
    min_dwell_s: float = 1.0,
    min_lateral_m: float = 1.5,
    ramp_m: float = 200.0,
) -> pd.DataFrame:
    """Lane-change and on-ramp merge events of a canonical track table (module docstring).

    Parameters
    ----------
    tracks : canonical track table (any frame rate; :mod:`svo_infer.data.schema`).
    distance : [m] longitudinal centre distance within which M and F interact (the
        interaction start is the first frame they are this close; partners further away at
        the crossing do not count).
    ref_s : [s] look-back before the crossing over which the lag vehicle is chosen.
    min_dwell_s : [s] time in the old lane before, and the new lane after, a lane change.
    min_lateral_m : [m] lateral motion over ``min_dwell_s`` either side of the crossing.
    ramp_m : [m] a lane change is an on-ramp merge when its lane ends within this distance.

    Returns
    -------
    DataFrame, one row per lane change, columns :data:`EVENT_COLUMNS`: ``recording,
    merging_id, lag_id`` (0: none), ``other_id`` (the other target-lane vehicle bracketing M
    at the crossing, 0: none), ``kind`` (``"on_ramp"``/``"lane_change"``), ``from_lane,
    to_lane``, ``frame_start, frame_cross`` (the table's frame numbers), ``t_start, t_cross,
    duration_s`` [s], ``dx_start, dx_cross`` [m], ``dv_start, dv_cross`` [m/s] (M minus F),
    ``outcome`` (:data:`OUTCOMES`), ``yielded`` (boolean; NA without a partner),
    ``start_censored``, ``lane_end`` [m] (where ``from_lane`` ends ahead of M; inf: it
    continues; NaN: unknown). Sorted by recording and crossing time.
    """
    for c in ("recording", "vehicle_id", "frame", "t", "x", "y", "vx", "lane_id"):
        if c not in tracks.columns:
            raise ValueError(
                f"merges: the track table has no column {c!r} (a canonical table is needed)"
            )
    fr = float(tracks.attrs.get("frame_rate", 0.0)) or float(
        1.0 / np.median(np.diff(np.unique(tracks["t"].to_numpy())))
    )
    dwell = max(1, int(round(min_dwell_s * fr)))
    n_ref = max(1, int(round(ref_s * fr)))
    rows = []
    bare = bare_table(tracks)
    for rec, g in bare.groupby("recording", sort=True):
        rec = str(rec)
        g = g.sort_values(["vehicle_id", "frame"], kind="stable")
        ends = _lane_ends(tracks, rec) or _lane_ends_from_data(g, ramp_m)
        by_frame = {f: d for f, d in g.groupby("frame", sort=False)}
        by_veh = {int(v): d.set_index("frame") for v, d in g.groupby("vehicle_id", sort=False)}
        step = _frame_step(g)
        for vid, d in by_veh.items():
            lane = d["lane_id"].to_numpy()
            frames = d.index.to_numpy()
            y = d["y"].to_numpy()
            change = np.flatnonzero((lane[1:] != lane[:-1]) & (np.diff(frames) == step)) + 1
            for i in change:
                a, b = int(lane[i - 1]), int(lane[i])
                if abs(b - a) != 1 or min(a, b) < 1 or i < dwell:
                    continue
                if not (lane[i - dwell : i] == a).all():
                    continue
                after = lane[i : i + dwell]
                if len(after) < dwell or not (after == b).all():
                    continue
                if not (np.diff(frames[i - dwell : i + dwell]) == step).all():
                    continue
                if abs(y[i + dwell - 1] - y[i - dwell]) < min_lateral_m:
                    continue
                rows.append(
                    _event(
                        rec, vid, d, i, a, b, by_frame, by_veh, distance, n_ref, step, ends, ramp_m
                    )
                )
    out = pd.DataFrame(rows, columns=EVENT_COLUMNS)
    if len(out):
        out = out.sort_values(["recording", "t_cross", "merging_id"], kind="stable").reset_index(
            drop=True
        )
    out["yielded"] = out["yielded"].astype("boolean")
    for c in (
        "merging_id",
        "lag_id",
        "other_id",
        "from_lane",
        "to_lane",
        "frame_start",
        "frame_cross",
    ):
        out[c] = out[c].astype("int64")
    out["start_censored"] = out["start_censored"].astype(bool)
    out.attrs = {
        "distance_m": float(distance),
        "ref_s": float(ref_s),
        "min_dwell_s": float(min_dwell_s),
        "min_lateral_m": float(min_lateral_m),
        "ramp_m": float(ramp_m),
        "source": tracks.attrs.get("source", ""),
        "frame_rate": fr,
    }
    return out


def _frame_step(g):
    """The step between consecutive frame numbers of a track (1, or 2/5 after resampling)."""
    d = np.diff(g["frame"].to_numpy())
    same = g["vehicle_id"].to_numpy()[1:] == g["vehicle_id"].to_numpy()[:-1]
    d = d[same & (d > 0)]
    return int(np.min(d)) if len(d) else 1


def _event(rec, vid, d, i, a, b, by_frame, by_veh, distance, n_ref, step, ends, ramp_m):
    frames = d.index.to_numpy()
    fc = int(frames[i])
    xm = float(d["x"].iloc[i])
    at = by_frame[fc]
    tl = at[(at["lane_id"] == b) & (at["vehicle_id"] != vid)]
    dx = tl["x"].to_numpy() - xm
    cands = []
    ahead = np.flatnonzero((dx > 0) & (dx <= distance))
    if len(ahead):
        cands.append(int(tl["vehicle_id"].to_numpy()[ahead[np.argmin(dx[ahead])]]))
    behind = np.flatnonzero((dx <= 0) & (dx >= -distance))
    if len(behind):
        cands.append(int(tl["vehicle_id"].to_numpy()[behind[np.argmax(dx[behind])]]))
    lane_end = ends(a, xm)
    kind = "on_ramp" if np.isfinite(lane_end) and lane_end - xm <= ramp_m else "lane_change"
    base = {
        "recording": rec,
        "merging_id": vid,
        "kind": kind,
        "from_lane": a,
        "to_lane": b,
        "frame_cross": fc,
        "t_cross": float(d["t"].iloc[i]),
        "lane_end": float(lane_end) if lane_end is not None else np.nan,
    }
    if not cands:
        return {
            **base,
            "lag_id": 0,
            "other_id": 0,
            "frame_start": fc,
            "t_start": base["t_cross"],
            "duration_s": 0.0,
            "dx_start": np.nan,
            "dv_start": np.nan,
            "dx_cross": np.nan,
            "dv_cross": np.nan,
            "outcome": "none",
            "yielded": pd.NA,
            "start_censored": False,
        }
    window = frames[max(0, i - n_ref) : i + 1]
    best, best_d = cands[0], np.inf
    for c in cands:
        dc = by_veh[c]
        common = np.intersect1d(window, dc.index.to_numpy())
        if not len(common):
            continue
        dd = np.abs(dc.loc[common, "x"].to_numpy() - d.loc[common, "x"].to_numpy()).min()
        if dd < best_d:
            best, best_d = c, dd
    other = next((c for c in cands if c != best), 0)
    f = by_veh[best]
    common = np.intersect1d(frames[: i + 1], f.index.to_numpy())
    close = np.abs(d.loc[common, "x"].to_numpy() - f.loc[common, "x"].to_numpy()) <= distance
    # the uninterrupted run of close, jointly observed frames that ends at the crossing
    k = len(common) - 1
    while k > 0 and close[k - 1] and common[k] - common[k - 1] == step:
        k -= 1
    f0 = int(common[k])
    censored = f0 == int(frames[0]) or f0 == int(f.index[0])
    dxs = float(d.loc[f0, "x"] - f.loc[f0, "x"])
    dvs = float(d.loc[f0, "vx"] - f.loc[f0, "vx"])
    dxc = float(xm - f.loc[fc, "x"])
    dvc = float(d.loc[fc, "vx"] - f.loc[fc, "vx"])
    yielded = dxc >= 0  # F is the lag at (or level with) M: M went first
    return {
        **base,
        "lag_id": int(best),
        "other_id": int(other),
        "frame_start": f0,
        "t_start": float(d.loc[f0, "t"]),
        "duration_s": float(base["t_cross"] - d.loc[f0, "t"]),
        "dx_start": dxs,
        "dv_start": dvs,
        "dx_cross": dxc,
        "dv_cross": dvc,
        "outcome": "yield" if yielded else "merge_behind",
        "yielded": bool(yielded),
        "start_censored": bool(censored),
    }


def merges(*args, **kwargs) -> pd.DataFrame:
    """Deprecated name of :func:`find_merges` (``svo_infer.sim.merges`` is the merge scenario)."""
    import warnings

    warnings.warn("svo_infer.merges is deprecated; use svo_infer.find_merges", DeprecationWarning, stacklevel=2)
    return find_merges(*args, **kwargs)
