"""INTERACTION dataset (Zhan et al. 2019): ``vehicle_tracks_NNN.csv`` + a lanelet2 ``.osm`` map.

Source conventions: one row per track and frame, columns
``track_id,frame_id,timestamp_ms,agent_type,x,y,vx,vy,psi_rad,length,width``; metres, m/s,
rad; 10 Hz (``timestamp_ms = 100 * frame_id``); ``x, y`` the vehicle's centre in the map's
local frame (lanelet2 ``UtmProjector`` with origin ``(0, 0)``); ``psi_rad`` the heading.
Track ids restart at 1 in every file, so the recording (``<folder>_<NNN>``) is part of a
vehicle's address: ``windows(tracks, vehicle_id=[("DR_USA_Merging_TR_000", 5)])``.
``pedestrian_tracks_NNN.csv`` (pedestrians and bicycles) are not read: SVO is estimated for
vehicles.

Canonical conversion (:mod:`svo_infer.data.roadframe`, :mod:`svo_infer.data.lanes`):

* the road frame: with the map, ``x`` is the arc length along the road's left edge (left bound
  of the leftmost lanelets, in the direction of travel) and ``y`` the signed offset from it,
  positive to the driver's left; lane ids are the lanelets' lane numbers (1 = leftmost);
  the lane table (``attrs["lanes"]``) gives :func:`~svo_infer.data.neighbours.assign_neighbours`
  the lanes' offsets and widths (lanes that end or merge) and, in column ``through``, whether a
  lane continues to the end of the mapped road (False for on-ramps and acceleration lanes).
  Lanes follow the lanelet graph (successors: shared end points): a vehicle keeps its
  lanelet while it lies inside it, then its successor, so where a ramp's lanelet converges
  into the main lane (the two overlap) a ramp car keeps the ramp's lane id until it leaves
  the ramp lanelet or that lanelet ends. Without the map, a reference line is fitted to the
  traffic (:func:`~svo_infer.data.roadframe.fit_reference`; its RMS residual is in
  ``attrs["road"]["recordings"][rec]["rms_residual_m"]``) and placed at the left edge of the
  leftmost lane, so the frame is the same up to the fit;
* map coverage (:mod:`svo_infer.data.loaders.coverage`): the published tracks begin a few
  metres before the map's first lanelets, so the lanelets at the ends of the mapped road
  extend ``map_tolerance_s`` (10 m) along their end tangents; a row is on the map when a
  lanelet spans its arc length and it lies at most ``map_tolerance`` (1 m) beside it. Rows off
  the map at the start or end of a track are trimmed and counted in ``attrs["dropped"]``
  (``rows_before_the_mapped_road``, ``rows_after_the_mapped_road``,
  ``rows_beside_the_road_at_track_ends``); a row off the map between rows on it, or a vehicle
  with no row on the map (wrong map or origin), is an error naming the file and line;
* directions: a vehicle's direction is that of its motion along the map's seed line (the
  sign of its net displacement, when at least 1 m; else the heading: the sign of the median
  of ``cos(psi - reference heading)``). A vehicle whose heading disagrees with its motion
  throughout (a heading flipped by 180 deg) is read by its motion, listed in
  ``attrs["flipped_heading"]`` (``[recording, id]``) and logged. The recording's main
  direction is the map's when the map models one direction, else the majority's; vehicles
  driving the other way go to recording ``<rec>_reverse`` with their own frame (the map's
  lanelets of that direction, or a reference fitted to them when the map has none;
  ``direction="split"``, default; as HighD's ``drivingDirection == 1``), are dropped and
  counted (``"forward"``) or raise (``"error"``). A vehicle whose heading turns against its
  own direction (|cos| > 0.5) in 3 or more rows is an error (mixed directions);
* kinematics: positions are projected to ``(s, d)`` and smoothed by the cubic
  Savitzky-Golay filter of :func:`~svo_infer.data.roadframe.savgol_segments` (window
  ``smooth_s`` = 1.0 s: drone tracks are far less noisy than NGSIM's); ``vx, vy, ax, ay`` are
  the derivatives of the smoothed ``s, d``. The file's ``vx, vy`` are not used; ``psi_rad``
  only breaks ties of the direction and flags mixed directions. ``t = frame_id / 10``;
* then :func:`~svo_infer.data.neighbours.assign_neighbours`,
  :func:`~svo_infer.data.schema.finalize_tracks` and
  :func:`~svo_infer.data.plausible.check_plausible` (``check=False`` skips it).
"""

from __future__ import annotations

import re
import warnings
from pathlib import Path

import numpy as np
import pandas as pd

from svo_infer.data.lanes import read_lanelet_osm, write_lanelet_osm
from svo_infer.data.loaders.frenet import world_to_canonical
from svo_infer.data.schema import DataError, validate_tracks

__all__ = [
    "read_interaction",
    "write_interaction",
    "INTERACTION_COLUMNS",
    "INTERACTION_PEDESTRIAN_COLUMNS",
    "INTERACTION_AGENT_TYPES",
]

INTERACTION_COLUMNS = (
    "track_id,frame_id,timestamp_ms,agent_type,x,y,vx,vy,psi_rad,length,width".split(",")
)
INTERACTION_PEDESTRIAN_COLUMNS = "track_id,frame_id,timestamp_ms,agent_type,x,y,vx,vy".split(",")
INTERACTION_AGENT_TYPES = ("car", "truck")
_NUMERIC = [c for c in INTERACTION_COLUMNS if c != "agent_type"]


def _recording_name(path: Path) -> str:
    m = re.fullmatch(r"vehicle_tracks_(\w+)", path.stem)
    num = m.group(1) if m else path.stem
    parent = path.parent.name
    return f"{parent}_{num}" if parent else num


def _pedestrian_error(path, why):
    return DataError(
        f"{path}: {why} — pedestrian_tracks_NNN.csv (pedestrians and bicycles) are skipped: SVO "
        f"is estimated for vehicles; pass the vehicle_tracks_NNN.csv of the same recording"
    )


def _read_one(path: Path, recording, other_agents, sort, name_file=False):
    if path.name.startswith("pedestrian_tracks"):
        raise _pedestrian_error(path, "a pedestrian track file")
    try:
        raw = pd.read_csv(path, low_memory=False)
    except pd.errors.EmptyDataError as e:
        raise DataError(f"{path}: empty file") from e
    except (pd.errors.ParserError, UnicodeDecodeError) as e:
        raise DataError(f"{path}: cannot parse as an INTERACTION csv ({e})") from e
    raw.columns = [str(c).strip() for c in raw.columns]
    if set(INTERACTION_PEDESTRIAN_COLUMNS) <= set(raw.columns) and not (
        {"psi_rad", "length", "width"} & set(raw.columns)
    ):
        raise _pedestrian_error(path, "pedestrian columns (no psi_rad, length, width)")
    lines = np.arange(len(raw)) + 2
    validate_tracks(
        raw,
        str(path),
        required=INTERACTION_COLUMNS,
        numeric=_NUMERIC,
        vehicle_col="track_id",
        frame_col="frame_id",
        group_cols=(),
        lines=lines,
        check_order=not sort,
    )
    kind = raw["agent_type"].astype(str).str.strip().str.lower()
    bad = ~kind.isin(INTERACTION_AGENT_TYPES).to_numpy()
    dropped = {}
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        types = sorted(set(kind[bad]))
        if other_agents == "error":
            raise DataError(
                f"{path}, line {lines[i]}, column 'agent_type': unknown agent type "
                f"{raw['agent_type'].iloc[i]!r} (track {raw['track_id'].iloc[i]}; {int(bad.sum())} "
                f"row(s) of type(s) {', '.join(map(repr, types))}); vehicle tracks hold "
                f"{', '.join(INTERACTION_AGENT_TYPES)} — pass other_agents='drop' to leave the others out"
            )
        dropped["rows_of_other_agent_types"] = int(bad.sum())
        dropped["tracks_of_other_agent_types"] = int(raw.loc[bad, "track_id"].nunique())
        raw, lines = raw[~bad].reset_index(drop=True), lines[~bad]
    if not len(raw):
        raise DataError(f"{path}: no car or truck rows")
    frame = raw["frame_id"].to_numpy(np.float64)
    ts = raw["timestamp_ms"].to_numpy(np.float64)
    # frame rate from the timestamps: ms per frame (INTERACTION: 100 ms, 10 Hz)
    key = raw["track_id"].to_numpy()
    same = key[1:] == key[:-1]
    df_ = np.diff(frame)[same]
    dts = np.diff(ts)[same]
    ok = df_ > 0
    ms = float(np.median(dts[ok] / df_[ok])) if ok.any() else 100.0
    if not np.isfinite(ms) or ms <= 0:
        raise DataError(f"{path}: cannot infer the frame rate from 'timestamp_ms' and 'frame_id'")
    ms = float(np.round(ms, 3))
    off = np.median(ts - frame * ms)
    dev = np.abs(ts - frame * ms - off)
    if (dev > 1.0).any():
        i = int(np.flatnonzero(dev > 1.0)[0])
        raise DataError(
            f"{path}, line {lines[i]}, column 'timestamp_ms': {ts[i]:g} ms does not match frame_id "
            f"{int(frame[i])} at {ms:g} ms per frame (expected {frame[i] * ms + off:g}; "
            f"{int((dev > 1.0).sum())} such row(s))"
        )
    for c in ("length", "width"):
        v = raw[c].to_numpy(np.float64)
        if (v <= 0).any():
            i = int(np.flatnonzero(v <= 0)[0])
            raise DataError(
                f"{path}, line {lines[i]}, column {c!r}: vehicle size must be positive, found {v[i]:g}"
            )
    rec = recording or _recording_name(path)
    out = pd.DataFrame(
        {
            "recording": rec,
            "vehicle_id": raw["track_id"].to_numpy(np.float64).astype(np.int64),
            "frame": frame.astype(np.int64),
            "x": raw["x"].to_numpy(np.float64),
            "y": raw["y"].to_numpy(np.float64),
            "heading": raw["psi_rad"].to_numpy(np.float64),
            "length": raw["length"].to_numpy(np.float64),
            "width": raw["width"].to_numpy(np.float64),
            "where": [f"{path.name} line {n}" if name_file else f"line {n}" for n in lines],
        }
    )
    return out, 1000.0 / ms, dropped


def read_interaction(
    tracks_csv,
    map_osm=None,
    *,
    origin=(0.0, 0.0),
    map_backend: str = "auto",
    direction: str = "split",
    smooth_s: float = 1.0,
    map_tolerance: float = 1.0,
    map_tolerance_s: float = 10.0,
    other_agents: str = "error",
    recording: str | None = None,
    sort: bool = False,
    check: bool = True,
) -> pd.DataFrame:
    """Read INTERACTION vehicle tracks into the canonical table.

    Parameters
    ----------
    tracks_csv : a ``vehicle_tracks_NNN.csv``, a list of them (same location and map), or a
        directory (every ``vehicle_tracks_*.csv`` in it, sorted, recordings
        ``<folder>_<NNN>``; ``pedestrian_tracks_*.csv`` are skipped and counted in
        ``attrs["skipped_files"]``, with a warning).
    map_osm : the location's lanelet2 ``.osm`` map, or None (a reference line fitted to the
        traffic; see the module docstring).
    origin : ``(lat0, lon0)`` [deg] of the map's local frame (INTERACTION: ``(0, 0)``).
    map_backend : ``"auto"``, ``"lanelet2"`` or ``"xml"`` (:func:`~svo_infer.data.lanes.read_lanelet_osm`).
    direction : ``"split"``, ``"forward"`` or ``"error"`` — vehicles against the main direction.
    smooth_s : Savitzky-Golay window [s].
    map_tolerance : [m] how far beside the lanelets (laterally) a vehicle centre may lie.
    map_tolerance_s : [m] how far the lanelets at the ends of the mapped road extend along
        their end tangents (published tracks begin some metres before the map's first
        lanelets). Rows off the map at a track's start or end are trimmed and counted in
        ``attrs["dropped"]`` by reason; a row beside the road between rows on it is an error.
    other_agents : ``"error"`` (agent types other than car/truck raise, naming file and line)
        or ``"drop"`` (counted in ``attrs["dropped"]``).
    recording : recording name (one file only; default ``<folder>_<NNN>``).
    sort : rows of a track must be in frame order (else an error) unless ``sort=True``.
    check : run :func:`~svo_infer.data.plausible.check_plausible` on the result.

    Returns
    -------
    The canonical track table at the file's rate (10 Hz); ``attrs``: ``format = "interaction"``,
    ``road`` (reference, map, per recording the direction, the reference's length and
    vertices, lanes, ``max_abs_kappa_d``, the fit's residual), ``lanes`` (the lane table,
    with ``through``), ``dropped`` (rows trimmed at track ends, by reason),
    ``flipped_heading`` (``[recording, id]`` of vehicles read against their heading).

    Raises
    ------
    DataError : missing columns, NaN, duplicate (track, frame), unknown agent types, frames
        out of order, timestamps not matching frames, pedestrian files, a row beside the road
        in the middle of a track, a vehicle entirely off the map, mixed directions, implausible motion — naming the file, line and column.
    """
    if isinstance(tracks_csv, (list, tuple)):
        paths = [Path(p) for p in tracks_csv]
    else:
        paths = [Path(tracks_csv)]
    skipped = []
    if len(paths) == 1 and paths[0].is_dir():
        d = paths[0]
        skipped = sorted(p.name for p in d.glob("pedestrian_tracks_*.csv"))
        paths = sorted(d.glob("vehicle_tracks_*.csv"))
        if not paths:
            raise DataError(f"{d}: no vehicle_tracks_*.csv in this directory")
        if skipped:
            warnings.warn(
                f"read_interaction: skipped {len(skipped)} pedestrian track file(s) in {d} "
                f"({', '.join(skipped[:3])}{' ...' if len(skipped) > 3 else ''}): SVO is estimated for vehicles",
                stacklevel=2,
            )
    for p in paths:
        if not p.exists():
            raise DataError(f"{p}: no such file")
    if recording is not None and len(paths) > 1:
        raise ValueError("read_interaction: recording= names one file; several were given")
    raws, rates, dropped = [], [], {}
    for p in paths:
        r, fr, dr = _read_one(p, recording, other_agents, sort, name_file=len(paths) > 1)
        raws.append(r)
        rates.append(fr)
        for k, v in dr.items():
            dropped[k] = dropped.get(k, 0) + v
    if max(rates) - min(rates) > 1e-6:
        raise DataError(
            f"{', '.join(map(str, paths))}: files of different frame rates {sorted(set(rates))}"
        )
    lanelets = map_info = None
    if map_osm is not None:
        lanelets, map_info = read_lanelet_osm(map_osm, origin=origin, backend=map_backend)
    source = str(paths[0]) if len(paths) == 1 else ";".join(map(str, paths))
    return world_to_canonical(
        pd.concat(raws, ignore_index=True),
        source=source,
        fmt="interaction",
        frame_rate=rates[0],
        lanelets=lanelets,
        map_info=map_info,
        direction=direction,
        smooth_s=smooth_s,
        map_tolerance=map_tolerance,
        map_tolerance_s=map_tolerance_s,
        check=check,
        dropped=dropped,
        skipped_files=skipped,
    )


def write_interaction(
    tracks_world: pd.DataFrame, csv_path, osm_path=None, lanelets=None, *, origin=(0.0, 0.0)
):
    """Write world-coordinate tracks as an INTERACTION ``vehicle_tracks_NNN.csv`` (and the map).

    Parameters
    ----------
    tracks_world : one row per vehicle and frame with ``vehicle_id, frame, t`` [s], ``x, y``
        (centre, world [m]), ``vx, vy`` [m/s], ``psi`` [rad], ``length, width`` [m] and
        optionally ``agent_type`` (default ``"car"``, ``"truck"`` above 6 m); e.g.
        :func:`svo_infer.sim.curved.to_world`. One recording.
    csv_path : the csv to write (named ``vehicle_tracks_NNN.csv`` in the real layout).
    osm_path, lanelets : with both, the lanelets are written as a lanelet2 map
        (:func:`~svo_infer.data.lanes.write_lanelet_osm` with ``origin``).

    ``track_id = vehicle_id``, ``frame_id = frame``, ``timestamp_ms = round(1000 t)``; floats
    with 3 decimals (mm), as the dataset. Returns ``(csv_path, osm_path or None)``.
    """
    t = tracks_world
    if "recording" in t.columns and t["recording"].nunique() > 1:
        raise ValueError("write_interaction: one recording per file (track ids restart in each)")
    t = t.sort_values(["vehicle_id", "frame"], kind="stable")
    agent = (
        t["agent_type"]
        if "agent_type" in t.columns
        else np.where(t["length"] > 6.0, "truck", "car")
    )
    out = pd.DataFrame(
        {
            "track_id": t["vehicle_id"].to_numpy(np.int64),
            "frame_id": t["frame"].to_numpy(np.int64),
            "timestamp_ms": np.rint(t["t"].to_numpy(np.float64) * 1000.0).astype(np.int64),
            "agent_type": np.asarray(agent),
            "x": t["x"].to_numpy(np.float64),
            "y": t["y"].to_numpy(np.float64),
            "vx": t["vx"].to_numpy(np.float64),
            "vy": t["vy"].to_numpy(np.float64),
            "psi_rad": t["psi"].to_numpy(np.float64),
            "length": t["length"].to_numpy(np.float64),
            "width": t["width"].to_numpy(np.float64),
        }
    )[INTERACTION_COLUMNS]
    csv_path = Path(csv_path)
    csv_path.parent.mkdir(parents=True, exist_ok=True)
    out.to_csv(csv_path, index=False, float_format="%.3f")
    osm = None
    if osm_path is not None and lanelets is not None:
        osm = write_lanelet_osm(lanelets, osm_path, origin=origin)
    return csv_path, osm
