"""NGSIM (US-101, I-80, Lankershim, Peachtree) trajectories: raw ``.txt`` and ``.csv`` export.

Source conventions (US DOT): feet, ft/s, ft/s^2, 10 Hz (``Frame_ID`` counts 0.1 s).
``Local_Y`` is the longitudinal position of the vehicle's FRONT centre along the direction of
travel; ``Local_X`` the lateral position from the left road edge, increasing to the driver's
RIGHT; lane 1 is the leftmost lane.

Canonical conversion (see :mod:`svo_infer.data.schema`)::

    x = 0.3048 * Local_Y - length / 2      (centre)
    y = -0.3048 * Local_X                  (positive to the driver's left)

Smoothing: raw NGSIM positions are noisy (Montanino & Punzo 2015), so velocities and
accelerations are never differentiated from raw positions. Each contiguous track segment is
smoothed by a cubic Savitzky-Golay filter of width ``smooth_s`` seconds (default 2.1 s = 21
frames at 10 Hz; shortened to the segment when the segment is shorter, minimum 5 frames);
``x, y`` are the filtered positions and ``vx, vy, ax, ay`` the first and second derivatives of
the same local cubic fits (``scipy.signal.savgol_filter`` with ``deriv=1, 2``), i.e. the
derivatives of the smoothed positions. ``speed = hypot(vx, vy)``. The file's own
``v_Vel``/``v_Acc`` are not used. Segments shorter than 5 frames are dropped and counted in
``attrs["dropped"]``. ``Preceding``/``Following`` are kept; left/right neighbours are filled by
:func:`svo_infer.data.neighbours.assign_neighbours`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from svo_infer.data.neighbours import assign_neighbours
from svo_infer.data.roadframe import smooth_frenet
from svo_infer.data.schema import DataError, finalize_tracks, validate_tracks

__all__ = ["read_ngsim", "write_ngsim", "ngsim_to_canonical", "NGSIM_COLUMNS", "FT", "NGSIM_FRAME_RATE"]

FT = 0.3048  # [m] per foot
NGSIM_FRAME_RATE = 10.0
NGSIM_COLUMNS = [
    "Vehicle_ID",
    "Frame_ID",
    "Total_Frames",
    "Global_Time",
    "Local_X",
    "Local_Y",
    "Global_X",
    "Global_Y",
    "v_Length",
    "v_Width",
    "v_Class",
    "v_Vel",
    "v_Acc",
    "Lane_ID",
    "Preceding",
    "Following",
    "Space_Headway",
    "Time_Headway",
]
_REQUIRED = ["Vehicle_ID", "Frame_ID", "Local_X", "Local_Y", "v_Length", "v_Width", "Lane_ID"]
_GLOBAL_OFFSET = (6451000.0, 1873000.0)  # [ft] constant added to Local_* for Global_* on write
_TIME0 = 1113433135300  # [ms] Global_Time of frame 0 on write


def _canonical_names(columns):
    lower = {c.lower(): c for c in NGSIM_COLUMNS}
    lower["location"] = "Location"
    return {c: lower.get(str(c).strip().lower(), c) for c in columns}


def _read_raw(path: Path):
    suffix = path.suffix.lower()
    try:
        if suffix == ".csv":
            raw = pd.read_csv(path, low_memory=False)
            raw = raw.rename(columns=_canonical_names(raw.columns))
            lines = np.arange(len(raw)) + 2
            return raw, lines, "ngsim-csv"
        raw = pd.read_csv(path, sep=r"\s+", header=None, comment="#", skip_blank_lines=True)
    except pd.errors.ParserError as e:
        raise DataError(f"{path}: cannot parse as NGSIM ({e})") from e
    except pd.errors.EmptyDataError as e:
        raise DataError(f"{path}: empty file") from e
    if raw.shape[1] != len(NGSIM_COLUMNS):
        raise DataError(
            f"{path}: an NGSIM .txt needs {len(NGSIM_COLUMNS)} whitespace-separated columns "
            f"({', '.join(NGSIM_COLUMNS)}); found {raw.shape[1]}"
        )
    raw.columns = NGSIM_COLUMNS
    # rows with too few fields come back with NaN in the last column(s): name them
    short = np.flatnonzero(raw.iloc[:, -1].isna().to_numpy())
    if len(short):
        n_fields = int(raw.iloc[short[0]].notna().sum())
        raise DataError(
            f"{path}, line {short[0] + 1}, column {NGSIM_COLUMNS[n_fields]!r}: expected "
            f"{len(NGSIM_COLUMNS)} fields, found {n_fields} ({len(short)} short row(s))"
        )
    return raw, np.arange(len(raw)) + 1, "ngsim-txt"


def _smooth_segments(seg_starts, n, arrays, window_frames, dt):
    """Savitzky-Golay on each contiguous segment; returns dict of smoothed arrays (the one
    implementation: :func:`svo_infer.data.roadframe.smooth_frenet`)."""
    return smooth_frenet(arrays[0][:n], arrays[1][:n], seg_starts, window_frames, dt)


def read_ngsim(
    path, *, smooth_s: float = 2.1, sort: bool = False, recording: str | None = None
) -> pd.DataFrame:
    """Read an NGSIM trajectory file (raw whitespace ``.txt`` or the ``.csv`` export).

    Parameters
    ----------
    path : ``.txt`` (no header, the 18 columns of :data:`NGSIM_COLUMNS`) or ``.csv`` (header
        with the US DOT names in any case; extra columns such as ``Location``, ``O_Zone``,
        ``Int_ID`` are allowed; ``Location`` becomes ``recording``).
    smooth_s : Savitzky-Golay window [s] (see the module docstring).
    sort : rows of a track must be in time order in the file (frames going backwards raise
        :class:`DataError`); pass ``sort=True`` for exports whose rows are not ordered.
    recording : recording name when the file has no ``Location`` (default: the file stem).

    Returns the canonical track table (:mod:`svo_infer.data.schema`) at 10 Hz.
    """
    path = Path(path)
    if not path.exists():
        raise DataError(f"{path}: no such file")
    raw, lines, fmt = _read_raw(path)
    src = str(path)
    group = ["Location"] if "Location" in raw.columns else []
    validate_tracks(
        raw,
        src,
        required=_REQUIRED,
        vehicle_col="Vehicle_ID",
        frame_col="Frame_ID",
        group_cols=group,
        lines=lines,
        check_order=not sort,
    )
    return ngsim_to_canonical(raw, src, fmt, smooth_s, recording or path.stem)


def ngsim_to_canonical(raw, src, fmt, smooth_s, default_recording):
    """NGSIM-layout rows (US DOT column names, feet, 10 Hz) → the canonical track table.

    Shared by the NGSIM loaders and the conv-social-pooling ``.mat`` loader (which carries the
    same columns). ``raw``: DataFrame with the NGSIM columns; ``src``: the file (for messages and
    ``attrs``); ``fmt``: the ``attrs["format"]`` value; ``smooth_s``: the smoothing window [s];
    ``default_recording``: recording name where there is no ``Location`` column.
    """
    dropped: dict = {}
    rec = (
        raw["Location"].astype(str).to_numpy()
        if "Location" in raw.columns
        else np.full(len(raw), default_recording)
    )
    length = raw["v_Length"].to_numpy(dtype=np.float64) * FT
    df = pd.DataFrame(
        {
            "recording": rec,
            "vehicle_id": raw["Vehicle_ID"].to_numpy(dtype=np.float64).astype(np.int64),
            "frame": raw["Frame_ID"].to_numpy(dtype=np.float64).astype(np.int64),
            "x_raw": raw["Local_Y"].to_numpy(dtype=np.float64) * FT - 0.5 * length,
            "y_raw": -raw["Local_X"].to_numpy(dtype=np.float64) * FT,
            "length": length,
            "width": raw["v_Width"].to_numpy(dtype=np.float64) * FT,
            "lane_id": raw["Lane_ID"].to_numpy(dtype=np.float64).astype(np.int64),
        }
    )
    for src_col, dst in (("Preceding", "preceding_id"), ("Following", "following_id")):
        if src_col in raw.columns:
            v = pd.to_numeric(raw[src_col], errors="coerce").fillna(0).to_numpy()
            df[dst] = v.astype(np.int64)
        else:
            df[dst] = 0
    df = df.sort_values(["recording", "vehicle_id", "frame"], kind="stable").reset_index(drop=True)
    n = len(df)
    key_change = (df["vehicle_id"].to_numpy()[1:] != df["vehicle_id"].to_numpy()[:-1]) | (
        df["recording"].to_numpy()[1:] != df["recording"].to_numpy()[:-1]
    )
    gap = np.diff(df["frame"].to_numpy()) != 1
    new_seg = np.concatenate([[True], key_change | gap]) if n else np.zeros(0, bool)
    seg_id = np.cumsum(new_seg) - 1
    seg_len = np.bincount(seg_id)[seg_id] if n else np.zeros(0, int)
    short = seg_len < 5
    if short.any():
        dropped["rows_in_segments_shorter_than_5_frames"] = int(short.sum())
        df = df[~short].reset_index(drop=True)
        new_seg = new_seg[~short]
        # a segment boundary could now fall where a short segment was removed
        if len(new_seg):
            new_seg[0] = True
    n = len(df)
    dt = 1.0 / NGSIM_FRAME_RATE
    w = int(round(smooth_s * NGSIM_FRAME_RATE))
    w = max(5, w if w % 2 else w + 1)
    sm = _smooth_segments(
        np.flatnonzero(new_seg), n, (df["x_raw"].to_numpy(), df["y_raw"].to_numpy()), w, dt
    )
    for k, v in sm.items():
        df[k] = v
    df["speed"] = np.hypot(df["vx"], df["vy"])
    df["t"] = df["frame"] * dt
    df = df.drop(columns=["x_raw", "y_raw"])
    df = assign_neighbours(df)
    return finalize_tracks(df, source=src, fmt=fmt, frame_rate=NGSIM_FRAME_RATE, dropped=dropped,
                           smooth_s=w * dt)


def _headways(tracks):
    """Space headway (front-to-front, ft) and time headway (s) to the preceding vehicle."""
    key = tracks[["recording", "frame", "preceding_id"]].rename(
        columns={"preceding_id": "vehicle_id"}
    )
    other = tracks[["recording", "frame", "vehicle_id", "x", "length"]]
    m = key.merge(other, on=["recording", "frame", "vehicle_id"], how="left")
    front_p = (m["x"] + 0.5 * m["length"]).to_numpy()
    front = (tracks["x"] + 0.5 * tracks["length"]).to_numpy()
    space = np.where(np.isfinite(front_p), front_p - front, 0.0) / FT
    v = tracks["speed"].to_numpy() / FT
    time = np.where((space > 0) & (v > 0.01), space / np.maximum(v, 1e-9), 0.0)
    return space, time


def write_ngsim(tracks: pd.DataFrame, path, fmt: str = "txt") -> Path:
    """Write a canonical track table as an NGSIM ``.txt`` (no header) or ``.csv`` export.

    The inverse of :func:`read_ngsim`'s transform: ``Local_Y = (x + length/2) / 0.3048``,
    ``Local_X = -y / 0.3048``; ``Global_*`` = ``Local_*`` plus a constant; ``Total_Frames``
    per vehicle; ``v_Vel`` from ``speed``, ``v_Acc`` from ``ax``; ``Space_Headway`` (ft,
    front to front) and ``Time_Headway`` (s) computed from ``preceding_id`` (0 if none);
    ``v_Class`` 3 (truck) for length > 6 m else 2 (auto). The csv adds ``Location`` =
    ``recording``; a ``.txt`` holds one recording's ids (a clash raises ValueError).
    """
    path = Path(path)
    if fmt not in ("txt", "csv"):
        raise ValueError(f"write_ngsim: fmt must be 'txt' or 'csv', got {fmt!r}")
    t = tracks.sort_values(["recording", "vehicle_id", "frame"]).reset_index(drop=True)
    if fmt == "txt" and t.duplicated(["vehicle_id", "frame"]).any():
        raise ValueError(
            "write_ngsim: several recordings share vehicle ids; write them as csv or separately"
        )
    local_x = -t["y"].to_numpy() / FT
    local_y = (t["x"] + 0.5 * t["length"]).to_numpy() / FT
    space, time = _headways(t)
    out = pd.DataFrame(
        {
            "Vehicle_ID": t["vehicle_id"].to_numpy(),
            "Frame_ID": t["frame"].to_numpy(),
            "Total_Frames": t.groupby(["recording", "vehicle_id"])["frame"]
            .transform("size")
            .to_numpy(),
            "Global_Time": _TIME0 + 100 * t["frame"].to_numpy(dtype=np.int64),
            "Local_X": local_x,
            "Local_Y": local_y,
            "Global_X": local_x + _GLOBAL_OFFSET[0],
            "Global_Y": local_y + _GLOBAL_OFFSET[1],
            "v_Length": t["length"].to_numpy() / FT,
            "v_Width": t["width"].to_numpy() / FT,
            "v_Class": np.where(t["length"].to_numpy() > 6.0, 3, 2),
            "v_Vel": t["speed"].to_numpy() / FT,
            "v_Acc": t["ax"].to_numpy() / FT,
            "Lane_ID": t["lane_id"].to_numpy(),
            "Preceding": t["preceding_id"].to_numpy(),
            "Following": t["following_id"].to_numpy(),
            "Space_Headway": space,
            "Time_Headway": time,
        }
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    if fmt == "txt":
        out.to_csv(path, sep=" ", header=False, index=False, float_format="%.3f")
    else:
        out.insert(14, "O_Zone", "")
        out.insert(15, "D_Zone", "")
        out.insert(16, "Int_ID", "")
        out.insert(17, "Section_ID", "")
        out.insert(18, "Direction", "")
        out.insert(19, "Movement", "")
        out["Location"] = t["recording"].to_numpy()
        out.to_csv(path, index=False, float_format="%.3f")
    return path
