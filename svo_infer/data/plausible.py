"""Plausibility checks on a canonical track table (physically impossible values).

:func:`check_plausible` is called by the INTERACTION and CommonRoad loaders (on by default,
``check=False`` turns it off) and is available for any table, e.g. after
:func:`svo_infer.data.read_ngsim` on a real file. It is not switched on for the NGSIM and
HighD loaders: their own smoothing and conventions are documented, and raw NGSIM files are
known to hold implausible accelerations that users filter themselves.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from svo_infer.data.resample import segment_ids
from svo_infer.data.schema import DataError

__all__ = ["check_plausible", "PLAUSIBLE_LIMITS"]

#: default bounds: speed [m/s], |acceleration| [m/s²], |jerk| [m/s³], minimum longitudinal
#: velocity [m/s] (negative = driving against the direction of travel; -1 m/s leaves room for
#: the position jitter of real recordings at a standstill: in the NGSIM US-101 CommonRoad
#: scenario USA_US101-15_1_T-1 a stopped vehicle's positions move back by 6 cm within 0.3 s
#: and its smoothed vx reaches -0.5 m/s)
PLAUSIBLE_LIMITS = {"max_speed": 70.0, "max_accel": 15.0, "max_jerk": 50.0, "min_vx": -1.0}


def check_plausible(
    tracks: pd.DataFrame,
    *,
    max_speed: float = PLAUSIBLE_LIMITS["max_speed"],
    max_accel: float = PLAUSIBLE_LIMITS["max_accel"],
    max_jerk: float | None = PLAUSIBLE_LIMITS["max_jerk"],
    min_vx: float = PLAUSIBLE_LIMITS["min_vx"],
    source: str | None = None,
    where=None,
    max_listed: int = 5,
    errors: str = "raise",
):
    """Check a canonical table for implausible motion.

    Parameters
    ----------
    tracks : canonical table (:mod:`svo_infer.data.schema`), sorted by recording, vehicle,
        frame (as loaders return it).
    max_speed : [m/s] bound on ``speed`` (70 m/s = 252 km/h); speeds must also be >= 0.
    max_accel : [m/s²] bound on ``hypot(ax, ay)`` (15 m/s² ≈ 1.5 g).
    max_jerk : [m/s³] bound on the jerk ``|Δ(ax, ay)| / Δt`` between consecutive frames of a
        contiguous segment (None: not checked).
    min_vx : [m/s] lower bound on ``vx`` — every track must drive toward +x (its direction of
        travel); -1 m/s leaves room for smoothing and position jitter at a standstill.
    source : file name for messages (default ``tracks.attrs["source"]``).
    where : (n,) strings naming each row in the source (e.g. ``"line 12"``); default
        ``"row i"`` (position in the table).
    max_listed : how many offending vehicles and rows a message names per check.
    errors : ``"raise"`` (default) raises :class:`~svo_infer.DataError` listing, per failed
        check, the number of rows and vehicles and the first ``max_listed`` of them;
        ``"report"`` returns the offending rows instead.

    Returns
    -------
    None when every check passes (``errors="raise"``); with ``errors="report"`` a DataFrame
    ``(check, row, recording, vehicle_id, frame, value, limit)``, empty when all pass.
    """
    if errors not in ("raise", "report"):
        raise ValueError(f"check_plausible: errors must be 'raise' or 'report', got {errors!r}")
    src = source or tracks.attrs.get("source", "<table>")
    n = len(tracks)
    where = np.array([f"row {i}" for i in range(n)] if where is None else list(where), dtype=object)
    speed = tracks["speed"].to_numpy(np.float64)
    acc = np.hypot(tracks["ax"].to_numpy(np.float64), tracks["ay"].to_numpy(np.float64))
    vx = tracks["vx"].to_numpy(np.float64)
    checks = [
        ("speed above max_speed", speed > max_speed, speed, max_speed, "m/s"),
        ("negative speed", speed < 0, speed, 0.0, "m/s"),
        ("|acceleration| above max_accel", acc > max_accel, acc, max_accel, "m/s²"),
        ("vx below min_vx (driving backwards)", vx < min_vx, vx, min_vx, "m/s"),
    ]
    if max_jerk is not None and n > 1 and "frame_rate" in tracks.attrs:
        seg = segment_ids(tracks)
        t = tracks["t"].to_numpy(np.float64)
        dt = np.diff(t)
        same = (seg[1:] == seg[:-1]) & (dt > 0)
        da = np.hypot(
            np.diff(tracks["ax"].to_numpy(np.float64)), np.diff(tracks["ay"].to_numpy(np.float64))
        )
        jerk = np.zeros(n)
        jerk[1:] = np.where(same, da / np.where(dt > 0, dt, 1.0), 0.0)
        checks.append(("|jerk| above max_jerk", jerk > max_jerk, jerk, max_jerk, "m/s³"))
    rec = tracks["recording"].astype(str).to_numpy()
    veh = tracks["vehicle_id"].to_numpy()
    frame = tracks["frame"].to_numpy()
    rows, msgs = [], []
    for name, bad, val, lim, unit in checks:
        idx = np.flatnonzero(bad)
        if not len(idx):
            continue
        if errors == "report":
            rows.append(
                pd.DataFrame(
                    {
                        "check": name,
                        "row": idx,
                        "recording": rec[idx],
                        "vehicle_id": veh[idx],
                        "frame": frame[idx],
                        "value": val[idx],
                        "limit": lim,
                    }
                )
            )
            continue
        keys = pd.unique(
            pd.Series([f"{v} (recording {r})" for r, v in zip(rec[idx], veh[idx], strict=False)])
        )
        first = ", ".join(
            f"{where[i]} (vehicle {veh[i]}, frame {frame[i]}: {val[i]:.3g} {unit})"
            for i in idx[:max_listed]
        )
        msgs.append(
            f"{name} ({lim:g} {unit}): {len(idx)} row(s) of {len(keys)} vehicle(s) "
            f"[{', '.join(keys[:max_listed])}{' ...' if len(keys) > max_listed else ''}]; first: {first}"
        )
    if errors == "report":
        cols = ["check", "row", "recording", "vehicle_id", "frame", "value", "limit"]
        return pd.concat(rows, ignore_index=True) if rows else pd.DataFrame(columns=cols)
    if msgs:
        raise DataError(f"{src}: implausible motion — " + "; ".join(msgs))
    return None
