"""The canonical track table and its validation.

One row per vehicle per frame, sorted by ``(recording, vehicle_id, frame)``; SI units; road
frame with ``x`` along the direction of travel (increasing) and ``y`` positive to the driver's
LEFT; ``x, y`` are the vehicle's centre. Neighbour ids are 0 where there is none.

``df.attrs``: ``source`` (path), ``format`` (``"ngsim-txt"``, ``"ngsim-csv"``, ``"highd"``,
``"csp-mat"``), ``frame_rate`` [Hz] and ``dropped`` (reason -> count of rows/vehicles the
loader removed; empty when nothing was removed).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

__all__ = [
    "DataError",
    "CANONICAL_COLUMNS",
    "DTYPES",
    "NEIGHBOUR_COLUMNS",
    "FLOAT_COLUMNS",
    "validate_tracks",
    "finalize_tracks",
]


class DataError(ValueError):
    """Bad input data: the message names the file, the row (line) and the column."""


NEIGHBOUR_COLUMNS = [
    "preceding_id",
    "following_id",
    "left_preceding_id",
    "left_alongside_id",
    "left_following_id",
    "right_preceding_id",
    "right_alongside_id",
    "right_following_id",
]

FLOAT_COLUMNS = ["t", "x", "y", "vx", "vy", "ax", "ay", "speed", "length", "width"]

DTYPES: dict[str, str] = {
    "recording": "str",
    "vehicle_id": "int64",
    "frame": "int64",
    **{c: "float64" for c in FLOAT_COLUMNS},
    "lane_id": "int64",
    **{c: "int64" for c in NEIGHBOUR_COLUMNS},
}
# keep the documented order
CANONICAL_COLUMNS = [
    "recording",
    "vehicle_id",
    "frame",
    "t",
    "x",
    "y",
    "vx",
    "vy",
    "ax",
    "ay",
    "speed",
    "length",
    "width",
    "lane_id",
    *NEIGHBOUR_COLUMNS,
]


def _where(lines, pos):
    """Human-readable location of row ``pos`` (0-based position in the table)."""
    if lines is None:
        return f"row {pos}"
    return f"line {int(np.asarray(lines)[pos])}"


def validate_tracks(
    df: pd.DataFrame,
    source: str = "<table>",
    *,
    required=None,
    numeric=None,
    vehicle_col: str = "vehicle_id",
    frame_col: str = "frame",
    group_cols=("recording",),
    lines=None,
    check_order: bool = True,
) -> None:
    """Check a track table; raise :class:`DataError` naming file, row and column.

    Parameters
    ----------
    df : the table, rows in source-file order (frames must increase within a track in that
        order).
    source : the file name used in messages.
    required : required columns (default: :data:`CANONICAL_COLUMNS`).
    numeric : columns that must be finite numbers (default: every required column except
        ``recording``).
    vehicle_col, frame_col, group_cols : the track key; a track is one vehicle in one group
        (recording); group columns absent from ``df`` are ignored.
    lines : 1-based line numbers in the source file for each row, when known; otherwise
        rows are named by their table position (``row i``).
    check_order : check that frames increase within each track in row order.

    Checks, in order: missing required columns; non-numeric, NaN or infinite values;
    duplicate (vehicle, frame) rows; frames going backwards within a track.
    """
    required = list(CANONICAL_COLUMNS if required is None else required)
    missing = [c for c in required if c not in df.columns]
    if missing:
        raise DataError(
            f"{source}: missing required column(s) {', '.join(repr(c) for c in missing)} "
            f"(found columns: {', '.join(map(str, df.columns))})"
        )
    if numeric is None:
        numeric = [c for c in required if c != "recording"]
    for c in numeric:
        col = df[c]
        if not pd.api.types.is_numeric_dtype(col) or pd.api.types.is_bool_dtype(col):
            conv = pd.to_numeric(col, errors="coerce")
            bad = np.flatnonzero(conv.isna().to_numpy() & col.notna().to_numpy())
            if len(bad):
                raise DataError(
                    f"{source}, {_where(lines, bad[0])}, column {c!r}: non-numeric value "
                    f"{col.iloc[bad[0]]!r} ({len(bad)} such row(s))"
                )
            col = conv
        vals = col.to_numpy(dtype=np.float64, na_value=np.nan)
        bad = np.flatnonzero(~np.isfinite(vals))
        if len(bad):
            v = vals[bad[0]]
            kind = "NaN (missing)" if np.isnan(v) else "infinite"
            raise DataError(
                f"{source}, {_where(lines, bad[0])}, column {c!r}: {kind} value "
                f"({len(bad)} such row(s) in this column)"
            )
    keys = [g for g in group_cols if g in df.columns] + [vehicle_col]
    key_frame = df[keys + [frame_col]]
    dup = key_frame.duplicated(keep="first").to_numpy()
    if dup.any():
        pos = int(np.flatnonzero(dup)[0])
        first = key_frame.iloc[: pos + 1].duplicated(keep="last").to_numpy()
        orig = int(np.flatnonzero(first)[0])
        veh = df[vehicle_col].iloc[pos]
        fr = df[frame_col].iloc[pos]
        raise DataError(
            f"{source}, {_where(lines, pos)}, columns {vehicle_col!r}/{frame_col!r}: duplicate "
            f"(vehicle {veh}, frame {fr}), first seen at {_where(lines, orig)} "
            f"({int(dup.sum())} duplicate row(s))"
        )
    if not check_order:
        return
    diff = (
        df.groupby(keys, sort=False)[frame_col].diff().to_numpy(dtype=np.float64, na_value=np.nan)
    )
    back = np.flatnonzero(diff < 0)
    if len(back):
        pos = int(back[0])
        veh = df[vehicle_col].iloc[pos]
        fr = df[frame_col].iloc[pos]
        raise DataError(
            f"{source}, {_where(lines, pos)}, column {frame_col!r}: frames go backwards within "
            f"the track of vehicle {veh} (frame {fr} after frame {int(fr - diff[pos])}; "
            f"{len(back)} such row(s)); rows of a track must be in time order"
        )


def finalize_tracks(
    df: pd.DataFrame, *, source, fmt, frame_rate, dropped=None, **attrs
) -> pd.DataFrame:
    """Cast to the canonical dtypes, fill absent neighbour columns with 0, sort, set attrs and
    validate."""
    df = df.copy()
    for c in NEIGHBOUR_COLUMNS:
        if c not in df.columns:
            df[c] = 0
    df = df[CANONICAL_COLUMNS]
    df["recording"] = df["recording"].astype(str)
    for c, dt in DTYPES.items():
        if dt != "str":
            df[c] = df[c].astype(dt)
    df = df.sort_values(["recording", "vehicle_id", "frame"], kind="stable").reset_index(drop=True)
    df.attrs = {
        "source": str(source),
        "format": fmt,
        "frame_rate": float(frame_rate),
        "dropped": dict(dropped or {}),
        **attrs,
    }
    validate_tracks(df, str(source))
    return df
