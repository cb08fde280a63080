"""A smooth reference line through a map's polyline (a lanelet bound).

Lanelet bounds are digitised polylines: on the CommonRoad US-101 maps the left road edge
zigzags by +-0.1 m with a period of about 15 m (vertices 10, 3.6 and 0.4 m apart) and the
lanelets join with kinks of 2-6 degrees over 1-10 cm. The cubic spline through such vertices
(:class:`~svo_infer.data.roadframe.ReferenceLine`) bends at every vertex: curvature radii down
to 4 m on a straight freeway, ``|kappa d|`` up to 0.85 at the outer lanes, so Frenet velocities
no longer match the ground speed. :func:`smooth_reference` fits a smooth curve instead.

Method: the polyline is resampled every ``step`` metres of its length ``u`` and ``x(u)``,
``y(u)`` are fitted by a penalised cubic B-spline (P-spline, Eilers & Marx 1996: knots every
``knot_m`` metres, least squares plus ``lam`` times the sum of squared THIRD differences of
the coefficients). The penalty's null space is the quadratics, so a circle of radius ``R`` is
kept up to relative order ``(h / R)^6`` and there is no end effect on curves (a second-
difference penalty, e.g. :func:`scipy.interpolate.make_smoothing_spline`, forces zero
curvature at the ends). ``lam`` is set from the smoothing length ``h`` [m]: a sinusoidal
deviation of wavelength ``Lambda`` is scaled by ``1 / (1 + (2 pi h / Lambda)^6)`` (the
continuous limit), so with the default ``h = 8`` m a 15 m zigzag is divided by 1.6e3, a 50 m
wave by 2, and road geometry (freeway radii of several hundred metres and clothoids of
40-100 m; AASHTO minimum radius at 100 km/h about 440 m) is kept: on the simulator's curved
road (radius 250 m after a 60 m clothoid) the smoothed edge stays within 1 cm of the true
one and its curvature within 5 % (at the clothoid's ends). On the US-101 maps the smoothed
left edges reach ``|kappa| <= 1.2e-3`` 1/m (radius >= 850 m, within freeway design) and
stay within 0.12 m of every resampled point of the polyline.
"""

from __future__ import annotations

import numpy as np

from svo_infer.data.roadframe import ReferenceLine

__all__ = ["smooth_reference", "SMOOTH_REFERENCE_M"]

#: default smoothing length [m] of map reference lines (see the module docstring)
SMOOTH_REFERENCE_M = 8.0


def _resample(xy, c, m):
    """``m`` points at equal distances along the polyline ``xy`` (chord lengths ``c``)."""
    u = np.linspace(0.0, c[-1], m)
    return u, np.stack([np.interp(u, c, xy[:, 0]), np.interp(u, c, xy[:, 1])], 1)


def smooth_reference(
    xy,
    smoothing_m: float | None = SMOOTH_REFERENCE_M,
    *,
    step: float = 1.0,
    knot_m: float = 2.0,
):
    """A smooth :class:`~svo_infer.data.roadframe.ReferenceLine` fitted to a polyline.

    Parameters
    ----------
    xy : (N, 2) float, N >= 2 — vertices [m] in the direction of travel (e.g. a lane
        boundary's nodes). Consecutive duplicates are removed.
    smoothing_m : smoothing length ``h`` [m] (the P-spline of the module docstring); None or 0
        gives the spline through the vertices (``ReferenceLine(xy)``).
    step : [m] resampling interval of the polyline and spacing of the returned line's
        vertices.
    knot_m : [m] largest knot spacing (at most ``h / 2`` is used).

    Returns
    -------
    ref : :class:`~svo_infer.data.roadframe.ReferenceLine` through the fitted curve sampled
        every ``step`` metres.
    info : dict — ``smoothing_m``, ``max_deviation_m`` and ``rms_deviation_m`` (distance of
        the resampled polyline's points from ``ref`` [m]), ``max_abs_kappa`` [1/m] (largest
        curvature of ``ref``), ``n_vertices``.
    """
    from scipy.interpolate import BSpline
    from scipy.sparse import diags
    from scipy.sparse.linalg import spsolve

    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    if not np.isfinite(xy).all():
        raise ValueError("smooth_reference: vertices must be finite")
    xy = xy[np.r_[True, np.hypot(*np.diff(xy, axis=0).T) > 1e-9]]
    if len(xy) < 2:
        raise ValueError("smooth_reference: needs at least 2 distinct vertices")
    info = {"smoothing_m": float(smoothing_m or 0.0), "n_vertices": int(len(xy))}
    if not smoothing_m:
        ref = ReferenceLine(xy)
        info.update(max_deviation_m=0.0, rms_deviation_m=0.0)
    else:
        h = float(smoothing_m)
        if not h > 0:
            raise ValueError(f"smooth_reference: smoothing_m must be positive, got {smoothing_m}")
        c = np.r_[0.0, np.cumsum(np.hypot(*np.diff(xy, axis=0).T))]
        length = float(c[-1])
        nk = max(1, int(np.ceil(length / min(float(knot_m), 0.5 * h))))
        e = length / nk
        nb = nk + 3  # cubic B-splines on uniform knots extended three spacings beyond the ends
        # at least nb + 3 points: the least-squares part alone has full rank
        u, P = _resample(xy, c, max(nb + 3, int(np.ceil(length / step)) + 1))
        t = e * np.arange(-3, nk + 4, dtype=np.float64)
        t[3 : nk + 4] = np.linspace(0.0, length, nk + 1)  # exact ends
        B = BSpline.design_matrix(u, t, 3).tocsc()
        D = diags([-1.0, 3.0, -3.0, 1.0], [0, 1, 2, 3], shape=(nb - 3, nb), format="csc")
        # continuous penalty lam_c * int f'''^2 du with lam_c = h^6 * (points per metre);
        # int f'''^2 du ~ sum (third differences)^2 / e^5
        lam = h**6 * ((len(u) - 1) / length) / e**5
        A = (B.T @ B + lam * (D.T @ D)).tocsc()
        coef = np.stack([spsolve(A, B.T @ P[:, j]) for j in range(2)], 1)
        m = max(2, int(np.ceil(length / step)) + 1)
        ug = np.linspace(0.0, length, m)
        ref = ReferenceLine(BSpline(t, coef, 3)(ug))
        dev = np.abs(ref.to_frenet(P)[1])
        info.update(
            max_deviation_m=float(dev.max()), rms_deviation_m=float(np.sqrt(np.mean(dev**2)))
        )
    s = np.linspace(0.0, ref.length, max(2, int(np.ceil(ref.length / (0.5 * step))) + 1))
    info["max_abs_kappa"] = float(np.abs(ref.curvature(s)).max())
    return ref, info
