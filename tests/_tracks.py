"""Synthetic canonical track tables from smooth analytic trajectories (test helper)."""

from __future__ import annotations

import numpy as np
import pandas as pd

from svo_infer.data.neighbours import assign_neighbours
from svo_infer.data.schema import finalize_tracks

LANE_WIDTH = 3.7
LC_VEHICLE = 5  # the vehicle that changes lane (2 -> 1, i.e. to its left)
TRUCK = 4

# id, lane, x0 [m], v0 [m/s], A [m], omega [rad/s], length [m], width [m]
VEHICLES = [
    (1, 2, 45.0, 24.0, 2.0, 0.40, 4.5, 1.8),
    (2, 2, 15.0, 24.0, 1.5, 0.30, 4.5, 1.8),
    (3, 1, 25.0, 26.0, 1.0, 0.50, 4.5, 1.8),
    (TRUCK, 3, 30.0, 22.0, 1.0, 0.35, 10.0, 2.5),
    (LC_VEHICLE, 2, -15.0, 25.0, 0.8, 0.45, 4.5, 1.8),
]


def lane_centre(lane):
    """y of a lane centre: lane 1 is the leftmost, y positive to the left."""
    return -(lane - 0.5) * LANE_WIDTH


def analytic(vid, t):
    """Exact x, y, vx, vy, ax, ay of vehicle ``vid`` at times ``t`` [s]."""
    _, lane, x0, v0, A, w, L, W = next(v for v in VEHICLES if v[0] == vid)
    x = x0 + v0 * t + A * np.sin(w * t)
    vx = v0 + A * w * np.cos(w * t)
    ax = -A * w * w * np.sin(w * t)
    y = np.full_like(t, lane_centre(lane))
    vy = np.zeros_like(t)
    ay = np.zeros_like(t)
    if vid == LC_VEHICLE:  # minimum-jerk (quintic) lane change to the left, t = 13 s .. 17 s
        T, tc = 4.0, 13.0
        s = np.clip((t - tc) / T, 0.0, 1.0)
        y = y + LANE_WIDTH * (10 * s**3 - 15 * s**4 + 6 * s**5)
        vy = LANE_WIDTH * (30 * s**2 - 60 * s**3 + 30 * s**4) / T
        ay = LANE_WIDTH * (60 * s - 180 * s**2 + 120 * s**3) / T**2
    return x, y, vx, vy, ax, ay


def make_tracks(
    frame_rate=10.0,
    duration=12.0,
    t0=10.0,
    recording="rec1",
    short_vehicle=False,
    vehicles=None,
    length=None,
):
    """Canonical table for the vehicles above, frames ``round(t0 * frame_rate)`` onwards.

    ``short_vehicle`` adds vehicle 9 present for 1.5 s only (too short for a 15-frame window at
    5 Hz). ``length`` overrides every vehicle's length.
    """
    rows = []
    f0 = int(round(t0 * frame_rate))
    frames = np.arange(f0, f0 + int(round(duration * frame_rate)))
    t = frames / frame_rate
    for spec in VEHICLES:
        vid, lane, *_, L, W = spec
        if vehicles is not None and vid not in vehicles:
            continue
        x, y, vx, vy, ax, ay = analytic(vid, t)
        lanes = np.full(len(t), lane)
        if vid == LC_VEHICLE:
            lanes = np.where(y > lane_centre(lane) + LANE_WIDTH / 2, lane - 1, lane)
        rows.append(
            pd.DataFrame(
                {
                    "recording": recording,
                    "vehicle_id": vid,
                    "frame": frames,
                    "t": t,
                    "x": x,
                    "y": y,
                    "vx": vx,
                    "vy": vy,
                    "ax": ax,
                    "ay": ay,
                    "speed": np.hypot(vx, vy),
                    "length": L if length is None else length,
                    "width": W,
                    "lane_id": lanes,
                }
            )
        )
    if short_vehicle:
        n = int(1.5 * frame_rate)
        tt = t[:n]
        rows.append(
            pd.DataFrame(
                {
                    "recording": recording,
                    "vehicle_id": 9,
                    "frame": frames[:n],
                    "t": tt,
                    "x": 100 + 20 * tt,
                    "y": lane_centre(3),
                    "vx": 20.0,
                    "vy": 0.0,
                    "ax": 0.0,
                    "ay": 0.0,
                    "speed": 20.0,
                    "length": 4.5,
                    "width": 1.8,
                    "lane_id": 3,
                }
            )
        )
    df = pd.concat(rows, ignore_index=True)
    df = assign_neighbours(df, only_missing=False)
    return finalize_tracks(df, source="<synthetic>", fmt="synthetic", frame_rate=frame_rate)
