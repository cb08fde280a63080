"""Merge events in a canonical track table: who merged, who was the lag vehicle, who went first.

:func:`find_merges` finds every crossing of a lane boundary INTO a through lane (on-ramp
merges: from a lane that ends into the carriageway; lane changes: between through lanes) and,
for each, the through-lane vehicle whose order relative to the merging vehicle was at stake.

Definitions (all distances along ``x``, centre to centre, in metres; times in seconds):

* **through lanes**: the lanes of the through carriageway. From the map's lane table
  (``tracks.attrs["lanes"]``: INTERACTION with its ``.osm``, CommonRoad, the simulator's
  :func:`svo_infer.sim.merges.merge_pairs`) when it has a boolean column ``through`` (per
  piece: False for a lane that ends, e.g. an on-ramp); without that column, a lane is through
  at ``x`` unless it ends within ``ramp_m`` (200 m) ahead of ``x`` (where it ends: from the
  table's pieces of that lane number); without any lane table, the same rule with the end
  taken from the data: the furthest ``x`` at which any vehicle of the recording is seen in
  the lane, if the road (any lane) is seen to continue at least ``ramp_m`` beyond it (a lane
  nobody drives on further looks as if it ended).
* **merging vehicle M** and **crossing**: M's ``lane_id`` goes from ``from_lane`` to an
  adjacent ``to_lane`` (``|to − from| = 1``, both known: ``lane_id ≥ 1``); M is in
  ``from_lane`` for at least ``min_dwell_s`` before and in ``to_lane`` for at least
  ``min_dwell_s`` after (runs observed at every frame), with at most ``min_dwell_s`` of
  flicker between the two lanes in between (a centre on the boundary); ``to_lane`` is a
  through lane at M's position; and M's centre moves across the boundary (the lateral rule
  below). ``lane_id`` is the lane holding the vehicle's centre in every loader, so
  ``t_cross``, the first frame from which M stays in ``to_lane``, is when M's centre crosses
  the lane boundary. A change into a lane that is not through (onto a ramp) is no merge.
* **lateral rule**: M's move towards ``to_lane``, ``lateral_m = (y_after − y_before) ·
  sign(c_to − c_from)`` [m], from the first frame of its last ``min_dwell_s`` in
  ``from_lane`` to the last frame of its first ``min_dwell_s`` in ``to_lane``, must reach
  ``lateral_need_m = clip(lateral_slope · Δx, min_lateral_frac · w, max_lateral_frac · w)``,
  ``Δx`` [m] the distance M travels over those frames. Lane centres ``c`` at M's ``x`` and the
  width ``w`` (``lane_width``, the target lane's): the lane table's ``d_centre`` and
  ``width``; without a table, ``c`` is the median of the lane's vehicles' median ``y`` and
  ``w = |c_to − c_from|`` (clipped to 2.5–5 m) where both lanes hold at least 5 vehicles,
  else 3.7 m; the direction is not checked where the centres are unknown. Defaults 0.02,
  0.1, 0.4: with 3.7 m lanes and 1 s dwells at 10 Hz (1.9 s of travel), 0.37 m up to
  9.7 m/s, 0.46 m at 12 m/s, 1.14 m at 30 m/s, at most 1.48 m. Why: a renumbering (same
  ``y``, new number) moves by the position noise (centimetres) and a centre hovering on a
  boundary by tenths of a metre — the floor, a tenth of a lane width, rejects both; a lane
  change keeps a small heading, so its lateral motion over a fixed time scales with speed:
  a cut-in at 1–3 m/s moves 0.6–1 m in ±1 s, which the fixed 1.5 m of earlier releases
  (``min_lateral_m``, still accepted) rejected, while at highway speed a car drifting along
  a boundary at a heading under 1.15° (the slope) moves as much and is no lane change. The
  direction check keeps a renumbering during a drift away from the target lane out.
* **kind**: ``"on_ramp"`` when ``from_lane`` is not a through lane at M's position at the
  crossing, else ``"lane_change"``. ``lane_end``: where ``from_lane`` ends ahead of M.
* **lag vehicle F** (the interaction partner): the candidates are the vehicles labelled
  ``to_lane`` at the crossing that are themselves in a through lane: with a lane table, the
  piece holding the vehicle's centre (``|y − d_centre| ≤ width/2``; the one it lies deepest
  in) must be through, so that a ramp car ahead that carries the target lane's number (a
  ramp lanelet numbered as the lane it tapers into) and has yet to merge is no partner;
  without a table, every vehicle labelled ``to_lane``. Of them, the nearest ahead of M
  (``lead``) and the nearest at or behind M (``lag``), each within ``distance`` (40 m); F is
  the one of the two that came closest to M over the ``ref_s`` (3 s) before the crossing —
  the vehicle beside which M had to sort out the order; the other one is ``other_id``.
  Taking the vehicle behind M at the crossing, literally, would make the outcome the same
  ("yield") for every event.
* **outcome**: ``"yield"`` when F is behind M at the crossing (F let M in ahead of it),
  ``"merge_behind"`` when F is ahead (M merged behind F), ``"none"`` when no through-lane
  vehicle of ``to_lane`` lies within ``distance`` (``lag_id = 0``).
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

__all__ = ["find_merges", "merges", "bare_table", "EVENT_COLUMNS", "OUTCOMES"]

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
    "lateral_m",
    "lateral_need_m",
    "lane_width",
]
REJECT_REASONS = ("not_adjacent", "long_flicker", "lateral", "into_non_through", "short_runs")
DEFAULT_LANE_WIDTH = 3.7  # [m] where neither a lane table nor the data give one
MIN_LANE_VEHICLES = 5  # vehicles in each of two lanes to take a width from their centres


_SMALL_ATTRS = ("source", "format", "frame_rate", "source_frame_rate", "frame_step", "dropped",
                "smooth_s", "sim_dt")  # (the last two decide resample's anti-alias: resample.band_limited)


def bare_table(tracks: pd.DataFrame) -> pd.DataFrame:
    """The table (not copied) with only its small ``attrs`` (``source, format, frame_rate,
    source_frame_rate, frame_step, dropped, smooth_s, sim_dt``): pandas deep-copies ``attrs`` on every
    operation, and a map loader's (reference vertices, lane tables) make that cost seconds."""
    out = pd.DataFrame(tracks, copy=False)
    out.attrs = {k: tracks.attrs[k] for k in _SMALL_ATTRS if k in tracks.attrs}
    return out


def _recording_table(tracks: pd.DataFrame, rec: str):
    """The rows of ``attrs["lanes"]`` (dict of columns or DataFrame) for recording ``rec``, or
    None without any."""
    lanes = tracks.attrs.get("lanes")
    if lanes is None or len(lanes) == 0:
        return None
    table = pd.DataFrame(lanes)
    if not len(table):
        return None
    for c in ("lane_id", "s_start", "s_end", "d_centre", "width"):
        if c not in table.columns:
            raise ValueError(f"find_merges: the lane table (attrs['lanes']) has no column {c!r}")
    if "recording" in table.columns:
        table = table[table["recording"].astype(str) == rec]
    return table.reset_index(drop=True) if len(table) else None


def _ends_of_table(table: pd.DataFrame):
    """``(lane, x) -> x where that lane ends ahead of x`` [m] (inf: it continues; nan:
    unknown), following the lane's pieces that join within 1 m."""
    road_end = float(table["s_end"].max())
    pieces = {
        int(k): (t["s_start"].to_numpy(np.float64), t["s_end"].to_numpy(np.float64))
        for k, t in table.sort_values("s_start", kind="stable").groupby("lane_id")
    }

    def end(lane, x):
        if int(lane) not in pieces:
            return np.nan
        a, b = pieces[int(lane)]
        inside = np.flatnonzero((a <= x + 1.0) & (b >= x - 1.0))
        if not len(inside):
            return np.nan
        e = b[inside].max()
        for s0, s1 in zip(a, b, strict=True):  # follow pieces that join (within 1 m)
            if s0 <= e + 1.0 and s1 > e:
                e = s1
        return np.inf if e >= road_end - 1.0 else float(e)

    return end


def _lane_ends(tracks: pd.DataFrame, rec: str):
    """:func:`_ends_of_table` of the recording's lane table, or None without one."""
    table = _recording_table(tracks, rec)
    return None if table is None else _ends_of_table(table)


def _lane_ends_from_data(g: pd.DataFrame, ramp_m: float):
    road_end = float(g["x"].max())
    last = g.groupby("lane_id")["x"].max()

    def end(lane, x):
        e = float(last.get(lane, np.nan))
        return e if road_end - e >= ramp_m else np.inf

    return end


class _Lanes:
    """Lane centres, widths and through-ness of one recording, from its lane table or its data
    (module docstring, "through lanes")."""

    def __init__(self, tracks, rec, g, ramp_m):
        self.ramp_m = float(ramp_m)
        table = _recording_table(tracks, rec)
        self.table = table
        if table is None:
            self.rule = "lane_end_from_data"
            self.end = _lane_ends_from_data(g, ramp_m)
            # each lane's centre: the median of its vehicles' median y; its width from the
            # centres only where both lanes hold enough vehicles
            per = g.groupby(["lane_id", "vehicle_id"])["y"].median().groupby(level=0)
            self.centres = {int(k): float(v) for k, v in per.median().items()}
            self.counts = {int(k): int(v) for k, v in per.size().items()}
            return
        self.end = _ends_of_table(table)
        self.lane = table["lane_id"].to_numpy(np.int64)
        self.s0 = table["s_start"].to_numpy(np.float64)
        self.s1 = table["s_end"].to_numpy(np.float64)
        self.d = table["d_centre"].to_numpy(np.float64)
        self.w = table["width"].to_numpy(np.float64)
        self.through_col = None
        self.rule = "lane_end_from_table"
        if "through" in table.columns:
            th = table["through"]
            known = th.notna().to_numpy()
            bad = [v for v in th[known] if not isinstance(v, (bool, np.bool_))]
            if bad:
                raise ValueError(
                    f"find_merges: the lane table's column 'through' must be boolean, found "
                    f"{bad[0]!r} (recording {rec})"
                )
            self.through_col = np.where(known, th.to_numpy(object), None)
            self.rule = "through_column"

    def _piece(self, lane, x, y):
        """Row of the table for ``lane`` at ``x`` (nearest piece along the road when none
        covers ``x``; of several, the one whose centre is nearest ``y``), or -1."""
        rows = np.flatnonzero(self.lane == int(lane))
        if not len(rows):
            return -1
        gap = np.maximum(self.s0[rows] - x, x - self.s1[rows])
        cov = gap <= 1.0
        rows = rows[cov] if cov.any() else rows[gap <= gap.min() + 1e-9]
        return int(rows[np.argmin(np.abs(self.d[rows] - y))])

    def centre_width(self, lane, x, y):
        """(centre [m], width [m]) of ``lane`` at ``x`` (NaN where unknown)."""
        if self.table is None:
            return self.centres.get(int(lane), np.nan), np.nan
        j = self._piece(lane, x, y)
        return (np.nan, np.nan) if j < 0 else (float(self.d[j]), float(self.w[j]))

    def observed_width(self, a, b):
        """Without a lane table, ``|c_a - c_b|`` [m] where both lanes hold at least
        :data:`MIN_LANE_VEHICLES` vehicles, clipped to 2.5-5 m; else
        :data:`DEFAULT_LANE_WIDTH`."""
        if self.table is not None:
            return DEFAULT_LANE_WIDTH
        n = min(self.counts.get(int(a), 0), self.counts.get(int(b), 0))
        w = abs(self.centres.get(int(a), np.nan) - self.centres.get(int(b), np.nan))
        if n < MIN_LANE_VEHICLES or not np.isfinite(w):
            return DEFAULT_LANE_WIDTH
        return float(np.clip(w, 2.5, 5.0))

    def _through_by_end(self, lane, x):
        e = self.end(lane, x)
        return not (np.isfinite(e) and e - x <= self.ramp_m)

    def through(self, lane, x, y):
        """Whether ``lane`` (the piece nearest ``y``) is a through lane at ``x``."""
        if self.table is None or self.through_col is None:
            return self._through_by_end(lane, x)
        j = self._piece(lane, x, y)
        if j < 0 or self.through_col[j] is None:
            return self._through_by_end(lane, x)
        return bool(self.through_col[j])

    def holds_through(self, lane, x, y):
        """Whether a vehicle labelled ``lane`` at ``(x, y)`` is in a through lane: the lane
        table's piece holding its centre (deepest inside) decides; without one, its label."""
        if self.table is None:
            return self._through_by_end(lane, x)
        cov = (self.s0 <= x + 1.0) & (self.s1 >= x - 1.0)
        margin = np.where(cov, 0.5 * self.w - np.abs(y - self.d), -np.inf)
        j = int(np.argmax(margin)) if len(margin) else -1
        if j < 0 or margin[j] < 0:
            return self.through(lane, x, y)
        if self.through_col is None or self.through_col[j] is None:
            return self._through_by_end(int(self.lane[j]), x)
        return bool(self.through_col[j])


def find_merges(
    tracks: pd.DataFrame,
    *,
    distance: float = 40.0,
    ref_s: float = 3.0,
    min_dwell_s: float = 1.0,
    min_lateral_m: float | None = None,
    min_lateral_frac: float = 0.1,
    max_lateral_frac: float = 0.4,
    lateral_slope: float = 0.02,
    ramp_m: float = 200.0,
) -> pd.DataFrame:
    """On-ramp merges and lane changes into through lanes of a canonical track table
    (module docstring).

    Parameters
    ----------
    tracks : canonical track table (any frame rate; :mod:`svo_infer.data.schema`); its
        ``attrs["lanes"]`` (lane table, optional column ``through``) is used when present.
    distance : [m] longitudinal centre distance within which M and F interact (the
        interaction start is the first frame they are this close; partners further away at
        the crossing do not count).
    ref_s : [s] look-back before the crossing over which the lag vehicle is chosen.
    min_dwell_s : [s] time in the old lane before, and the new lane after, a lane change
        (and the longest flicker between the two allowed in between).
    min_lateral_m : [m] None (default): the lateral rule (module docstring); a number: the
        rule of earlier releases (1.5), ``|y_after − y_before| ≥ min_lateral_m``, direction
        unchecked.
    min_lateral_frac, max_lateral_frac : the lateral rule's floor and cap, in lane widths.
    lateral_slope : the lateral rule's move per metre travelled [m/m].
    ramp_m : [m] without a ``through`` column, a lane that ends within this distance ahead
        is not a through lane.

    Returns
    -------
    DataFrame, one row per merge, columns :data:`EVENT_COLUMNS`: ``recording,
    merging_id, lag_id`` (0: none), ``other_id`` (the other through-lane vehicle bracketing
    M at the crossing, 0: none), ``kind`` (``"on_ramp"``/``"lane_change"``), ``from_lane,
    to_lane``, ``frame_start, frame_cross`` (the table's frame numbers), ``t_start, t_cross,
    duration_s`` [s], ``dx_start, dx_cross`` [m], ``dv_start, dv_cross`` [m/s] (M minus F),
    ``outcome`` (:data:`OUTCOMES`), ``yielded`` (boolean; NA without a partner),
    ``start_censored``, ``lane_end`` [m] (where ``from_lane`` ends ahead of M; inf: it
    continues; NaN: unknown), ``lateral_m``, ``lateral_need_m``, ``lane_width`` [m] (the
    lateral rule's move, threshold and width). Sorted by recording and crossing time.
    ``attrs``: the options; ``rejected``: candidate crossings (two runs of ``min_dwell_s``
    in different lanes) that are no merge, by reason — ``not_adjacent``, ``long_flicker``
    (more than ``min_dwell_s`` between the runs, or other lanes), ``lateral``,
    ``into_non_through`` — and ``short_runs``, lane-id changes that belong to no candidate
    (runs shorter than ``min_dwell_s``: flicker, hovering on a boundary, track ends);
    ``partners_not_through``
    (target-lane vehicles passed over as not in a through lane), ``through_rule`` (per
    recording: ``through_column``, ``lane_end_from_table`` or ``lane_end_from_data``).
    """
    for c in ("recording", "vehicle_id", "frame", "t", "x", "y", "vx", "lane_id"):
        if c not in tracks.columns:
            raise ValueError(
                f"find_merges: the track table has no column {c!r} (a canonical table is needed)"
            )
    if min_lateral_m is None and not 0.0 <= min_lateral_frac <= max_lateral_frac:
        raise ValueError(
            f"find_merges: need 0 <= min_lateral_frac <= max_lateral_frac, found "
            f"{min_lateral_frac}, {max_lateral_frac}"
        )
    fr = float(tracks.attrs.get("frame_rate", 0.0)) or float(
        1.0 / np.median(np.diff(np.unique(tracks["t"].to_numpy())))
    )
    dwell = max(1, int(round(min_dwell_s * fr)))
    n_ref = max(1, int(round(ref_s * fr)))
    rows = []
    rejected = dict.fromkeys(REJECT_REASONS, 0)
    partners_out = [0]
    rules = {}
    bare = bare_table(tracks)
    for rec, g in bare.groupby("recording", sort=True):
        rec = str(rec)
        g = g.sort_values(["vehicle_id", "frame"], kind="stable")
        lanes = _Lanes(tracks, rec, g, ramp_m)
        rules[rec] = lanes.rule
        by_frame = {f: d for f, d in g.groupby("frame", sort=False)}
        by_veh = {int(v): d.set_index("frame") for v, d in g.groupby("vehicle_id", sort=False)}
        step = _frame_step(g)
        for vid, d in by_veh.items():
            lane = d["lane_id"].to_numpy()
            frames = d.index.to_numpy()
            x, y = d["x"].to_numpy(np.float64), d["y"].to_numpy(np.float64)
            for p, q, reason in _crossings(lane, frames, step, dwell, rejected):
                if reason:
                    rejected[reason] += 1
                    continue
                a, b = int(lane[p]), int(lane[q])
                lo, hi = p - dwell + 1, q + dwell - 1  # the dwell windows' outer frames
                ca, _ = lanes.centre_width(a, x[q], y[p])
                cb, wb = lanes.centre_width(b, x[q], y[q])
                sign = np.sign(cb - ca) if np.isfinite(cb - ca) else 0.0
                if min_lateral_m is not None:
                    move, need, w = abs(y[hi] - y[lo]), float(min_lateral_m), wb
                else:
                    move = (y[hi] - y[lo]) * sign if sign else abs(y[hi] - y[lo])
                    w = wb if np.isfinite(wb) and wb > 0 else lanes.observed_width(a, b)
                    need = float(
                        np.clip(
                            lateral_slope * abs(x[hi] - x[lo]),
                            min_lateral_frac * w,
                            max_lateral_frac * w,
                        )
                    )
                if move < need:
                    rejected["lateral"] += 1
                    continue
                if not lanes.through(b, x[q], y[q]):
                    rejected["into_non_through"] += 1
                    continue
                ev = _event(
                    rec, vid, d, p, q, a, b, by_frame, by_veh, distance, n_ref, step, lanes,
                    partners_out,
                )
                ev.update(lateral_m=float(move), lateral_need_m=need, lane_width=float(w))
                rows.append(ev)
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
        "min_lateral_m": None if min_lateral_m is None else float(min_lateral_m),
        "min_lateral_frac": float(min_lateral_frac),
        "max_lateral_frac": float(max_lateral_frac),
        "lateral_slope": float(lateral_slope),
        "ramp_m": float(ramp_m),
        "source": tracks.attrs.get("source", ""),
        "frame_rate": fr,
        "rejected": rejected,
        "partners_not_through": int(partners_out[0]),
        "through_rule": rules,
    }
    return out


def _crossings(lane, frames, step, dwell, rejected):
    """Candidate crossings of one track: ``(p, q, reason)`` — ``p`` the last index of a run of
    at least ``dwell`` frames in one lane, ``q`` the first index of the next such run, in
    another lane, with at most ``dwell`` frames flickering between the two in between, all
    at ``step``; ``reason`` None, ``"not_adjacent"`` or ``"long_flicker"``. Lane-id changes
    that belong to no candidate are counted in ``rejected["short_runs"]``."""
    n = len(lane)
    if n < 2:
        return []
    same_step = np.diff(frames) == step
    changes = (lane[1:] != lane[:-1]) & same_step  # change between index j and j + 1
    brk = np.flatnonzero((lane[1:] != lane[:-1]) | ~same_step) + 1
    starts = np.r_[0, brk]
    ends = np.r_[brk, n] - 1  # inclusive
    long = (ends - starts + 1) >= dwell
    out = []
    used = 0
    k, runs = 0, len(starts)
    while k < runs:
        if not long[k]:
            k += 1
            continue
        m = k + 1
        while m < runs and not long[m]:
            m += 1
        if m >= runs:
            break
        p, q = int(ends[k]), int(starts[m])
        a, b = int(lane[p]), int(lane[q])
        if a == b or not same_step[p:q].all():
            k = m  # hovering on a boundary and back, or a gap in the observation
            continue
        used += int(changes[p:q].sum())
        between = lane[p + 1 : q]
        if abs(b - a) != 1 or min(a, b) < 1:
            out.append((p, q, "not_adjacent"))
        elif len(between) > dwell or not np.isin(between, (a, b)).all():
            out.append((p, q, "long_flicker"))
        else:
            out.append((p, q, None))
        k = m
    rejected["short_runs"] += int(changes.sum()) - used
    return out


def _frame_step(g):
    """The step between consecutive frame numbers of a track (1, or 2/5 after resampling)."""
    d = np.diff(g["frame"].to_numpy())
    same = g["vehicle_id"].to_numpy()[1:] == g["vehicle_id"].to_numpy()[:-1]
    d = d[same & (d > 0)]
    return int(np.min(d)) if len(d) else 1


def _event(rec, vid, d, p, i, a, b, by_frame, by_veh, distance, n_ref, step, lanes, partners_out):
    frames = d.index.to_numpy()
    fc = int(frames[i])
    xm = float(d["x"].iloc[i])
    at = by_frame[fc]
    tl = at[(at["lane_id"] == b) & (at["vehicle_id"] != vid)]
    if len(tl):  # only vehicles that are themselves in a through lane
        keep = np.array(
            [lanes.holds_through(b, float(u), float(v)) for u, v in zip(tl["x"], tl["y"], strict=True)]
        )
        partners_out[0] += int((~keep).sum())
        tl = tl[keep]
    dx = tl["x"].to_numpy() - xm
    cands = []
    ahead = np.flatnonzero((dx > 0) & (dx <= distance))
    if len(ahead):
        cands.append(int(tl["vehicle_id"].to_numpy()[ahead[np.argmin(dx[ahead])]]))
    behind = np.flatnonzero((dx <= 0) & (dx >= -distance))
    if len(behind):
        cands.append(int(tl["vehicle_id"].to_numpy()[behind[np.argmax(dx[behind])]]))
    lane_end = lanes.end(a, xm)
    kind = "lane_change" if lanes.through(a, xm, float(d["y"].iloc[p])) else "on_ramp"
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

    warnings.warn(
        "svo_infer.merges is deprecated; use svo_infer.find_merges", DeprecationWarning, stacklevel=2
    )
    return find_merges(*args, **kwargs)
