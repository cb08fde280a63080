"""Intelligent Driver Model (Treiber, Hennecke & Helbing 2000) for background traffic.

Longitudinal only, lane keeping. Acceleration of a vehicle at speed ``v`` behind a leader at
bumper-to-bumper gap ``s`` approaching it at ``Δv = v − v_leader``::

    a = a_max [1 − (v / v0)^δ − (s*(v, Δv) / s)^2],   s* = s0 + max(0, v T + v Δv / (2 √(a_max b)))

Documented defaults (:data:`IDM_DEFAULTS`): ``a_max`` = 1.0 m/s², ``b`` = 1.5 m/s²
(comfortable deceleration), ``T`` = 1.5 s (time headway), ``s0`` = 2.0 m (standstill gap),
``δ`` = 4; ``v0`` is each vehicle's desired speed. Without a leader the interaction term is 0.
The result is clipped to ``[−9, a_max]`` m/s² (−9: a physical braking limit).

The same formula with tighter parameters (:data:`SAFETY_DEFAULTS`: ``T`` = 0.8 s, ``s0`` =
1.5 m, ``a_max`` = 2 m/s², ``b`` = 3 m/s², no free-road term) is the simulator's safety layer
for the MaxEnt drivers: a planned acceleration above it is lowered to it and counted.
"""

from __future__ import annotations

import numpy as np

__all__ = ["IDM_DEFAULTS", "SAFETY_DEFAULTS", "idm_accel", "leaders"]

IDM_DEFAULTS = {"a_max": 1.0, "b": 1.5, "T": 1.5, "s0": 2.0, "delta": 4.0}
SAFETY_DEFAULTS = {"a_max": 2.0, "b": 3.0, "T": 0.8, "s0": 1.5, "delta": 4.0}


def leaders(x, y, length, width, margin: float = 0.3):
    """Nearest vehicle ahead in each vehicle's lateral corridor.

    A vehicle j is in i's corridor when ``|y_i − y_j| < (W_i + W_j)/2 + margin`` (so a vehicle
    half-way through a lane change counts in both lanes). Returns (index (M,) or −1, gap (M,)
    bumper-to-bumper [m], inf without a leader).
    """
    dx = x[None, :] - x[:, None]  # j ahead of i: dx[i, j] > 0
    dy = np.abs(y[None, :] - y[:, None])
    corridor = dy < 0.5 * (width[None, :] + width[:, None]) + margin
    gap = dx - 0.5 * (length[None, :] + length[:, None])
    ahead = corridor & (dx > 0)
    np.fill_diagonal(ahead, False)
    g = np.where(ahead, gap, np.inf)
    j = np.argmin(g, axis=1)
    best = g[np.arange(len(x)), j]
    return np.where(np.isfinite(best), j, -1), best


def idm_accel(v, v0, gap, dv, params=None, free_term: bool = True):
    """IDM acceleration [m/s²] (arrays broadcast); ``gap = inf`` means no leader."""
    p = dict(IDM_DEFAULTS if params is None else params)
    v = np.asarray(v, dtype=np.float64)
    gap = np.asarray(gap, dtype=np.float64)
    dv = np.nan_to_num(np.asarray(dv, dtype=np.float64), nan=0.0)
    free = (
        (np.clip(v, 0, None) / np.asarray(v0, dtype=np.float64)) ** p["delta"] if free_term else 0.0
    )
    s_star = p["s0"] + np.maximum(0.0, v * p["T"] + v * dv / (2.0 * np.sqrt(p["a_max"] * p["b"])))
    with np.errstate(divide="ignore", invalid="ignore"):
        inter = np.where(np.isfinite(gap), (s_star / np.maximum(gap, 0.1)) ** 2, 0.0)
    return np.clip(p["a_max"] * (1.0 - free - inter), -9.0, p["a_max"])
