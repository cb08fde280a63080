"""Road frames of a lanelet map: :class:`RoadMap` (seed line, directions) and
:class:`DirectionRoad` (one direction's lanelets in the frame of its left edge)."""

from __future__ import annotations

import numpy as np
import pandas as pd

from svo_infer.data.lanes.geometry import (
    _JOIN_TOL,
    _join,
    _longest_chain,
    _seg_dist,
    lanelet_successors,
    resample_polyline,
)
from svo_infer.data.lanes.table import LANE_TABLE_COLUMNS
from svo_infer.data.roadframe import ReferenceLine
from svo_infer.data.schema import DataError

_END_M = 10.0  # [m] lanelets ending this near the road's end (starting near its start) are its ends
_S_EPS = 0.01  # [m] arc-length slack between consecutive lanelets


class DirectionRoad:
    """The lanelets of one direction of travel in the frame of their reference line.

    Attributes
    ----------
    ref : :class:`~svo_infer.data.roadframe.ReferenceLine` — the road's left edge.
    lanelet_ids : (J,) int.
    lane_of : dict lanelet id -> lane number (1 = leftmost).
    s_range : (J, 2) [m] — each lanelet's arc-length range along ``ref``.
    successors, predecessors : lists of J lists of positions (the lanelet graph: lanelet2's
        routing graph when the lanelets were read with lanelet2, else both bounds' ends
        meeting the next lanelet's starts within 0.1 m; ``graph`` says which).
    through : dict lanelet id -> bool (:meth:`lane_table`).
    """

    def __init__(self, lanelets, ref: ReferenceLine):
        self.ref = ref
        self.lanelets = list(lanelets)
        self.lanelet_ids = np.array([ll.id for ll in self.lanelets], np.int64)
        self._s, self._dl, self._dr = [], [], []
        rng = []
        for ll in self.lanelets:
            n = max(len(ll.left), len(ll.right), int(np.ceil(ll.length / 1.0)) + 1, 2)
            Lr, Rr = resample_polyline(ll.left, n), resample_polyline(ll.right, n)
            sc, _ = ref.to_frenet(0.5 * (Lr + Rr))
            sl, dl = ref.to_frenet(Lr)
            sr, dr = ref.to_frenet(Rr)
            o = np.argsort(sc, kind="stable")
            sc = sc[o]
            self._s.append(sc)
            self._dl.append(np.interp(sc, *_mono(sl, dl)))
            self._dr.append(np.interp(sc, *_mono(sr, dr)))
            rng.append((sc[0], sc[-1]))
        self.s_range = np.array(rng, np.float64).reshape(-1, 2)
        pos = {int(ll.id): j for j, ll in enumerate(self.lanelets)}
        if self.lanelets and all(ll.successors is not None for ll in self.lanelets):
            self.graph = "lanelet2 routing graph"
            self.successors = [
                [pos[i] for i in ll.successors if i in pos] for ll in self.lanelets
            ]
        else:
            self.graph = "shared end points"
            self.successors = lanelet_successors(self.lanelets) if self.lanelets else []
        self.predecessors = [[] for _ in self.lanelets]
        for j, nxt in enumerate(self.successors):
            for k in nxt:
                self.predecessors[k].append(j)
        self.lane_of = self._number_lanes()
        self.through = self._through()

    def _through(self):
        """dict lanelet id -> whether a chain of successors from it reaches the end of the
        mapped road (a lanelet without successors ending within 10 m of the road's end). A
        lanelet that converges into another lane (its successor has a predecessor of the
        successor's lane number, and it has another number) ends there."""
        hi = float(self.s_range[:, 1].max())
        lane = [self.lane_of[int(ll.id)] for ll in self.lanelets]

        def continues(j, k):
            return lane[j] == lane[k] or not any(
                lane[p] == lane[k] for p in self.predecessors[k] if p != j
            )

        memo: dict = {}
        for j in sorted(range(len(self.lanelets)), key=lambda i: -self.s_range[i, 1]):
            # downstream first, so successors are known (ties and cycles: not through)
            nxt = [k for k in self.successors[j] if continues(j, k)]
            if not self.successors[j]:
                memo[j] = bool(self.s_range[j, 1] >= hi - _END_M)
            else:
                memo[j] = any(memo.get(k, False) for k in nxt)
        return {int(ll.id): memo[j] for j, ll in enumerate(self.lanelets)}

    def bounds_at(self, j, s):
        """Left and right bound offsets [m] of lanelet ``j`` (position) at ``s`` (clamped)."""
        return np.interp(s, self._s[j], self._dl[j]), np.interp(s, self._s[j], self._dr[j])

    def _number_lanes(self):
        out = {}
        for j, ll in enumerate(self.lanelets):
            sm = 0.5 * (self.s_range[j, 0] + self.s_range[j, 1])
            lj, rj = self.bounds_at(j, sm)
            cj, wj = 0.5 * (lj + rj), lj - rj
            left = 0
            for k in range(len(self.lanelets)):
                if k == j or not (self.s_range[k, 0] < sm < self.s_range[k, 1]):
                    continue
                lk, rk = self.bounds_at(k, sm)
                if 0.5 * (lk + rk) > cj + 0.5 * min(wj, lk - rk):
                    left += 1
            out[int(ll.id)] = 1 + left
        # the graph: a lanelet numbered like another lanelet beside it (overlapping in s by
        # more than 1 m) while its only predecessor has another number continues its
        # predecessor's lane (a ramp converging into the main lane keeps the ramp's number)
        ids = [int(ll.id) for ll in self.lanelets]
        for j in sorted(range(len(ids)), key=lambda i: self.s_range[i, 0]):
            if len(self.predecessors[j]) != 1:
                continue
            lp = out[ids[self.predecessors[j][0]]]
            if lp == out[ids[j]]:
                continue
            a, b = self.s_range[j]
            clash = any(
                k != j
                and out[ids[k]] == out[ids[j]]
                and min(b, self.s_range[k, 1]) - max(a, self.s_range[k, 0]) > 1.0
                for k in range(len(ids))
            )
            if clash:
                out[ids[j]] = lp
        return out

    def extent(self, s_tol: float = 0.0):
        """``(s_lo, s_hi)`` [m]: the arc-length range of the mapped road, its first and last
        lanelets extended by ``s_tol`` metres along their end tangents."""
        return float(self.s_range[:, 0].min()) - s_tol, float(self.s_range[:, 1].max()) + s_tol

    def _ranges(self, s_tol):
        """(J, 2) arc-length ranges, the lanelets at the road's ends extended by ``s_tol``."""
        lo, hi = self.extent(0.0)
        r = self.s_range.copy()
        first = np.array([not p for p in self.predecessors]) & (r[:, 0] <= lo + max(s_tol, _END_M))
        last = np.array([not q for q in self.successors]) & (r[:, 1] >= hi - max(s_tol, _END_M))
        r[first, 0] = np.minimum(r[first, 0], lo) - s_tol
        r[last, 1] = np.maximum(r[last, 1], hi) + s_tol
        return r

    def locate(self, s, d, tol: float = 1.0, *, s_tol: float = 0.0, vehicle=None):
        """The lanelet holding each Frenet point.

        Parameters
        ----------
        s, d : (n,) [m].
        tol : [m] how far beside a lanelet (laterally) a point may lie.
        s_tol : [m] the lanelets at the road's ends (no predecessor at its start, no
            successor at its end) extend this far along their end tangents (bounds held at
            their end offsets); elsewhere a lanelet spans its own arc-length range.
        vehicle : (n,) ids, rows of a vehicle consecutive and in time order, or None. With
            it, lanes follow the lanelet graph: a vehicle stays in its lanelet (then in that
            lanelet's successors) while it lies inside it, so where lanelets overlap (a
            ramp converging into the main lane) it keeps its lane until its lanelet ends or
            it leaves it; without it (and at a vehicle's first row) the lanelet it lies
            deepest inside.

        Returns
        -------
        lane_id, lanelet_id : (n,) int (0 where uncovered); margin : (n,) [m] — lateral
        distance inside the best lanelet (negative: beside it by that much; -inf: no lanelet
        spans s).
        """
        s = np.asarray(s, np.float64)
        d = np.asarray(d, np.float64)
        n, J = len(s), len(self.lanelets)
        rng = self._ranges(s_tol)
        M = np.full((n, J), -np.inf)
        for j in range(J):
            dl, dr = self.bounds_at(j, s)
            span = (s >= rng[j, 0] - _S_EPS) & (s <= rng[j, 1] + _S_EPS)
            M[:, j] = np.where(span, np.minimum(dl - d, d - dr), -np.inf)
        arg = np.argmax(M, axis=1) if J else np.zeros(n, np.int64)
        if vehicle is not None and n:
            arg = self._follow(M, arg, np.asarray(vehicle))
        best = M[np.arange(n), arg] if J else np.full(n, -np.inf)
        ok = np.isfinite(best) & (best >= -tol)
        lid = np.where(ok, self.lanelet_ids[arg] if J else 0, 0)
        lanes = (
            np.array([self.lane_of.get(int(i), 0) for i in lid], np.int64)
            if n
            else np.zeros(0, np.int64)
        )
        return np.where(ok, lanes, 0), lid, best

    def _follow(self, M, arg, vehicle):
        """Lanelet per row along the graph (see :meth:`locate`): (n,) positions."""
        out = arg.copy()
        inside = M >= 0.0
        # only rows inside two or more lanelets (or whose vehicle was elsewhere) can differ
        new_vehicle = np.r_[True, vehicle[1:] != vehicle[:-1]]
        for i in range(len(arg)):
            if new_vehicle[i]:
                continue
            p = out[i - 1]
            if inside[i, p]:
                out[i] = p
                continue
            nxt = [q for q in self.successors[p] if inside[i, q]]
            if nxt:
                out[i] = max(nxt, key=lambda q: M[i, q])
        return out

    def lane_table(self, piece_m: float = 10.0) -> pd.DataFrame:
        """Lane geometry along ``ref``: columns :data:`LANE_TABLE_COLUMNS` (``s_start``,
        ``s_end``, ``d_centre``, ``width`` [m]; ``through``: the lanelet's chain of
        successors reaches the end of the mapped road, False for lanes that end, e.g. an
        on-ramp); one row per piece of at most ``piece_m`` metres of each lanelet."""
        rows = []
        for j, ll in enumerate(self.lanelets):
            s0, s1 = self.s_range[j]
            k = max(1, int(np.ceil((s1 - s0) / piece_m)))
            edges = np.linspace(s0, s1, k + 1)
            for a, b in zip(edges[:-1], edges[1:], strict=False):
                ss = np.linspace(a, b, 5)
                dl, dr = self.bounds_at(j, ss)
                rows.append(
                    (
                        self.lane_of[int(ll.id)],
                        float(a),
                        float(b),
                        float(np.mean(0.5 * (dl + dr))),
                        float(np.mean(dl - dr)),
                        int(ll.id),
                        bool(self.through[int(ll.id)]),
                    )
                )
        return pd.DataFrame(rows, columns=LANE_TABLE_COLUMNS)


def _mono(s, v):
    o = np.argsort(s, kind="stable")
    return s[o], v[o]


class RoadMap:
    """Road frames of a lanelet map: a seed line and up to two directions of travel.

    Parameters
    ----------
    lanelets : list of :class:`Lanelet`.
    source : name used in messages.

    Attributes
    ----------
    seed : :class:`~svo_infer.data.roadframe.ReferenceLine` — centreline of the longest
        chain of lanelets.
    directions : dict ``+1`` / ``-1`` -> :class:`DirectionRoad` (along / against the seed;
        absent when the map has no lanelet in that direction).
    ignored : list of lanelet ids that run across the seed (neither direction).
    """

    def __init__(self, lanelets, source: str = "<map>"):
        lanelets = [ll for ll in lanelets if len(ll.left) >= 2 and len(ll.right) >= 2]
        if not lanelets:
            raise DataError(f"{source}: no lanelets")
        self.source = source
        self.lanelets = lanelets
        length = [ll.length for ll in lanelets]
        succ = lanelet_successors(lanelets)
        chain = _longest_chain(range(len(lanelets)), succ, length)
        self.seed = ReferenceLine(_join([lanelets[i].centreline() for i in chain]))
        groups: dict = {1: [], -1: []}
        self.ignored = []
        for i, ll in enumerate(lanelets):
            c = ll.centreline()
            s, _ = self.seed.to_frenet(c)
            h = np.diff(c, axis=0)
            hd = np.arctan2(h[:, 1], h[:, 0])
            cos = float(np.mean(np.cos(hd - self.seed.heading(0.5 * (s[1:] + s[:-1])))))
            if cos > 0.5:
                groups[1].append(i)
            elif cos < -0.5:
                groups[-1].append(i)
            else:
                self.ignored.append(int(ll.id))
        self.directions = {}
        for sign, idx in groups.items():
            if not idx:
                continue
            self.directions[sign] = DirectionRoad(
                [lanelets[i] for i in idx], self._edge(idx, succ, length, sign)
            )

    def _edge(self, idx, succ, length, sign):
        """Left bound of the longest chain of leftmost lanelets of one direction."""
        ls = self.lanelets
        leftmost = []
        for i in idx:  # leftmost: most of its left bound is nobody's right bound
            pts = resample_polyline(ls[i].left, 5)
            near = np.zeros(5, bool)
            for k in idx:
                if k != i:
                    near |= _seg_dist(pts, ls[k].right) < _JOIN_TOL
            if near.sum() < 3:
                leftmost.append(i)
        if not leftmost:  # degenerate: the lanelet farthest to the left of the seed
            off = [sign * float(np.mean(self.seed.to_frenet(ls[i].left)[1])) for i in idx]
            leftmost = [idx[int(np.argmax(off))]]
        chain = _longest_chain(leftmost, succ, length)
        return ReferenceLine(_join([ls[i].left for i in chain]))

