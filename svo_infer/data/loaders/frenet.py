"""World-coordinate tracks (INTERACTION, CommonRoad) into the canonical table: directions,
Frenet frame, lanes, smoothing, neighbours, plausibility. Shared by the two loaders."""

from __future__ import annotations

import logging

import numpy as np
import pandas as pd

from svo_infer.data.lanes import LANE_TABLE_COLUMNS, DirectionRoad, RoadMap
from svo_infer.data.loaders.coverage import travel_directions, trim_to_map
from svo_infer.data.neighbours import assign_neighbours
from svo_infer.data.plausible import check_plausible
from svo_infer.data.roadframe import fit_reference, segment_starts, smooth_frenet, window_frames
from svo_infer.data.schema import DataError, finalize_tracks
from svo_infer.data.smoothline import SMOOTH_REFERENCE_M, smooth_reference

_log = logging.getLogger(__name__)
_MIN_FRAMES = 5
REVERSE_SUFFIX = "_reverse"


def _fmt_xy(x, y):
    return f"({x:.2f}, {y:.2f})"


def stored_speed_check(xy, speed_file, vehicle, frame, dt: float) -> dict:
    """How a file's stored speeds agree with its own positions.

    Parameters
    ----------
    xy : (n, 2) [m] world positions; speed_file : (n,) [m/s] the file's stored speeds (NaN:
        none); vehicle, frame : (n,) — rows sorted by vehicle and frame; dt : [s].

    Returns
    -------
    dict — ``rows`` (rows compared: those with a stored speed and both neighbouring frames of
    the same vehicle), ``median_abs_mps`` and ``p99_abs_mps`` (median and 99th percentile of
    ``|stored - position speed|``), ``median_mps`` (median of ``stored - position speed``);
    the position speed is the central difference ``|p[i+1] - p[i-1]| / (2 dt)``. NaN figures
    when no row can be compared.
    """
    xy = np.asarray(xy, np.float64).reshape(-1, 2)
    v = np.asarray(speed_file, np.float64)
    n = len(v)
    out = {"rows": 0, "median_abs_mps": np.nan, "p99_abs_mps": np.nan, "median_mps": np.nan}
    if n < 3:
        return out
    seg = np.cumsum(np.isin(np.arange(n), segment_starts([vehicle], frame)))
    mid = np.flatnonzero((seg[1:-1] == seg[:-2]) & (seg[1:-1] == seg[2:])) + 1
    implied = np.hypot(*(xy[mid + 1] - xy[mid - 1]).T) / (2.0 * float(dt))
    diff = v[mid] - implied
    diff = diff[np.isfinite(diff)]
    if len(diff):
        out.update(
            rows=int(len(diff)),
            median_abs_mps=float(np.median(np.abs(diff))),
            p99_abs_mps=float(np.quantile(np.abs(diff), 0.99)),
            median_mps=float(np.median(diff)),
        )
    return out


def world_to_canonical(
    raw: pd.DataFrame,
    *,
    source: str,
    fmt: str,
    frame_rate: float,
    lanelets=None,
    map_info: dict | None = None,
    direction: str = "split",
    smooth_s: float = 1.0,
    map_tolerance: float = 1.0,
    map_tolerance_s: float = 0.0,
    lane_width: float = 3.7,
    check: bool = True,
    dropped: dict | None = None,
    smooth_reference_m: float | None = SMOOTH_REFERENCE_M,
    **attrs,
) -> pd.DataFrame:
    """``raw``: one row per vehicle and frame with ``recording, vehicle_id, frame, x, y``
    (world, vehicle centre [m]), ``heading`` [rad], ``length, width`` [m], ``where`` (how
    the source names the row, for messages) and optionally ``speed_file`` [m/s] (the file's
    stored speed: compared with the positions, :func:`stored_speed_check`, in
    ``attrs["road"]["recordings"][name]["stored_velocity"]``; never used). See :func:`svo_infer.data.read_interaction`.

    Directions and map coverage: :mod:`svo_infer.data.loaders.coverage` (``map_tolerance``
    lateral, ``map_tolerance_s`` at the road's ends [m]).

    With a map, each direction's reference line (the left bound of its leftmost lanelets) is
    smoothed (:func:`svo_infer.data.smoothline.smooth_reference`, smoothing length
    ``smooth_reference_m`` [m]; None or 0: the spline through the bound's vertices)."""
    if direction not in ("split", "forward", "error"):
        raise ValueError(f"direction must be 'split', 'forward' or 'error', got {direction!r}")
    dropped = dict(dropped or {})
    raw = raw.sort_values(["recording", "vehicle_id", "frame"], kind="stable").reset_index(
        drop=True
    )
    map_name = (map_info or {}).get("path", "<map>")
    road = RoadMap(lanelets, source=map_name) if lanelets is not None else None
    smoothing: dict = {}
    if road is not None and smooth_reference_m:
        for key, dr in list(road.directions.items()):
            ref, smoothing[key] = smooth_reference(dr.ref.vertices, smooth_reference_m)
            road.directions[key] = DirectionRoad(dr.lanelets, ref)
    dt = 1.0 / float(frame_rate)
    win = window_frames(smooth_s, frame_rate)
    pieces, tables, where_out = [], [], []
    rec_report: dict = {}
    flipped_all: list = []
    n_main = n_rev = 0
    for rec, g in raw.groupby("recording", sort=True):
        rec = str(rec)
        X = g[["x", "y"]].to_numpy(np.float64)
        h = g["heading"].to_numpy(np.float64)
        veh = g["vehicle_id"].to_numpy(np.int64)
        where = g["where"].to_numpy()
        if road is not None:
            seed = road.seed
        else:
            seed, _ = fit_reference(X[:, 0], X[:, 1], heading=h, lane_width=lane_width)
        ss, _ = seed.to_frenet(X)
        c = np.cos(h - seed.heading(ss))
        med = pd.Series(c).groupby(veh).median()
        sign_v = np.where(med.to_numpy() >= 0, 1, -1)
        sign = pd.Series(sign_v, index=med.index).reindex(veh).to_numpy()
        against = (np.sign(c) != sign) & (np.abs(c) > 0.5)
        cnt = pd.Series(against.astype(int)).groupby(veh).transform("sum").to_numpy()
        mixed = np.flatnonzero(against & (cnt >= 3))
        if len(mixed):
            i = int(mixed[0])
            raise DataError(
                f"{source}, {where[i]}: vehicle {veh[i]} travels in both directions (mixed "
                f"directions): heading {np.degrees(h[i]):.0f} deg against the road's "
                f"{np.degrees(seed.heading(ss[i])):.0f} deg at frame {g['frame'].iloc[i]}, while "
                f"most of its track runs the other way ({int(cnt[i])} such row(s)); a track "
                f"must keep one direction of travel (remove or split it)"
            )
        # direction from motion; the heading decides only for vehicles standing still
        sign, flipped = travel_directions(ss, veh, sign)
        if flipped:
            flipped_all += [[rec, int(v)] for v in flipped]
            _log.warning(
                "%s: %d vehicle(s) of recording %s move against their heading (read by their "
                "motion): %s",
                source,
                len(flipped),
                rec,
                ", ".join(map(str, flipped[:10])) + (" ..." if len(flipped) > 10 else ""),
            )
        sign_v = pd.Series(sign).groupby(veh).first().to_numpy()
        n_pos = int((sign_v > 0).sum())
        n_neg = int((sign_v < 0).sum())
        main = 1 if n_pos >= n_neg else -1
        if road is not None and len(road.directions) == 1:
            only = next(iter(road.directions))
            if (sign_v == only).any():  # a map of one direction: its traffic is the main one
                main = only
        for sgn in (main, -main):
            rows = np.flatnonzero(sign == sgn)
            if not len(rows):
                continue
            vids = np.unique(veh[rows])
            name = rec if sgn == main else rec + REVERSE_SUFFIX
            if sgn != main:
                if direction == "error":
                    i = int(rows[0])
                    raise DataError(
                        f"{source}, {where[i]}: vehicle {veh[i]} travels against the recording's main "
                        f"direction ({len(vids)} vehicle(s) do; mixed directions); pass "
                        f"direction='split' to put them in recording {name!r} or 'forward' to drop them"
                    )
                if direction == "forward":
                    dropped["vehicles_against_the_main_direction"] = dropped.get(
                        "vehicles_against_the_main_direction", 0
                    ) + len(vids)
                    dropped["rows_against_the_main_direction"] = dropped.get(
                        "rows_against_the_main_direction", 0
                    ) + len(rows)
                    continue
                n_rev += len(vids)
            else:
                n_main += len(vids)
            sub = g.iloc[rows]
            P = X[rows]
            info: dict = {
                "direction": "main" if sgn == main else "reverse",
                "vehicles": int(len(vids)),
            }
            if road is not None and sgn not in road.directions and sgn != main:
                info["map"] = f"no lanelets in this direction in {map_name}"
            if road is not None and (sgn in road.directions or sgn == main):
                key = sgn  # +1 along the seed, -1 against
                if key not in road.directions:
                    i = int(rows[0])
                    raise DataError(
                        f"{source}, {where[i]}: vehicle {veh[i]} travels "
                        f"{'along' if key > 0 else 'against'} the map's main lanelet chain, but "
                        f"{map_name} has no lanelets in that direction: the map does not cover the tracks"
                    )
                droad = road.directions[key]
                ref = droad.ref
                s, d = ref.to_frenet(P)
                keep, lane, _, cut = trim_to_map(
                    droad,
                    s,
                    d,
                    veh[rows],
                    tol=map_tolerance,
                    s_tol=map_tolerance_s,
                    where=where[rows],
                    xy=P,
                    frames=sub["frame"].to_numpy(),
                    source=source,
                    map_name=map_name,
                )
                for k, v in cut.items():
                    dropped[k] = dropped.get(k, 0) + v
                if not keep.all():
                    rows, sub, P = rows[keep], sub[keep], P[keep]
                    s, d, lane = s[keep], d[keep], lane[keep]
                    info["vehicles"] = int(len(np.unique(veh[rows])))
                if not len(rows):
                    continue
                table = droad.lane_table()
                info["reference"] = "map: left bound of the leftmost lanelets" + (
                    f", smoothed ({smooth_reference_m:g} m)" if key in smoothing else ""
                )
                if key in smoothing:
                    sm_info = smoothing[key]
                    info["reference_smoothing_m"] = sm_info["smoothing_m"]
                    info["reference_max_deviation_m"] = sm_info["max_deviation_m"]
                info["lanelets"] = [int(x) for x in droad.lanelet_ids]
                info["lanelet_lanes"] = {int(k): int(v) for k, v in droad.lane_of.items()}
            else:
                if len(rows) < _MIN_FRAMES:  # too little to fit a frame to
                    dropped["rows_in_segments_shorter_than_5_frames"] = dropped.get(
                        "rows_in_segments_shorter_than_5_frames", 0
                    ) + len(rows)
                    continue
                ref, fit = fit_reference(P[:, 0], P[:, 1], heading=h[rows], lane_width=lane_width)
                s, d = ref.to_frenet(P)
                centres = np.asarray(fit["lane_centres_m"], np.float64)
                lane = 1 + np.argmin(np.abs(d[:, None] - centres[None, :]), axis=1)
                lo, hi = float(min(s.min(), 0.0)) - 50.0, float(max(s.max(), ref.length)) + 50.0
                table = pd.DataFrame(
                    {
                        "lane_id": np.arange(1, len(centres) + 1),
                        "s_start": lo,
                        "s_end": hi,
                        "d_centre": centres,
                        "width": fit["lane_width_m"],
                        "lanelet_id": 0,
                        "through": True,
                    }
                )[LANE_TABLE_COLUMNS]
                info["reference"] = "fitted to the traffic (svo_infer.data.roadframe.fit_reference)"
                info.update(
                    {k: fit[k] for k in ("rms_residual_m", "lane_centres_m", "lane_width_m")}
                )
            if "speed_file" in sub.columns:
                info["stored_velocity"] = stored_speed_check(
                    P,
                    sub["speed_file"].to_numpy(np.float64),
                    veh[rows],
                    sub["frame"].to_numpy(np.int64),
                    dt,
                )
            info["reference_length_m"] = float(ref.length)
            info["reference_xy"] = np.round(ref.vertices, 4).tolist()
            # contiguous segments; shorter than 5 frames: dropped and counted
            fr = sub["frame"].to_numpy(np.int64)
            vv = veh[rows]
            starts = segment_starts([vv], fr)
            lens = np.diff(np.r_[starts, len(fr)])
            keep = np.repeat(lens >= _MIN_FRAMES, lens)
            if (~keep).any():
                dropped["rows_in_segments_shorter_than_5_frames"] = dropped.get(
                    "rows_in_segments_shorter_than_5_frames", 0
                ) + int((~keep).sum())
            if not keep.any():
                continue
            s, d, lane, fr, vv = s[keep], d[keep], lane[keep], fr[keep], vv[keep]
            sub = sub[keep]
            starts = segment_starts([vv], fr)
            sm = smooth_frenet(s, d, starts, win, dt)
            kappa = ref.curvature(s)
            kd = np.abs(kappa * d)
            info["max_abs_kappa_d"] = float(kd.max()) if len(kd) else 0.0
            info["max_abs_kappa"] = float(np.abs(kappa).max()) if len(kd) else 0.0
            info["lanes"] = sorted(int(x) for x in np.unique(lane))
            piece = pd.DataFrame(
                {
                    "recording": name,
                    "vehicle_id": vv,
                    "frame": fr,
                    "t": fr * dt,
                    **sm,
                    "length": sub["length"].to_numpy(np.float64),
                    "width": sub["width"].to_numpy(np.float64),
                    "lane_id": lane.astype(np.int64),
                }
            )
            piece["speed"] = np.hypot(piece["vx"], piece["vy"])
            pieces.append(piece)
            where_out.append(sub["where"].to_numpy())
            table = table.copy()
            table.insert(0, "recording", name)
            tables.append(table)
            rec_report[name] = info
    if not pieces:
        raise DataError(f"{source}: no vehicle track of at least {_MIN_FRAMES} frames")
    df = pd.concat(pieces, ignore_index=True)
    where_all = np.concatenate(where_out)
    lanes = pd.concat(tables, ignore_index=True)
    df = assign_neighbours(df, lane_width=lane_width, only_missing=False, lanes=lanes)
    order = np.lexsort(
        (
            df["frame"].to_numpy(),
            df["vehicle_id"].to_numpy(),
            df["recording"].astype(str).to_numpy(),
        )
    )
    df = df.iloc[order].reset_index(drop=True)
    where_all = where_all[order]
    road_attrs = {
        "reference": "map" if road is not None else "fitted",
        "map": map_info,
        "smooth_s": float(smooth_s),
        "smooth_window_frames": int(win),
        "direction_handling": direction,
        "vehicles_main_direction": int(n_main),
        "vehicles_reverse_direction": int(n_rev),
        "ignored_lanelets": list(road.ignored) if road is not None else [],
        "recordings": rec_report,
    }
    tracks = finalize_tracks(
        df,
        source=source,
        fmt=fmt,
        frame_rate=frame_rate,
        dropped=dropped,
        road=road_attrs,
        lanes={c: lanes[c].tolist() for c in lanes.columns},
        flipped_heading=flipped_all,
        **attrs,
    )
    if check:
        check_plausible(tracks, source=source, where=where_all)
    return tracks
