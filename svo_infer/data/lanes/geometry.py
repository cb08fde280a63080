"""Lanelet geometry: the :class:`Lanelet`, polylines, orientation, successors and chains."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

_JOIN_TOL = 0.1  # [m] end points of joined bounds


@dataclass
class Lanelet:
    """One lanelet: ``left``, ``right`` (n, 2) / (m, 2) polylines [m] in the direction of
    travel; ``id``; ``subtype`` (lanelet2 ``subtype`` tag or CommonRoad lanelet type);
    ``attributes`` (the source's tags); ``successors``: ids of the lanelets following it in
    lanelet2's routing graph (read with lanelet2), or None (then from the geometry: shared
    end points, :func:`lanelet_successors`)."""

    id: int
    left: np.ndarray
    right: np.ndarray
    subtype: str = "road"
    attributes: dict = field(default_factory=dict)
    successors: list | None = None

    def centreline(self, step: float = 1.0) -> np.ndarray:
        """(M, 2) centreline [m]: both bounds resampled at the same arc-length fractions
        (at most ``step`` apart) and averaged."""
        n = max(len(self.left), len(self.right), int(np.ceil(self.length / step)) + 1, 2)
        return 0.5 * (resample_polyline(self.left, n) + resample_polyline(self.right, n))

    @property
    def length(self) -> float:
        """Mean length of the two bounds [m]."""
        return 0.5 * (_plen(self.left) + _plen(self.right))


def _plen(p):
    return float(np.hypot(*np.diff(p, axis=0).T).sum()) if len(p) > 1 else 0.0


def resample_polyline(p, n):
    """``n`` points at equal arc-length fractions along polyline ``p``."""
    p = np.asarray(p, np.float64)
    c = np.r_[0.0, np.cumsum(np.hypot(*np.diff(p, axis=0).T))]
    if c[-1] <= 0:
        return np.repeat(p[:1], n, axis=0)
    f = np.linspace(0.0, c[-1], n)
    return np.stack([np.interp(f, c, p[:, 0]), np.interp(f, c, p[:, 1])], 1)


def orient_lanelet(left, right):
    """Orient a lanelet's bounds as lanelet2 does; returns ``(left, right)``.

    The right bound is reversed when it runs against the left one (its start is nearer the
    left bound's end); then, when the left bound lies to the RIGHT of the direction of travel
    (negative cross product of the mean direction and the right-to-left vector), both are
    reversed.
    """
    L = np.asarray(left, np.float64)
    R = np.asarray(right, np.float64)
    same = np.hypot(*(L[0] - R[0])) + np.hypot(*(L[-1] - R[-1]))
    opp = np.hypot(*(L[0] - R[-1])) + np.hypot(*(L[-1] - R[0]))
    if opp < same:
        R = R[::-1]
    direction = (L[-1] - L[0]) + (R[-1] - R[0])
    across = L.mean(0) - R.mean(0)
    if direction[0] * across[1] - direction[1] * across[0] < 0:
        L, R = L[::-1], R[::-1]
    return L.copy(), R.copy()



def _seg_dist(points, poly):
    """Distance [m] from each of ``points`` (k, 2) to polyline ``poly`` (m, 2)."""
    a, b = poly[:-1], poly[1:]
    ab = b - a
    L2 = np.maximum((ab * ab).sum(1), 1e-18)
    ap = points[:, None, :] - a[None]
    t = np.clip((ap * ab[None]).sum(-1) / L2[None], 0.0, 1.0)
    foot = a[None] + t[..., None] * ab[None]
    return np.sqrt(((points[:, None, :] - foot) ** 2).sum(-1)).min(1)


def same_line(p, q, tol=0.1):
    """Whether polyline ``p`` lies on polyline ``q`` (5 points along p within ``tol``)."""
    return bool((_seg_dist(resample_polyline(p, 5), q) < tol).all())


def lanelet_successors(lanelets):
    """Successor lanelet indices of each lanelet (its bounds' ends meet the other's starts)."""
    ends_l = np.array([ll.left[-1] for ll in lanelets])
    ends_r = np.array([ll.right[-1] for ll in lanelets])
    st_l = np.array([ll.left[0] for ll in lanelets])
    st_r = np.array([ll.right[0] for ll in lanelets])
    dl = np.hypot(*(ends_l[:, None] - st_l[None]).transpose(2, 0, 1))
    dr = np.hypot(*(ends_r[:, None] - st_r[None]).transpose(2, 0, 1))
    m = (dl < _JOIN_TOL) & (dr < _JOIN_TOL)
    np.fill_diagonal(m, False)
    return [list(np.flatnonzero(m[i])) for i in range(len(lanelets))]


def _longest_chain(idx, succ, length):
    """Longest path (by length) through the successor graph restricted to ``idx``."""
    allowed = set(idx)
    best: dict = {}

    def walk(i, stack):
        if i in best:
            return best[i]
        stack.add(i)
        tail = (0.0, [])
        for j in succ[i]:
            if j in allowed and j not in stack:
                cand = walk(j, stack)
                if cand[0] > tail[0]:
                    tail = cand
        stack.discard(i)
        best[i] = (length[i] + tail[0], [i] + tail[1])
        return best[i]

    out = (0.0, [])
    for i in sorted(idx):  # ties (within 1 mm) go to the chain found first (lowest index)
        c = walk(i, set())
        if c[0] > out[0] + 1e-3:
            out = c
    return out[1]


def _join(polys):
    pts = [polys[0]]
    for p in polys[1:]:
        pts.append(p[1:] if np.hypot(*(p[0] - pts[-1][-1])) < _JOIN_TOL else p)
    return np.concatenate(pts)

