"""Support-interval algebra: tables of the α intervals where a window's law exists, intersections, prefix sums."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
import torch

if TYPE_CHECKING:
    from svo_infer.model.likelihood.interpolant import ChebyshevLogLik


def _full_support(n: int, J: int, low: float, high: float) -> torch.Tensor:
    """A support table (n, J, 2) holding the whole [low, high] (first interval; NaN padding)."""
    sup = torch.full((n, J, 2), math.nan, dtype=torch.float64)
    sup[:, 0, 0], sup[:, 0, 1] = low, high
    return sup


def _intersect(a: list, b: list) -> list:
    """Intersection of two sorted lists of disjoint closed intervals [(lo, hi), ...]."""
    out, i, j = [], 0, 0
    while i < len(a) and j < len(b):
        lo, hi = max(a[i][0], b[j][0]), min(a[i][1], b[j][1])
        if lo <= hi:
            out.append((lo, hi))
        if a[i][1] < b[j][1]:
            i += 1
        else:
            j += 1
    return out


def support_intervals(support: torch.Tensor | None, n: int, low: float, high: float) -> list:
    """Per window, the list of intervals [(lo, hi), ...] [rad] of a support table (None: the
    whole [low, high] for each of the n windows)."""
    if support is None:
        return [[(float(low), float(high))] for _ in range(n)]
    out = []
    for row in support.tolist():
        out.append([(lo, hi) for lo, hi in row if not (math.isnan(lo) or math.isnan(hi))])
    return out


def _support_table(intervals: list, low: float, high: float) -> torch.Tensor | None:
    """Inverse of :func:`support_intervals` (None when every window has the whole support)."""
    if all(len(iv) == 1 and iv[0][0] <= low and iv[0][1] >= high for iv in intervals):
        return None
    J = max(1, max(len(iv) for iv in intervals))
    sup = torch.full((len(intervals), J, 2), math.nan, dtype=torch.float64)
    for n, iv in enumerate(intervals):
        for j, (lo, hi) in enumerate(iv):
            sup[n, j, 0], sup[n, j, 1] = lo, hi
    return sup


def _restricted_rows(support: torch.Tensor, low: float, high: float) -> torch.Tensor:
    """(n,) bool: rows of a support table (n, J, 2) that do not span the whole [low, high] (a row
    of an unrestricted window is the one interval [low, high], then NaN)."""
    whole = torch.isnan(support[:, 1:, 0]).all(1) & (support[:, 0, 0] <= low) & (support[:, 0, 1] >= high)
    return ~whole


def _composite_support(c: ChebyshevLogLik, sequences) -> torch.Tensor | None:
    """The support of every prefix sum (``composite``): the intersection of its windows' supports."""
    if c.support is None:
        return None
    per = support_intervals(c.support, len(c), c.low, c.high)
    rows = []
    for seq in sequences:
        acc = None
        for j in np.asarray(seq, dtype=np.int64):
            acc = per[j] if acc is None else _intersect(acc, per[j])
            rows.append(acc)
    return _support_table(rows, c.low, c.high)


def _composite_table(table: torch.Tensor, sequences, lam: float) -> torch.Tensor:
    """Prefix sums ``Σ_{j≤k} λ^{k−j} t_{s_j}`` along each sequence (rows of table (N, ...))."""
    rows = []
    for seq in sequences:
        seq = torch.as_tensor(np.array(seq, dtype=np.int64))
        t = table[seq]
        acc = t.clone()
        for k in range(1, len(seq)):
            acc[k] = lam * acc[k - 1] + t[k]
        rows.append(acc)
    return torch.cat(rows)


def scan_support(pd_at, idx: torch.Tensor, low: float, high: float, points: int, bisect: int) -> list:
    """Support intervals [(lo, hi), ...] [rad] of rows ``idx`` on [low, high]: ``pd_at(alpha (M, G),
    rows (M,)) -> (M, G) bool`` (where the law exists) on a ``points``-point scan, each change of
    status bisected ``bisect`` times; the interval ends are the last points known to be inside."""
    G = int(points)
    grid = torch.linspace(low, high, G, dtype=torch.float64)
    pd = pd_at(grid.expand(len(idx), G).contiguous(), idx)  # (M, G)
    m, j = torch.nonzero(pd[:, 1:] != pd[:, :-1], as_tuple=True)  # a boundary in (grid[j], grid[j+1])
    lo, hi = grid[j].clone(), grid[j + 1].clone()
    left_pd = pd[m, j]
    for _ in range(int(bisect)):
        if len(m) == 0:
            break
        mid = 0.5 * (lo + hi)
        ok = pd_at(mid[:, None], idx[m])[:, 0]
        same = ok == left_pd
        lo, hi = torch.where(same, mid, lo), torch.where(same, hi, mid)
    edge = torch.where(left_pd, lo, hi)  # the last point known to be inside the support
    bounds = {}
    for mm, jj, e in zip(m.tolist(), j.tolist(), edge.tolist(), strict=True):
        bounds[mm, jj] = e
    out = []
    for r in range(len(idx)):
        ivs, start = [], None
        for g in range(G):
            if pd[r, g] and start is None:
                start = low if g == 0 else bounds[r, g - 1]
            if start is not None and (g == G - 1 or not pd[r, g + 1]):
                ivs.append((float(start), float(high if g == G - 1 else bounds[r, g])))
                start = None
        out.append(ivs)
    return out
