"""Degrees, tolerances, block sizes and option choices shared by the likelihood modules."""

from __future__ import annotations

import math

DEFAULT_DEGREE = 16  # starting Chebyshev degree of the per-window interpolant (refined to INTERP_TOL, docs/model.md)
MAX_DEGREE = 128  # windows whose interpolation error exceeds INTERP_TOL are refitted up to this degree
INTERP_TOL = 1e-3  # [nats] target interpolation error of a window's likelihood
LAPLACE_MODES = ("demo", "optimum")
SCORINGS = ("window", "first-action")
INDEFINITE_RULES = ("restrict", "floor")  # where −H(α) is not positive definite: zero likelihood, or the floor
_SUPPORT_SCAN = 257  # uniform α points scanned on windows with an excluded node (then bisection)
_SUPPORT_BISECT = 36  # bisection steps per support boundary
# the optimum expansion needs a Newton solve per scanned point: a coarser scan (0.073 rad on the
# default support) and boundaries to ~4e-9 rad (the scan was 80 % of `validate`'s time)
_SUPPORT_SCAN_OPTIMUM = 65
_SUPPORT_BISECT_OPTIMUM = 24
_CLIP_DEPTH = 30.0  # [nats] restricted windows: each part is clipped this far below its maximum
_CLIP_SOFT = 2.0  # [nats] softness of that clip (a softplus)
REG_FLOOR = 1e-2  # [1/(m/s^2)^2] eigenvalue floor of −H
# Which action entries are scored: all, or the conditional law of one axis given the other
# (u = [ax_0, ay_0, ax_1, ...]: even entries longitudinal, odd lateral).
ACTION_SETS = {"both": None, "longitudinal": 0, "lateral": 1}
_NODE_CHUNK = 128  # windows per block when evaluating the interpolation nodes
_MARGIN = 21.0  # a window is unregularised when λ_min(−H) > _MARGIN · REG_FLOOR at all nodes
_LOG2PI = math.log(2 * math.pi)
