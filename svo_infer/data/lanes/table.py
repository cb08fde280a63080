"""Lane tables: lane geometry along a road frame, and own/left/right lanes per row."""

from __future__ import annotations

import numpy as np
import pandas as pd

LANE_TABLE_COLUMNS = [
    "lane_id",
    "s_start",
    "s_end",
    "d_centre",
    "width",
    "lanelet_id",
    "through",
]

NO_LANE = -(10**9)  # lane number that matches nothing


def _lookup(table, x):
    """d_centre, width (n, J) of each lane of ``table`` at ``x`` (NaN where not covered) and
    the same with the nearest segment of the lane (never NaN)."""
    lane_ids = np.unique(table["lane_id"].to_numpy(np.int64))
    n, J = len(x), len(lane_ids)
    D, W = np.full((n, J), np.nan), np.full((n, J), np.nan)
    Dn, Wn = np.zeros((n, J)), np.zeros((n, J))
    for j, k in enumerate(lane_ids):
        t = table[table["lane_id"] == k].sort_values("s_start", kind="stable")
        a, b = t["s_start"].to_numpy(np.float64), t["s_end"].to_numpy(np.float64)
        dc, w = t["d_centre"].to_numpy(np.float64), t["width"].to_numpy(np.float64)
        i = np.searchsorted(a, x, side="right") - 1
        ic = np.clip(i, 0, len(a) - 1)
        cov = (i >= 0) & (x <= b[ic])
        D[:, j] = np.where(cov, dc[ic], np.nan)
        W[:, j] = np.where(cov, w[ic], np.nan)
        # nearest segment (by arc length) for rows outside the lane's extent
        nxt = np.clip(i + 1, 0, len(a) - 1)
        use_next = (i < 0) | ((x > b[ic]) & (np.abs(a[nxt] - x) < np.abs(x - b[ic])))
        inear = np.where(use_next, nxt, ic)
        Dn[:, j], Wn[:, j] = dc[inear], w[inear]
    return lane_ids, D, W, Dn, Wn


def lane_adjacency(tracks: pd.DataFrame, lane, lanes: pd.DataFrame, lane_width: float = 3.7):
    """Own, left and right lane numbers per row from a lane table.

    Parameters
    ----------
    tracks : canonical table (``recording``, ``x``, ``y`` used).
    lane : (n,) int — the rows' lanes (``<= 0``: unknown).
    lanes : lane table — columns :data:`LANE_TABLE_COLUMNS` (``lanelet_id``, ``through`` optional) and
        optionally ``recording`` (rows then apply to that recording only).

    Returns
    -------
    lane, left, right : (n,) int. Unknown lanes become the lane present at ``x`` that holds
    ``y`` (``|y - d_centre| <= width / 2``), else the one whose centre is nearest
    (``1 + floor(-y / lane_width)`` where no lane is present).
    The left (right) lane is the lane present at ``x`` whose centre is the nearest to the
    left (right) of the own lane's centre, provided the two are adjacent (centres at most
    half their widths plus 1 m apart); :data:`NO_LANE` where there is none — e.g. right of a
    merging lane's right edge, or beside a lane that has ended.
    """
    lane = np.asarray(lane, np.int64).copy()
    x = tracks["x"].to_numpy(np.float64)
    y = tracks["y"].to_numpy(np.float64)
    rec = tracks["recording"].astype(str).to_numpy()
    left = np.full(len(lane), NO_LANE, np.int64)
    right = np.full(len(lane), NO_LANE, np.int64)
    has_rec = "recording" in lanes.columns
    groups = np.unique(rec) if has_rec else [None]
    for r in groups:
        rows = np.flatnonzero(rec == r) if r is not None else np.arange(len(lane))
        tab = lanes[lanes["recording"].astype(str) == r] if r is not None else lanes
        if not len(rows):
            continue
        if not len(tab):  # no geometry for this recording: the fixed-width rule
            lr = lane[rows]
            unk = lr <= 0
            lr[unk] = 1 + np.floor(-y[rows][unk] / lane_width).astype(np.int64)
            lane[rows] = lr
            left[rows], right[rows] = lr - 1, lr + 1
            continue
        ids, D, W, Dn, Wn = _lookup(tab, x[rows])
        lr = lane[rows]
        unk = lr <= 0
        if unk.any():
            dist = np.abs(D - y[rows][:, None])
            dist = np.where(dist <= 0.5 * W, dist - 1e6, dist)  # lanes holding y come first
            best = np.argmin(np.where(np.isnan(dist), np.inf, dist), axis=1)
            anyc = np.isfinite(dist).any(1)
            fallback = 1 + np.floor(-y[rows] / lane_width).astype(np.int64)
            lr = np.where(unk, np.where(anyc, ids[best], fallback), lr)
        pos = np.searchsorted(ids, lr)
        known = (pos < len(ids)) & (ids[np.clip(pos, 0, len(ids) - 1)] == lr)
        pc = np.clip(pos, 0, len(ids) - 1)
        ar = np.arange(len(rows))
        d0 = np.where(np.isnan(D[ar, pc]), Dn[ar, pc], D[ar, pc])
        w0 = np.where(np.isnan(W[ar, pc]), Wn[ar, pc], W[ar, pc])
        gap = D - d0[:, None]
        adj = np.abs(gap) <= 0.5 * (W + w0[:, None]) + 1.0
        own = np.zeros_like(adj)
        own[ar, pc] = True
        lcand = np.where((gap > 0) & adj & ~own, gap, np.inf)
        rcand = np.where((gap < 0) & adj & ~own, -gap, np.inf)
        li, ri = np.argmin(lcand, axis=1), np.argmin(rcand, axis=1)
        lft = np.where(np.isfinite(lcand[ar, li]), ids[li], NO_LANE)
        rgt = np.where(np.isfinite(rcand[ar, ri]), ids[ri], NO_LANE)
        # lanes not in the table: the fixed rule
        lft = np.where(known, lft, lr - 1)
        rgt = np.where(known, rgt, lr + 1)
        lane[rows], left[rows], right[rows] = lr, lft, rgt
    return lane, left, right
