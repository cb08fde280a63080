"""Desired (free-flow) speed per driver, for congested recordings.

The recording-wide 85th-percentile speed (the default of :func:`svo_infer.data.windows`)
is a free-flow proxy only when traffic flows freely. In congestion every driver is slower
than they want to be; :func:`free_flow_speed` estimates each driver's desired speed from the
frames in which the driver is NOT constrained by a leader.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

__all__ = ["free_flow_speed"]


def free_flow_speed(
    tracks: pd.DataFrame,
    *,
    headway_s: float = 4.0,
    quantile: float = 0.85,
    min_frames: int = 10,
    min_speed: float = 0.5,
) -> pd.DataFrame:
    """A free-flow desired speed per (recording, vehicle).

    Parameters
    ----------
    tracks : canonical table (neighbour ids filled).
    headway_s : [s] a frame is free when the vehicle has no leader (``preceding_id == 0``) or
        its time headway — front-to-front distance to the leader over its own speed — exceeds
        ``headway_s`` (4 s: beyond car-following range, e.g. Vogel 2003).
    quantile : the quantile of the free frames' ``speed`` taken as desired speed (0.85).
    min_frames : a driver needs this many free frames (10 = 2 s at 5 Hz) for an own
        estimate; otherwise the recording's ``quantile`` of the free frames of all its drivers
        is used, and when the recording has fewer than ``min_frames`` free frames, its
        ``quantile`` over all frames (the default of :func:`~svo_infer.data.windows`).
    min_speed : [m/s] frames slower than this are never free (standing in a queue).

    Returns
    -------
    DataFrame indexed by ``(recording, vehicle_id)`` with ``desired_speed`` [m/s], ``source``
    (``"own"``, ``"recording-free"``, ``"recording-all"``) and ``free_frames``.
    """
    rec = tracks["recording"].astype(str).to_numpy()
    key = pd.DataFrame(
        {
            "recording": rec,
            "frame": tracks["frame"].to_numpy(),
            "vehicle_id": tracks["preceding_id"].to_numpy(),
        }
    )
    other = pd.DataFrame(
        {
            "recording": rec,
            "frame": tracks["frame"].to_numpy(),
            "vehicle_id": tracks["vehicle_id"].to_numpy(),
            "_front": (tracks["x"] + 0.5 * tracks["length"]).to_numpy(),
        }
    )
    lead_front = key.merge(other, on=["recording", "frame", "vehicle_id"], how="left")[
        "_front"
    ].to_numpy()
    front = (tracks["x"] + 0.5 * tracks["length"]).to_numpy()
    speed = tracks["speed"].to_numpy(np.float64)
    has_leader = (tracks["preceding_id"].to_numpy() != 0) & np.isfinite(lead_front)
    thw = np.where(has_leader, (lead_front - front) / np.maximum(speed, 1e-9), np.inf)
    free = (speed >= min_speed) & (~has_leader | (thw > headway_s))
    df = pd.DataFrame(
        {
            "recording": rec,
            "vehicle_id": tracks["vehicle_id"].to_numpy(),
            "speed": speed,
            "free": free,
        }
    )
    fr = df[df["free"]]
    own = fr.groupby(["recording", "vehicle_id"])["speed"].quantile(quantile)
    n_free = fr.groupby(["recording", "vehicle_id"]).size()
    rec_free = fr.groupby("recording")["speed"].quantile(quantile)
    rec_nfree = fr.groupby("recording").size()
    rec_all = df.groupby("recording")["speed"].quantile(quantile)
    idx = pd.MultiIndex.from_frame(
        df[["recording", "vehicle_id"]].drop_duplicates().sort_values(["recording", "vehicle_id"])
    )
    out = pd.DataFrame(index=idx)
    out["free_frames"] = n_free.reindex(idx).fillna(0).astype(np.int64).to_numpy()
    r = idx.get_level_values(0)
    use_rec_free = rec_nfree.reindex(r).fillna(0).to_numpy() >= min_frames
    fallback = np.where(use_rec_free, rec_free.reindex(r).to_numpy(), rec_all.reindex(r).to_numpy())
    mine = out["free_frames"].to_numpy() >= min_frames
    out["desired_speed"] = np.where(mine, own.reindex(idx).to_numpy(), fallback)
    out["source"] = np.where(mine, "own", np.where(use_rec_free, "recording-free", "recording-all"))
    return out[["desired_speed", "source", "free_frames"]]
