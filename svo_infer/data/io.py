"""Format detection (:func:`read_tracks`) and summaries (:func:`describe`) for
``svo-infer data inspect``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from svo_infer.data.loaders.cspmat import read_csp_mat
from svo_infer.data.loaders.highd import HIGHD_TRACK_COLUMNS, read_highd
from svo_infer.data.loaders.interaction import INTERACTION_COLUMNS, read_interaction
from svo_infer.data.loaders.ngsim import NGSIM_COLUMNS, read_ngsim
from svo_infer.data.schema import DataError

__all__ = ["read_tracks", "describe", "format_description"]

_NGSIM_KEYS = {"vehicle_id", "frame_id", "local_x", "local_y", "v_length", "v_width", "lane_id"}
_HIGHD_KEYS = {"frame", "id", "x", "y", "width", "height", "xvelocity", "yvelocity"}
_INTERACTION_KEYS = {"track_id", "frame_id", "timestamp_ms", "agent_type", "psi_rad"}


def _neither(path, found):
    return DataError(
        f"{path} is neither NGSIM, HighD nor a conv-social-pooling .mat: found columns "
        f"{found}; expected NGSIM ({', '.join(NGSIM_COLUMNS[:6])}, ...), HighD NN_tracks.csv "
        f"({', '.join(HIGHD_TRACK_COLUMNS[:6])}, ...), INTERACTION vehicle_tracks_NNN.csv "
        f"({', '.join(INTERACTION_COLUMNS[:5])}, ...), a CommonRoad scenario (.xml) or a .mat "
        f"with 'traj' and 'tracks'"
    )


_TRACK_SUFFIXES = {".csv", ".txt", ".xml", ".mat"}


def _location_files(folder: Path) -> Path:
    """``folder`` checked as an INTERACTION location (see :func:`read_tracks`)."""
    files = sorted(p for p in folder.iterdir() if p.is_file() and not p.name.startswith("."))
    tracks = [p for p in files if p.suffix.lower() in _TRACK_SUFFIXES]
    if not tracks:
        raise DataError(
            f"{folder}: an empty folder (no track files: expected INTERACTION "
            f"vehicle_tracks_NNN.csv; found {len(files)} other file(s)"
            f"{': ' + ', '.join(p.name for p in files[:5]) if files else ''})"
        )
    inter = [p for p in tracks if p.name.startswith(("vehicle_tracks_", "pedestrian_tracks_"))]
    other = [p for p in tracks if p not in inter]
    if other:
        kinds = "INTERACTION vehicle_tracks_NNN.csv and " if inter else ""
        raise DataError(
            f"{folder}: mixed formats: {kinds}{len(other)} other track file(s) "
            f"({', '.join(p.name for p in other[:5])}{' ...' if len(other) > 5 else ''}); a "
            f"folder is read as one INTERACTION location (vehicle_tracks_NNN.csv only) — pass "
            f"the files one by one, or move the others out"
        )
    return folder


def read_tracks(path, map_osm=None, **kwargs) -> pd.DataFrame:
    """Read NGSIM (``.txt``/``.csv``), HighD (``NN_tracks.csv``), INTERACTION
    (``vehicle_tracks_NNN.csv``, optionally with its lanelet2 map ``map_osm``), CommonRoad
    (``.xml``) or a conv-social-pooling ``.mat``, detected from the name and the columns;
    keyword arguments go to the reader.

    A folder is read as one INTERACTION location: every ``vehicle_tracks_*.csv`` in it,
    sorted, recordings ``<folder>_<NNN>`` (vehicles keyed by ``(recording, vehicle_id)``;
    ``pedestrian_tracks_*.csv`` skipped, files other than tracks — ``.osm``, ``.md`` — ignored).
    An empty folder, or one holding track files of another format (``.csv``, ``.txt``,
    ``.xml``, ``.mat``) beside them, is an error naming them."""
    path = Path(path)
    if not path.exists():
        raise DataError(f"{path}: no such file")
    if path.is_dir():
        return read_interaction(_location_files(path), map_osm, **kwargs)
    suffix = path.suffix.lower()
    if map_osm is not None:
        if suffix != ".csv":
            raise DataError(f"{path}: map_osm is for INTERACTION vehicle_tracks_NNN.csv files")
        kwargs["map_osm"] = map_osm
    if suffix == ".osm":
        raise DataError(
            f"{path} is a lanelet2 map, not tracks: pass the vehicle_tracks_NNN.csv and this map "
            f"as map_osm"
        )
    if suffix == ".xml":
        from svo_infer.data.loaders.commonroad import read_commonroad

        return read_commonroad(path, **kwargs)
    if suffix == ".mat":
        return read_csp_mat(path, **kwargs)
    try:
        if suffix == ".csv":
            head = pd.read_csv(path, nrows=5)
            cols = [str(c).strip().lower() for c in head.columns]
            if (
                path.name.startswith(("vehicle_tracks", "pedestrian_tracks"))
                or len(_INTERACTION_KEYS & set(cols)) >= 3
            ):
                return read_interaction(path, **kwargs)
            if map_osm is not None:
                raise DataError(f"{path}: map_osm is for INTERACTION vehicle_tracks_NNN.csv files")
            # most of a format's key columns present: that format's reader names what is missing
            if len(_HIGHD_KEYS & set(cols)) >= 4 and path.name.endswith("_tracks.csv"):
                return read_highd(path, **kwargs)
            if len(_NGSIM_KEYS & set(cols)) >= 4:
                return read_ngsim(path, **kwargs)
            raise _neither(path, list(head.columns))
        head = pd.read_csv(path, sep=r"\s+", header=None, nrows=5, comment="#")
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as e:
        raise DataError(
            f"{path} is neither NGSIM, HighD nor a conv-social-pooling .mat: cannot parse ({e})"
        ) from e
    numeric = all(pd.api.types.is_numeric_dtype(head[c]) for c in head.columns)
    if head.shape[1] == len(NGSIM_COLUMNS) and numeric:
        return read_ngsim(path, **kwargs)
    raise _neither(
        path,
        f"{head.shape[1]} whitespace-separated column(s)"
        + ("" if numeric else ", not all numeric"),
    )


#: [m/s] median |stored - position speed| above which a file's stored velocities are said to
#: disagree with its positions (central differences at 10 Hz agree to ~0.03 m/s on real data)
STORED_VELOCITY_DISAGREES_MPS = 0.1


def describe(tracks: pd.DataFrame) -> dict:
    """What a canonical table holds: per recording vehicles, rows, duration, lanes (and, for
    loaders that compare them, how the file's stored velocities agree with its positions:
    ``stored_velocity``); the frame rate, the format and what the loader dropped (and why)."""
    fr = float(tracks.attrs.get("frame_rate", np.nan))
    road_recs = (tracks.attrs.get("road") or {}).get("recordings", {})
    recs = {}
    for name, g in tracks.groupby("recording", sort=True):
        recs[str(name)] = {
            "vehicles": int(g["vehicle_id"].nunique()),
            "rows": int(len(g)),
            "duration_s": float(g["t"].max() - g["t"].min() + 1.0 / fr) if len(g) else 0.0,
            "lanes": sorted(int(v) for v in g["lane_id"].unique()),
            "mean_speed_mps": float(g["speed"].mean()),
        }
        sv = (road_recs.get(str(name)) or {}).get("stored_velocity")
        if sv:
            recs[str(name)]["stored_velocity"] = dict(sv)
    return {
        "source": tracks.attrs.get("source", ""),
        "format": tracks.attrs.get("format", ""),
        "frame_rate_hz": fr,
        "recordings": recs,
        "vehicles": int(tracks.groupby(["recording", "vehicle_id"]).ngroups),
        "rows": int(len(tracks)),
        "dropped": dict(tracks.attrs.get("dropped", {})),
        "filled": dict(tracks.attrs.get("filled", {})),
        "road": _road_summary(tracks.attrs.get("road")),
        "flipped_heading": [list(x) for x in tracks.attrs.get("flipped_heading", [])],
    }


def _stored_velocity_line(name, sv) -> str:
    """One sentence on a recording's stored velocities against its positions."""
    if not sv.get("rows"):
        return f"  stored velocity {name}: no row to compare with the positions"
    med, p99, signed = sv["median_abs_mps"], sv["p99_abs_mps"], sv["median_mps"]
    figures = (
        f"|stored - position speed| median {med:.2f} m/s, p99 {p99:.2f} m/s over {sv['rows']} "
        f"rows (position speed: central differences of the file's positions)"
    )
    if med > STORED_VELOCITY_DISAGREES_MPS:
        return (
            f"  stored velocity {name}: DISAGREES with the file's own positions — {figures}; "
            f"stored speeds are {'higher' if signed > 0 else 'lower'} by a median "
            f"{abs(signed):.2f} m/s. Not used: speeds here come from the positions"
        )
    return f"  stored velocity {name}: agrees with the positions — {figures}"


def _road_summary(road):
    """The road frame of the INTERACTION / CommonRoad loaders, in a few numbers."""
    if not road:
        return {}
    out = {"reference": road.get("reference"), "backend": (road.get("map") or {}).get("backend")}
    out["recordings"] = {
        name: {
            k: r[k]
            for k in (
                "direction",
                "reference_length_m",
                "max_abs_kappa_d",
                "max_abs_kappa",
                "reference_smoothing_m",
                "reference_max_deviation_m",
                "rms_residual_m",
            )
            if k in r
        }
        | {"fitted": str(r.get("reference", "")).startswith("fitted")}
        for name, r in road.get("recordings", {}).items()
    }
    return out


def format_description(d: dict) -> str:
    """Plain-text rendering of :func:`describe`."""
    lines = [
        f"{d['source']} ({d['format']}, {d['frame_rate_hz']:g} Hz)",
        f"  {len(d['recordings'])} recording(s), {d['vehicles']} vehicle(s), {d['rows']} rows",
    ]
    for name, r in d["recordings"].items():
        lines.append(
            f"  recording {name}: {r['vehicles']} vehicles, {r['rows']} rows, {r['duration_s']:.1f} s, "
            f"lanes {','.join(map(str, r['lanes']))}, mean speed {r['mean_speed_mps']:.1f} m/s"
        )
    if d["dropped"]:
        lines.append("  rows filtered: " + "; ".join(f"{k}: {v}" for k, v in d["dropped"].items()))
    else:
        lines.append("  rows filtered: none")
    if d.get("filled"):
        lines.append("  values filled: " + "; ".join(f"{k}: {v}" for k, v in d["filled"].items()))
    for name, r in d["recordings"].items():
        if r.get("stored_velocity"):
            lines.append(_stored_velocity_line(name, r["stored_velocity"]))
    road = d.get("road") or {}
    for name, r in road.get("recordings", {}).items():
        how = (
            f"map ({road.get('backend')})"
            if road.get("reference") == "map" and not r.get("fitted")
            else "fitted to the traffic"
        )
        fit = f", fit RMS {r['rms_residual_m']:.2f} m" if "rms_residual_m" in r else ""
        if "reference_smoothing_m" in r:
            fit += (
                f", smoothed over {r['reference_smoothing_m']:g} m (within "
                f"{r.get('reference_max_deviation_m', 0.0):.2f} m of the lanelet bound)"
            )
        if "max_abs_kappa" in r:
            fit += f", max |kappa| {r['max_abs_kappa']:.2g} 1/m"
        lines.append(
            f"  road frame {name}: {how}, {r.get('direction', '')} direction, reference "
            f"{r.get('reference_length_m', 0.0):.0f} m, max |kappa d| {r.get('max_abs_kappa_d', 0.0):.3f}{fit}"
        )
    if d.get("flipped_heading"):
        lines.append(
            "  read against their heading (by their motion): "
            + ", ".join(f"{rec} vehicle {v}" for rec, v in d["flipped_heading"])
        )
    return "\n".join(lines)
