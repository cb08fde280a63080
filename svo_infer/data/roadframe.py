"""Road frames shared by the loaders: a reference line with arc length and a Frenet
projection, the Savitzky-Golay smoothing and differentiation every loader uses, and a
reference line fitted to the traffic when there is no map.

Frenet frame. A :class:`ReferenceLine` is a smooth curve ``r(s)`` in world coordinates
(metres) parametrised by arc length ``s`` in the direction of travel; a point ``p`` has
coordinates ``(s, d)`` with ``p = r(s) + d n(s)``, ``n`` the unit normal to the LEFT of the
tangent ``t`` (``n = (-t_y, t_x)``). So ``d`` is positive to the driver's left, as in the
canonical table (:mod:`svo_infer.data.schema`).

Kinematics on a curved road. The canonical ``x, y, vx, vy, ax, ay`` of a loader that uses a
reference line are ``s, d`` smoothed (:func:`savgol_segments`) and the first and second
time derivatives of the same local fits: ``vx = ds/dt``, ``vy = dd/dt``. Raw positions are
never differentiated. ``ds/dt`` is the rate along the REFERENCE; the ground speed of a vehicle
at offset ``d`` is ``hypot((1 - kappa d) ds/dt, dd/dt)`` (``kappa`` the reference's curvature)
— see :meth:`ReferenceLine.velocity_to_cartesian`. The canonical ``speed`` stays
``hypot(vx, vy)`` (the frame in which the double integrator of the estimator is exact), and
loaders report ``max |kappa d|`` in ``attrs["road"]`` so the distortion is known.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

__all__ = [
    "ReferenceLine",
    "savgol_segments",
    "window_frames",
    "segment_starts",
    "smooth_frenet",
    "fit_reference",
    "lane_peaks",
]


# ----------------------------------------------------------------------------------------------
# smoothing and differentiation (one implementation: NGSIM, INTERACTION and CommonRoad use it)


def window_frames(smooth_s: float, frame_rate: float, minimum: int = 5) -> int:
    """Savitzky-Golay window in frames: ``round(smooth_s * frame_rate)`` made odd (rounded
    up), at least ``minimum`` (5: a cubic needs 4 points and the window must be odd)."""
    w = int(round(float(smooth_s) * float(frame_rate)))
    return max(int(minimum), w if w % 2 else w + 1)


def segment_starts(keys, frames, step: int = 1) -> np.ndarray:
    """Start positions of contiguous segments in rows sorted by (key, frame).

    Parameters
    ----------
    keys : sequence of 1-D arrays, shape (n,) each — the track key (e.g. recording and vehicle
        id); a new segment starts where any key changes.
    frames : (n,) int — frame numbers; a new segment also starts where consecutive frames
        differ by anything other than ``step``.

    Returns
    -------
    (m,) int — row positions where segments start (0 first; empty for n = 0).
    """
    frames = np.asarray(frames)
    n = len(frames)
    if n == 0:
        return np.zeros(0, np.int64)
    new = np.diff(frames) != step
    for k in keys:
        k = np.asarray(k)
        new |= k[1:] != k[:-1]
    return np.flatnonzero(np.r_[True, new])


def _end_fit_rows(w: int, order: int, dt: float):
    """Fits of degree ``order`` to the points of a centred window of ``w`` frames that lie in
    the segment, for the first ``w // 2`` frames: a list of (3, h + 1 + i) arrays (value, first
    and second derivative at frame ``i`` of the least-squares fit to frames ``0 .. i + h``)."""
    h = w // 2
    out = []
    for i in range(h):
        k = np.arange(i + h + 1, dtype=np.float64)
        c = 0.5 * (i + h)  # centred abscissa (conditioning)
        pinv = np.linalg.pinv(np.vander(k - c, order + 1, increasing=True))
        x = float(i) - c
        rows = np.zeros((3, len(k)))
        for p in range(order + 1):
            rows[0] += x**p * pinv[p]
            if p >= 1:
                rows[1] += p * x ** (p - 1) * pinv[p] / dt
            if p >= 2:
                rows[2] += p * (p - 1) * x ** (p - 2) * pinv[p] / dt**2
        out.append(rows)
    return out


def savgol_segments(values, seg_starts, window: int, dt: float, order: int = 3, end_order=None):
    """Cubic Savitzky-Golay smoothing and differentiation within each contiguous segment.

    Parameters
    ----------
    values : (n,) float — a coordinate [m], rows sorted by track and frame.
    seg_starts : (m,) int — segment start positions (:func:`segment_starts`).
    window : int, odd — window in frames; shortened to the segment when the segment is
        shorter (to its length, made odd). Segments need at least ``order + 2`` frames.
    dt : float — frame interval [s].
    order : polynomial order (3) of the centred fits.
    end_order : polynomial order of the fits in the first and last ``window // 2`` frames
        (default ``min(order, 2)``).

    Returns
    -------
    pos, vel, acc : (n,) float each — the smoothed values [m] and their first [m/s] and
        second [m/s²] derivatives from local polynomial fits. Where the centred window fits
        in the segment they are ``scipy.signal.savgol_filter(..., deriv=0, 1, 2)`` (order
        ``order``). In the first and last ``window // 2`` frames (the ends) they come from a
        fit of order ``end_order`` to the frames of the centred window that exist (the window
        cut at the segment's end: ``window // 2 + 1`` frames at the end frame).
        ``savgol_filter(..., mode="interp")`` instead evaluates one cubic fitted to the last
        full window at its edge, where its second derivative carries 5.7 times the noise of
        the centred estimate (window 11; here 4.8 times, and two thirds of the old figure one
        to three frames from the end): on real tracks, accelerations above 15 m/s² in the
        last two frames. The cut window also follows the track to its last frame (a single quadratic
        over the last full window misses the jerk: 0.06 m/s error on the simulator's tracks;
        the acceleration of the nearest centred fit, 0.08 m/s² on the NGSIM round trip).
        Exact for polynomials of order ``end_order`` (constant acceleration) at every frame;
        interior values are unchanged.
    """
    from scipy.signal import savgol_filter  # imported here: scipy.signal costs ~0.8 s at import

    v = np.asarray(values, dtype=np.float64)
    n = len(v)
    end_order = min(int(order), 2) if end_order is None else int(end_order)
    pos, vel, acc = np.empty(n), np.empty(n), np.empty(n)
    bounds = np.append(np.asarray(seg_starts, dtype=np.int64), n)
    ends: dict = {}
    for a, b in zip(bounds[:-1], bounds[1:], strict=False):
        m = b - a
        w = min(window, m if m % 2 else m - 1)
        seg = v[a:b]
        pos[a:b] = savgol_filter(seg, w, order, mode="interp")
        vel[a:b] = savgol_filter(seg, w, order, deriv=1, delta=dt, mode="interp")
        acc[a:b] = savgol_filter(seg, w, order, deriv=2, delta=dt, mode="interp")
        if end_order == order:
            continue
        if w not in ends:
            ends[w] = _end_fit_rows(w, end_order, dt)
        back = seg[::-1]
        for i, rows in enumerate(ends[w]):
            k = rows.shape[1]
            pos[a + i], vel[a + i], acc[a + i] = rows @ seg[:k]
            q0, q1, q2 = rows @ back[:k]  # the same fit backwards in time: the slope flips
            pos[b - 1 - i], vel[b - 1 - i], acc[b - 1 - i] = q0, -q1, q2
    return pos, vel, acc


def smooth_frenet(s, d, seg_starts, window: int, dt: float) -> dict:
    """Smoothed Frenet positions and their derivatives: the canonical ``x, y, vx, vy, ax, ay``.

    ``s, d`` : (n,) [m] raw Frenet coordinates (:meth:`ReferenceLine.to_frenet`) in rows
    sorted by track and frame; returns a dict of (n,) arrays ``x = s~``, ``y = d~``,
    ``vx = ds~/dt``, ``vy = dd~/dt``, ``ax``, ``ay`` (``~``: :func:`savgol_segments`).
    """
    out = {}
    for name, v in (("x", s), ("y", d)):
        p, v1, v2 = savgol_segments(v, seg_starts, window, dt)
        out[name], out["v" + name], out["a" + name] = p, v1, v2
    return out


# ----------------------------------------------------------------------------------------------
# the reference line

_GL_X = np.array([-np.sqrt(3.0 / 5.0), 0.0, np.sqrt(3.0 / 5.0)])  # 3-point Gauss-Legendre
_GL_W = np.array([5.0, 8.0, 5.0]) / 9.0


class ReferenceLine:
    """A smooth reference curve in world coordinates with arc length and a Frenet frame.

    Parameters
    ----------
    xy : (N, 2) float, N >= 2 — vertices [m] in the direction of travel (e.g. a lane
        boundary's nodes). Consecutive duplicates are removed.

    The curve is the cubic spline (not-a-knot; a straight segment for 2 vertices, a parabola
    for 3) through the vertices, parametrised by their chord length ``u``; the arc length
    ``s(u)`` is integrated numerically (3-point Gauss-Legendre on sub-intervals of at most
    0.5 m; error far below 1e-6 m on road curvatures). Beyond its ends the line continues
    straight along the end tangents, so every point has Frenet coordinates.
    """

    def __init__(self, xy, *, max_step: float = 0.5):
        from scipy.interpolate import CubicSpline
        from scipy.spatial import cKDTree

        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        if not np.isfinite(xy).all():
            raise ValueError("ReferenceLine: vertices must be finite")
        step = np.hypot(*np.diff(xy, axis=0).T)
        keep = np.r_[True, step > 1e-9]
        xy = xy[keep]
        if len(xy) < 2:
            raise ValueError("ReferenceLine: needs at least 2 distinct vertices")
        u = np.r_[0.0, np.cumsum(np.hypot(*np.diff(xy, axis=0).T))]
        self.vertices = xy
        self._r = CubicSpline(u, xy, axis=0)
        # dense grid in u: every knot interval split into pieces of at most max_step
        pieces = np.maximum(1, np.ceil(np.diff(u) / max_step).astype(int))
        ud = np.concatenate(
            [
                np.linspace(a, b, k, endpoint=False)
                for a, b, k in zip(u[:-1], u[1:], pieces, strict=False)
            ]
            + [u[-1:]]
        )
        a, b = ud[:-1], ud[1:]
        mid, half = 0.5 * (a + b), 0.5 * (b - a)
        q = mid[:, None] + half[:, None] * _GL_X[None, :]
        speed = np.linalg.norm(self._r(q.ravel(), 1), axis=-1).reshape(q.shape)
        ds = half * (speed * _GL_W).sum(1)
        sd = np.r_[0.0, np.cumsum(ds)]
        self._ud, self._sd = ud, sd
        self._s_of_u = CubicSpline(ud, sd)
        self._u_of_s = CubicSpline(sd, ud)
        self.length = float(sd[-1])
        self._pts = self._r(ud)
        self._tree = cKDTree(self._pts)
        self._u_end = float(u[-1])

    # -- evaluation ----------------------------------------------------------------------------
    def _u(self, s):
        return self._u_of_s(np.clip(s, 0.0, self.length))

    def point(self, s):
        """World position(s) ``r(s)`` [m], shape ``s.shape + (2,)`` (straight beyond the ends)."""
        s = np.asarray(s, dtype=np.float64)
        sc = np.clip(s, 0.0, self.length)
        p = self._r(self._u(sc))
        t = self.tangent(sc)
        return p + (s - sc)[..., None] * t

    def tangent(self, s):
        """Unit tangent(s), shape ``s.shape + (2,)`` (constant beyond the ends)."""
        d1 = self._r(self._u(np.asarray(s, dtype=np.float64)), 1)
        return d1 / np.linalg.norm(d1, axis=-1, keepdims=True)

    def normal(self, s):
        """Unit normal(s) to the LEFT of the tangent, ``(-t_y, t_x)``."""
        t = self.tangent(s)
        return np.stack([-t[..., 1], t[..., 0]], axis=-1)

    def heading(self, s):
        """Heading [rad] of the tangent, ``atan2(t_y, t_x)`` (world frame, counter-clockwise)."""
        t = self.tangent(s)
        return np.arctan2(t[..., 1], t[..., 0])

    def curvature(self, s):
        """Signed curvature kappa [1/m] (positive = turning left); 0 beyond the ends."""
        s = np.asarray(s, dtype=np.float64)
        u = self._u(s)
        d1, d2 = self._r(u, 1), self._r(u, 2)
        k = (d1[..., 0] * d2[..., 1] - d1[..., 1] * d2[..., 0]) / np.linalg.norm(d1, axis=-1) ** 3
        return np.where((s < 0) | (s > self.length), 0.0, k)

    # -- projections ---------------------------------------------------------------------------
    def to_frenet(self, x, y=None):
        """Frenet coordinates of world points.

        Parameters
        ----------
        x, y : array_like [m], same shape — or ``x`` of shape (..., 2) and ``y`` None.

        Returns
        -------
        s, d : arrays [m] of the input shape — arc length of the closest point of the line
            (Newton iterations from the nearest vertex of a 0.5 m grid; converged to 1e-9 m)
            and the signed offset, positive to the LEFT. Points beyond an end are measured
            along the end's straight continuation (``s < 0`` or ``s > length``).
        """
        if y is None:
            p = np.asarray(x, dtype=np.float64)
        else:
            p = np.stack(
                np.broadcast_arrays(np.asarray(x, np.float64), np.asarray(y, np.float64)), -1
            )
        shape = p.shape[:-1]
        p = p.reshape(-1, 2)
        if len(p) == 0:
            return np.zeros(shape), np.zeros(shape)
        _, idx = self._tree.query(p)
        u = self._ud[idx]
        for _ in range(20):
            r, r1, r2 = self._r(u), self._r(u, 1), self._r(u, 2)
            diff = r - p
            g = (r1 * diff).sum(1)
            h = (r1 * r1).sum(1) + (r2 * diff).sum(1)
            h = np.where(h > 0.1, h, (r1 * r1).sum(1))
            du = np.clip(g / h, -2.0, 2.0)
            u_new = np.clip(u - du, 0.0, self._u_end)
            done = np.abs(u_new - u).max() < 1e-10
            u = u_new
            if done:
                break
        s = self._s_of_u(u)
        r, r1 = self._r(u), self._r(u, 1)
        t = r1 / np.linalg.norm(r1, axis=1, keepdims=True)
        n = np.stack([-t[:, 1], t[:, 0]], 1)
        diff = p - r
        d = (diff * n).sum(1)
        along = (diff * t).sum(1)
        beyond = ((u <= 0.0) & (along < 0)) | ((u >= self._u_end) & (along > 0))
        s = np.where(beyond, np.where(u <= 0.0, 0.0, self.length) + along, s)
        return s.reshape(shape), d.reshape(shape)

    def to_cartesian(self, s, d):
        """World positions [m] of Frenet points: ``x, y`` arrays of the broadcast shape."""
        s, d = np.broadcast_arrays(np.asarray(s, np.float64), np.asarray(d, np.float64))
        p = self.point(s) + d[..., None] * self.normal(s)
        return p[..., 0], p[..., 1]

    def velocity_to_cartesian(self, s, d, vs, vd):
        """World velocity [m/s] of Frenet motion ``(ds/dt, dd/dt) = (vs, vd)`` at ``(s, d)``:
        ``(1 - kappa d) vs t + vd n``; returns ``(vx, vy)``."""
        k = self.curvature(s)
        t, n = self.tangent(s), self.normal(s)
        v = ((1.0 - k * d) * vs)[..., None] * t + np.asarray(vd, np.float64)[..., None] * n
        return v[..., 0], v[..., 1]

    def velocity_to_frenet(self, s, d, vx, vy):
        """Inverse of :meth:`velocity_to_cartesian`: ``(ds/dt, dd/dt)`` [m/s]."""
        k = self.curvature(s)
        t, n = self.tangent(s), self.normal(s)
        v = np.stack(
            np.broadcast_arrays(np.asarray(vx, np.float64), np.asarray(vy, np.float64)), -1
        )
        return (v * t).sum(-1) / (1.0 - k * d), (v * n).sum(-1)

    # -- derived lines -------------------------------------------------------------------------
    def sample(self, step: float = 1.0, s0: float = 0.0, s1: float | None = None):
        """Points [m] every ``step`` metres of arc length from ``s0`` to ``s1`` (default the
        end), both ends included: shape (M, 2)."""
        s1 = self.length if s1 is None else float(s1)
        m = max(2, int(np.ceil((s1 - s0) / step)) + 1)
        return np.stack(self.to_cartesian(np.linspace(s0, s1, m), 0.0), -1)

    def offset(self, d: float, step: float = 1.0) -> ReferenceLine:
        """The parallel line at lateral offset ``d`` [m] (sampled every ``step`` m); its arc
        length differs from this one's by ``-kappa d`` per metre."""
        s = np.linspace(0.0, self.length, max(2, int(np.ceil(self.length / step)) + 1))
        return ReferenceLine(np.stack(self.to_cartesian(s, d), -1))

    def reversed(self) -> ReferenceLine:
        """The same curve traversed the other way (``s -> length - s``, ``d -> -d``)."""
        return ReferenceLine(self.vertices[::-1])


# ----------------------------------------------------------------------------------------------
# a reference line fitted to the traffic (no map)


def lane_peaks(d, lane_width: float = 3.7, bin_m: float = 0.1, sigma_m: float = 0.3):
    """Lane centres [m] from the distribution of lateral offsets, leftmost (largest) first.

    A histogram of ``d`` in ``bin_m`` bins smoothed by a Gaussian of ``sigma_m``; its local
    maxima above 5 % of the highest; peaks closer than half a lane width are merged (the
    higher one kept); each is then refined to the median of the offsets within a quarter
    lane width of it. Returns a 1-D array (at least one centre: the median when there are no
    peaks).
    """
    d = np.asarray(d, dtype=np.float64)
    d = d[np.isfinite(d)]
    if len(d) == 0:
        return np.zeros(1)
    lo, hi = d.min() - 3 * sigma_m, d.max() + 3 * sigma_m
    nb = max(3, int(np.ceil((hi - lo) / bin_m)))
    h, edges = np.histogram(d, bins=nb, range=(lo, hi))
    centres = 0.5 * (edges[:-1] + edges[1:])
    k = np.arange(-int(4 * sigma_m / bin_m), int(4 * sigma_m / bin_m) + 1) * bin_m
    ker = np.exp(-0.5 * (k / sigma_m) ** 2)
    hs = np.convolve(np.pad(h.astype(np.float64), len(ker) // 2), ker / ker.sum(), mode="valid")
    peak = (
        np.flatnonzero((hs[1:-1] >= hs[:-2]) & (hs[1:-1] > hs[2:]) & (hs[1:-1] >= 0.05 * hs.max()))
        + 1
    )
    if len(peak) == 0:
        return np.array([float(np.median(d))])
    order = peak[np.argsort(-hs[peak], kind="stable")]
    kept: list[int] = []
    for p in order:
        if all(abs(centres[p] - centres[q]) >= 0.5 * lane_width for q in kept):
            kept.append(p)
    # refine each peak: the median of the offsets within a quarter lane width of it
    out = []
    for p in kept:
        near = d[np.abs(d - centres[p]) <= 0.25 * lane_width]
        out.append(float(np.median(near)) if len(near) else float(centres[p]))
    return np.sort(np.array(out))[::-1].copy()


def _fit_line(points, bin_m, smooth_m):
    """Smoothing-spline centre line of ``points`` along their principal direction."""
    from scipy.interpolate import make_smoothing_spline

    c = points.mean(0)
    cov = np.cov((points - c).T) if len(points) > 2 else np.eye(2)
    w, v = np.linalg.eigh(cov)
    e1 = v[:, np.argmax(w)]
    e2 = np.array([-e1[1], e1[0]])
    u = (points - c) @ e1
    vv = (points - c) @ e2
    b = np.floor((u - u.min()) / bin_m).astype(np.int64)
    g = pd.DataFrame({"b": b, "u": u, "v": vv}).groupby("b")
    stats = g.agg(u=("u", "mean"), v=("v", "median"), n=("v", "size"))
    ok = stats["n"] >= 3
    if ok.sum() >= 4:
        stats = stats[ok]
    ub, vb, nb = stats["u"].to_numpy(), stats["v"].to_numpy(), stats["n"].to_numpy()
    w = np.sqrt(nb)
    # a cubic trend, then a smoothing spline of the residual: the spline's natural end
    # conditions (zero second derivative) then bend the trend's curvature, not the road's
    deg = min(3, len(ub) - 1)
    trend = np.poly1d(np.polyfit(ub, vb, deg, w=w)) if deg >= 0 else np.poly1d([0.0])
    ug = np.linspace(u.min(), u.max(), max(2, int(np.ceil((u.max() - u.min()) / 1.0)) + 1))
    vg = trend(ug)
    if len(ub) >= 6:
        # lam from the smoothing length: equivalent-kernel half-width smooth_m metres
        # (Silverman 1984: h = (lam / (density * weight))^(1/4), density = 1 / bin_m)
        lam = None if smooth_m is None else float(smooth_m) ** 4 * float(w.mean()) / bin_m
        f = make_smoothing_spline(ub, vb - trend(ub), w=w, lam=lam)
        vg = vg + f(ug)
    pts = c + ug[:, None] * e1 + vg[:, None] * e2
    return ReferenceLine(pts), e1


def _fit_heading_line(points, heading, bin_m):
    """Line whose direction follows the median heading of each bin along the principal
    direction (insensitive to which lanes are used), through the points' median offset."""
    from scipy.interpolate import make_smoothing_spline

    c = points.mean(0)
    cov = np.cov((points - c).T) if len(points) > 2 else np.eye(2)
    w, v = np.linalg.eigh(cov)
    e1 = v[:, np.argmax(w)]
    th1 = np.arctan2(e1[1], e1[0])
    if np.median(np.cos(heading - th1)) < 0:
        e1, th1 = -e1, th1 + np.pi
    e2 = np.array([-e1[1], e1[0]])
    u = (points - c) @ e1
    vv = (points - c) @ e2
    # heading relative to the axis, modulo pi: both directions of travel give the same slope
    rel = np.mod(heading - th1 + 0.5 * np.pi, np.pi) - 0.5 * np.pi
    slope = np.tan(np.clip(rel, -1.3, 1.3))
    b = np.floor((u - u.min()) / bin_m).astype(np.int64)
    stats = (
        pd.DataFrame({"b": b, "u": u, "m": slope})
        .groupby("b")
        .agg(u=("u", "mean"), m=("m", "median"), n=("m", "size"))
    )
    ub, mb, nb = stats["u"].to_numpy(), stats["m"].to_numpy(), stats["n"].to_numpy()
    ug = np.linspace(u.min(), u.max(), max(2, int(np.ceil((u.max() - u.min()) / 1.0)) + 1))
    if len(ub) >= 6:
        mg = make_smoothing_spline(ub, mb, w=np.sqrt(nb))(ug)
    else:
        mg = np.poly1d(np.polyfit(ub, mb, min(1, len(ub) - 1), w=np.sqrt(nb)))(ug)
    vg = np.r_[0.0, np.cumsum(0.5 * (mg[1:] + mg[:-1]) * np.diff(ug))]
    vg += np.median(vv - np.interp(u, ug, vg))
    return ReferenceLine(c + ug[:, None] * e1 + vg[:, None] * e2)


def fit_reference(
    x,
    y,
    *,
    heading=None,
    lane_width: float = 3.7,
    bin_m: float = 5.0,
    n_iter: int = 3,
    smooth_m: float | None = None,
):
    """A reference line fitted to traffic of one direction, placed at the road's left edge.

    Parameters
    ----------
    x, y : (n,) [m] — pooled world positions of the vehicles (all frames).
    heading : (n,) [rad] or None — the vehicles' headings (or directions of motion); the line
        is oriented so that the median of ``cos(heading - line heading)`` is positive
        (without headings it runs along the +principal axis, whose sign is arbitrary).
    lane_width : nominal lane width [m] (used when only one lane is seen).
    bin_m : bin width [m] along the principal direction.
    n_iter : iterations of the lane-collapse refit (below).
    smooth_m : smoothing length [m]: the spline's penalty is set so that its equivalent
        kernel has this half-width (``lam = smooth_m^4 * mean weight / bin_m``); None chooses
        ``lam`` by generalised cross-validation (:func:`scipy.interpolate.make_smoothing_spline`).

    Method (documented, deterministic):

    1. order the points along their principal direction (PCA) and bin them every ``bin_m``
       metres. With headings, a first line follows the bins' median heading (a smoothing
       spline of the slope, integrated) — insensitive to which lanes carry the traffic;
       without, it is fitted to the bins' median lateral coordinate. Lines fitted to
       positions are a cubic trend plus a smoothing spline of the bin medians' residual
       (weights ``sqrt(count)``, smoothing length ``smooth_m``);
    2. find the lanes as peaks of the lateral-offset histogram (:func:`lane_peaks`), move
       every point sideways by its lane's offset from the most used lane onto that lane's
       line and refit (repeated ``n_iter`` times) — so the line follows the road, not the
       changing mix of lanes;
    3. shift the line to the left edge of the leftmost lane (its centre + half the median
       spacing between lane centres, or ``lane_width``), so ``d`` is measured from the left
       road edge like NGSIM's and the simulator's ``y`` (lane ``k`` centred near
       ``-(k - 1/2) w``).

    Returns
    -------
    ref : :class:`ReferenceLine`
    info : dict — ``rms_residual_m`` (RMS of the lateral offsets about their lane centres,
        the fit's residual), ``lane_centres_m`` (offsets of the lane centres from ``ref``,
        leftmost first), ``lane_width_m``, ``n_points``, ``bin_m``.
    """
    P = np.stack([np.asarray(x, np.float64), np.asarray(y, np.float64)], 1)
    if len(P) < 2:
        raise ValueError("fit_reference: needs at least 2 points")
    Q = P.copy()
    ref = None
    for it in range(max(1, n_iter) + 1):
        if it == 0 and heading is not None:
            ref = _fit_heading_line(P, np.asarray(heading, np.float64), bin_m)
        else:
            ref, _ = _fit_line(Q, bin_m, smooth_m)
        if heading is not None:
            s0, _ = ref.to_frenet(P)
            if np.median(np.cos(np.asarray(heading, np.float64) - ref.heading(s0))) < 0:
                ref = ref.reversed()
        s, d = ref.to_frenet(P)
        centres = lane_peaks(d, lane_width)
        k = np.argmin(np.abs(d[:, None] - centres[None, :]), axis=1)
        if it == max(1, n_iter):
            break
        anchor = centres[np.argmax(np.bincount(k, minlength=len(centres)))]
        Q = P - (centres[k] - anchor)[:, None] * ref.normal(s)
    w = float(np.median(-np.diff(centres))) if len(centres) > 1 else float(lane_width)
    edge = float(centres[0] + 0.5 * w)
    rms = float(np.sqrt(np.mean((d - centres[k]) ** 2)))
    out = ref.offset(edge)
    return out, {
        "rms_residual_m": rms,
        "lane_centres_m": [float(c - edge) for c in centres],
        "lane_width_m": w,
        "n_points": int(len(P)),
        "bin_m": float(bin_m),
    }
