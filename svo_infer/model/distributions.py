"""Probability distributions used by the SVO model.

:class:`TruncatedNormal` is the prior of the SVO angle α (DESIGN.md, "The SVO model",
Prior). Pyro has no truncated normal, so this is a real
:class:`torch.distributions.Distribution` that is also a Pyro
:class:`~pyro.distributions.TorchDistribution` (``.to_event``, ``.expand``, ``.mask``,
``pyro.plate``), reparameterised, and with ``support = constraints.interval(low, high)``
so that Pyro's HMC/NUTS (``biject_to``) sample it in unconstrained space through a
sigmoid-affine transform.

Numerics
--------
Everything is written in terms of the standardised bounds ``a = (low - loc) / scale``
and ``b = (high - loc) / scale`` and of ``Φ``'s logarithm, ``torch.special.log_ndtr``:

* ``log(Φ(y) - Φ(x))`` for ``x < y`` (:func:`log_diff_ndtr`) is computed in the lower
  tail, ``log Φ(y) + log1mexp(log Φ(x) - log Φ(y))``, when ``x + y <= 0`` and, by the
  symmetry ``Φ(y) - Φ(x) = Φ(-x) - Φ(-y)``, in the upper tail otherwise. The tail is
  picked *before* the arithmetic (one code path per element), so no branch that is not
  used can put a NaN into a gradient.
* ``icdf`` (and so ``rsample``) works in whichever tail the interval lies: it solves
  ``log Φ(z) = logaddexp(log Φ(a), log u + log Z)`` (or the mirrored equation) with a
  log-space inverse normal CDF (:func:`ndtri_log`), refined by Newton steps on
  ``log_ndtr``. An interval 30 σ from ``loc`` stays finite and accurate.
* Moments and the inverse CDF are evaluated in float64 internally and returned in the
  parameters' dtype. The variance formula ``1 + a φ(a)/Z − b φ(b)/Z − ((φ(a) − φ(b))/Z)²``
  cancels in the far tails: its relative error is ~1e-12 within ~6 σ and grows to ~1e-8
  (with rounding noise of that size) for intervals 30 σ or more from ``loc``; log_prob,
  cdf, icdf, mean and entropy keep ~1e-12 there.

All four parameters must be finite; ``low < high`` and ``scale > 0`` are always checked
(a :class:`ValueError` naming the offending values), whatever ``validate_args`` is.

:func:`fit_truncated_normal` is the moment matching of the sequential ``moment`` update
(the paper's Algorithm 1, step 3).
"""

from __future__ import annotations

import math
import warnings
from numbers import Number

import numpy as np
import torch
from pyro.distributions import TorchDistribution
from torch.distributions import constraints
from torch.distributions.utils import broadcast_all

__all__ = [
    "TruncatedNormal",
    "fit_truncated_normal",
    "max_truncated_normal_variance",
    "log_diff_ndtr",
    "ndtri_log",
]

_LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)


def _log1mexp(x: torch.Tensor) -> torch.Tensor:
    """``log(1 - exp(x))`` for ``x <= 0``, accurate on both sides of ``-log 2``."""
    x = torch.clamp(x, max=0.0)
    small = x > -math.log(2.0)
    # Keep both arguments in their own well-behaved ranges so neither branch is NaN.
    x_small = torch.where(small, x, torch.full_like(x, -1.0))
    x_large = torch.where(small, torch.full_like(x, -1.0), x)
    return torch.where(small, torch.log(-torch.expm1(x_small)), torch.log1p(-torch.exp(x_large)))


def log_diff_ndtr(y: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """``log(Φ(y) − Φ(x))`` for ``x <= y``, computed in the smaller tail.

    Where ``x + y > 0`` the identity ``Φ(y) − Φ(x) = Φ(−x) − Φ(−y)`` moves the
    computation to the lower tail, where ``log_ndtr`` has full relative precision.
    Returns ``-inf`` where ``x == y``.
    """
    y, x = torch.broadcast_tensors(y, x)
    flip = (x + y) > 0
    hi = torch.where(flip, -x, y)
    lo = torch.where(flip, -y, x)
    log_hi = torch.special.log_ndtr(hi)
    return log_hi + _log1mexp(torch.special.log_ndtr(lo) - log_hi)


def ndtri_log(log_p: torch.Tensor, newton_steps: int = 3) -> torch.Tensor:
    """Inverse of ``log_ndtr``: the ``z`` with ``log Φ(z) = log_p`` (``log_p <= 0``).

    Computed in float64: an initial value from ``ndtri(exp(log_p))`` (or the asymptotic
    expansion of the lower tail where ``exp(log_p)`` would underflow, or of the upper
    tail where ``log_p`` is within rounding of 0), then Newton steps on ``log_ndtr``
    (concave and increasing, so Newton converges monotonically). The last step is
    written so that autograd sees ``dz/dlog_p = Φ(z)/φ(z)``, the exact implicit
    derivative, whatever the iterations did.
    """
    dtype = log_p.dtype
    lp = log_p.to(torch.float64)
    with torch.no_grad():
        lpd = lp.detach().clamp(max=0.0)
        p = torch.exp(lpd)
        z = torch.special.ndtri(p)
        # lower tail: z ≈ -sqrt(-2 log p - log(-4π log p)) ... (first terms of the expansion)
        far = lpd < -600.0
        t = -2.0 * lpd.clamp(max=-1.0)
        z_far = -torch.sqrt(t - torch.log(2.0 * math.pi * t))
        z = torch.where(far, z_far, z)
        # upper tail: 1 - p below rounding, use Φ(z) = 1 - Φ(-z), log Φ(z) ≈ -Φ(-z)
        near_one = lpd > -1e-10
        q = (-torch.special.expm1(lpd)).clamp(min=1e-300)
        z = torch.where(near_one, -torch.special.ndtri(q), z)
        z = torch.where(lpd == 0.0, torch.full_like(z, math.inf), z)
        finite = torch.isfinite(z)
        z_safe = torch.where(finite, z, torch.zeros_like(z))
        for _ in range(newton_steps):
            ln = torch.special.log_ndtr(z_safe)
            slope = torch.exp(-0.5 * z_safe**2 - _LOG_SQRT_2PI - ln)
            z_safe = z_safe - (ln - lpd) / slope
    # one last Newton step with autograd attached to log_p only
    ln = torch.special.log_ndtr(z_safe)
    slope = torch.exp(-0.5 * z_safe**2 - _LOG_SQRT_2PI - ln)
    z_out = z_safe - (ln - lp) / slope
    z_out = torch.where(finite, z_out, z)
    return z_out.to(dtype)


class TruncatedNormal(TorchDistribution):
    r"""Normal(loc, scale) truncated to ``[low, high]``.

    .. math:: p(x) = \frac{φ((x-μ)/σ)}{σ\,Z},\quad Z = Φ(b) − Φ(a),\quad
              a = (\mathrm{low} − μ)/σ,\ b = (\mathrm{high} − μ)/σ.

    All four parameters broadcast against each other (``batch_shape`` is their broadcast
    shape, ``event_shape`` is ``()``). ``loc`` may lie outside ``[low, high]``.

    :param loc: location μ of the parent normal.
    :param scale: scale σ > 0 of the parent normal.
    :param low: lower bound (finite, < high).
    :param high: upper bound (finite).
    :param validate_args: torch's switch; when on, ``log_prob``/``cdf`` of a value outside
        ``[low, high]`` and ``icdf`` of a value outside ``[0, 1]`` raise ``ValueError``;
        when off, ``log_prob`` is ``-inf`` there and ``cdf`` is clamped to 0/1.
    """

    arg_constraints = {
        "loc": constraints.real,
        "scale": constraints.positive,
        "low": constraints.real,
        "high": constraints.real,
    }
    has_rsample = True

    def __init__(self, loc, scale, low, high, validate_args=None):
        # Python numbers become float64 (angles such as −π/2 must not be rounded to float32,
        # which would widen the support past a float64 bound).
        args = (loc, scale, low, high)
        if all(isinstance(v, Number) for v in args):
            args = tuple(torch.tensor(float(v), dtype=torch.float64) for v in args)
        self.loc, self.scale, self.low, self.high = broadcast_all(*args)
        _check_parameters(self.loc, self.scale, self.low, self.high)
        batch_shape = self.loc.size()
        super().__init__(batch_shape, validate_args=validate_args)

    # ------------------------------------------------------------------ structure
    @constraints.dependent_property(is_discrete=False, event_dim=0)
    def support(self):
        return constraints.interval(self.low, self.high)

    def expand(self, batch_shape, _instance=None):
        new = self._get_checked_instance(TruncatedNormal, _instance)
        batch_shape = torch.Size(batch_shape)
        new.loc = self.loc.expand(batch_shape)
        new.scale = self.scale.expand(batch_shape)
        new.low = self.low.expand(batch_shape)
        new.high = self.high.expand(batch_shape)
        super(TruncatedNormal, new).__init__(batch_shape, validate_args=False)
        new._validate_args = self._validate_args
        return new

    # ------------------------------------------------------------------ helpers
    @property
    def standardized_low(self) -> torch.Tensor:
        """``a = (low − loc) / scale``."""
        return (self.low - self.loc) / self.scale

    @property
    def standardized_high(self) -> torch.Tensor:
        """``b = (high − loc) / scale``."""
        return (self.high - self.loc) / self.scale

    @property
    def log_normalizer(self) -> torch.Tensor:
        """``log Z = log(Φ(b) − Φ(a))``, the log-mass of the parent normal in [low, high]."""
        return log_diff_ndtr(self.standardized_high, self.standardized_low)

    def _ratios64(self):
        """float64 ``a, b, φ(a)/Z, φ(b)/Z`` (autograd flows through)."""
        a = self.standardized_low.to(torch.float64)
        b = self.standardized_high.to(torch.float64)
        log_z = log_diff_ndtr(b, a)
        ra = torch.exp(-0.5 * a**2 - _LOG_SQRT_2PI - log_z)
        rb = torch.exp(-0.5 * b**2 - _LOG_SQRT_2PI - log_z)
        return a, b, ra, rb, log_z

    # ------------------------------------------------------------------ densities
    def log_prob(self, value):
        if self._validate_args:
            self._validate_sample(value)
        value = torch.as_tensor(value, dtype=self.loc.dtype, device=self.loc.device)
        z = (value - self.loc) / self.scale
        lp = -0.5 * z**2 - _LOG_SQRT_2PI - torch.log(self.scale) - self.log_normalizer
        inside = (value >= self.low) & (value <= self.high)
        return torch.where(inside, lp, torch.full_like(lp, -math.inf))

    def log_density_inside(self, value: torch.Tensor) -> torch.Tensor:
        """``log p(value)`` for values known to lie in ``[low, high]`` (no support check; the
        form samplers and quadrature grids use: ``−½ z² − log σ − log √(2π) − log Z``)."""
        z = (value - self.loc) / self.scale
        return -0.5 * z**2 - _LOG_SQRT_2PI - torch.log(self.scale) - self.log_normalizer

    def _log_cdf_and_sf(self, value):
        a, b = self.standardized_low, self.standardized_high
        z = (value - self.loc) / self.scale
        z = torch.maximum(torch.minimum(z, b), a)
        log_z = self.log_normalizer
        return log_diff_ndtr(z, a) - log_z, log_diff_ndtr(b, z) - log_z

    def cdf(self, value):
        if self._validate_args:
            self._validate_sample(value)
        value = torch.as_tensor(value, dtype=self.loc.dtype, device=self.loc.device)
        return torch.exp(self._log_cdf_and_sf(value)[0]).clamp(0.0, 1.0)

    def log_cdf(self, value):
        """``log F(x)``, accurate where ``F`` is tiny."""
        value = torch.as_tensor(value, dtype=self.loc.dtype, device=self.loc.device)
        return self._log_cdf_and_sf(value)[0]

    def log_survival_function(self, value):
        """``log(1 − F(x))``, accurate where ``1 − F`` is tiny."""
        value = torch.as_tensor(value, dtype=self.loc.dtype, device=self.loc.device)
        return self._log_cdf_and_sf(value)[1]

    def icdf(self, value):
        value = torch.as_tensor(value, dtype=self.loc.dtype, device=self.loc.device)
        if self._validate_args and not torch._C._get_tracing_state():
            if bool(((value < 0) | (value > 1)).any()):
                raise ValueError("TruncatedNormal.icdf: probabilities must lie in [0, 1]")
        dtype = torch.promote_types(value.dtype, self.loc.dtype)
        u = value.to(torch.float64)
        a = self.standardized_low.to(torch.float64)
        b = self.standardized_high.to(torch.float64)
        a, b, u = torch.broadcast_tensors(a, b, u)
        # work in the lower-tail frame: mirror intervals that lie mostly above loc
        flip = (a + b) > 0
        lo = torch.where(flip, -b, a)
        hi = torch.where(flip, -a, b)
        uu = torch.where(flip, 1.0 - u, u)
        log_lo = torch.special.log_ndtr(lo)
        log_z = log_diff_ndtr(hi, lo)
        log_u = torch.log(uu.clamp(min=0.0))
        log_p = torch.logaddexp(log_lo, log_u + log_z)
        zz = ndtri_log(log_p)
        zz = torch.maximum(torch.minimum(zz, hi), lo)  # rounding at the ends
        z = torch.where(flip, -zz, zz)
        x = self.loc.to(torch.float64) + self.scale.to(torch.float64) * z
        x = torch.maximum(torch.minimum(x, self.high.to(torch.float64)), self.low.to(torch.float64))
        return x.to(dtype)

    def rsample(self, sample_shape=torch.Size()):
        shape = self._extended_shape(sample_shape)
        finfo = torch.finfo(self.loc.dtype)
        u = torch.rand(shape, dtype=self.loc.dtype, device=self.loc.device)
        u = u.clamp(min=finfo.tiny, max=1.0 - finfo.eps)
        return self.icdf(u)

    # ------------------------------------------------------------------ moments
    @property
    def mean(self):
        _, _, ra, rb, _ = self._ratios64()
        m = self.loc.to(torch.float64) + self.scale.to(torch.float64) * (ra - rb)
        return m.to(self.loc.dtype)

    @property
    def mode(self):
        return torch.maximum(torch.minimum(self.loc, self.high), self.low)

    @property
    def variance(self):
        a, b, ra, rb, _ = self._ratios64()
        # 1 + a ra − b rb − (ra − rb)², regrouped
        v = 1.0 + ra * (a - ra) - rb * (b + rb) + 2.0 * ra * rb
        v = v.clamp(min=0.0) * self.scale.to(torch.float64) ** 2
        return v.to(self.loc.dtype)

    @property
    def stddev(self):
        return self.variance.sqrt()

    def entropy(self):
        a, b, ra, rb, log_z = self._ratios64()
        h = 0.5 * math.log(2 * math.pi * math.e) + torch.log(self.scale.to(torch.float64))
        h = h + log_z + 0.5 * (a * ra - b * rb)
        return h.to(self.loc.dtype)


def _fmt(t: torch.Tensor, mask: torch.Tensor, limit: int = 5) -> str:
    idx = torch.nonzero(mask.reshape(mask.shape) if mask.dim() else mask.reshape(1))
    vals = t.reshape(-1)[mask.reshape(-1)] if t.dim() else t.reshape(1)
    shown = ", ".join(f"{v:.6g}" for v in vals[:limit].tolist())
    more = f" (+{vals.numel() - limit} more)" if vals.numel() > limit else ""
    where = "" if t.dim() == 0 else f" at batch indices {[tuple(i) for i in idx[:limit].tolist()]}"
    return f"[{shown}]{more}{where}"


def _check_parameters(loc, scale, low, high):
    if torch._C._get_tracing_state():
        return
    for name, v in (("loc", loc), ("scale", scale), ("low", low), ("high", high)):
        bad = ~torch.isfinite(v.detach())
        if bool(bad.any()):
            raise ValueError(f"TruncatedNormal: {name} must be finite, got {_fmt(v, bad)}")
    bad = scale.detach() <= 0
    if bool(bad.any()):
        raise ValueError(f"TruncatedNormal: scale must be > 0, got scale={_fmt(scale, bad)}")
    bad = low.detach() >= high.detach()
    if bool(bad.any()):
        raise ValueError(
            "TruncatedNormal: low must be < high, got "
            f"low={_fmt(low, bad)}, high={_fmt(high, bad)}"
        )


# ---------------------------------------------------------------------- moment matching


def _langevin(y: torch.Tensor) -> torch.Tensor:
    """Langevin function ``coth y − 1/y`` (odd, increasing, range (−1, 1))."""
    small = y.abs() < 1e-3
    ys = torch.where(small, torch.ones_like(y), y)
    big = 1.0 / torch.tanh(ys) - 1.0 / ys
    return torch.where(small, y / 3.0 - y**3 / 45.0, big)


def _exp_variance_unit(m: torch.Tensor) -> torch.Tensor:
    """Variance of the truncated exponential on [0, 1] whose mean is ``m`` ∈ (0, 1).

    Density ∝ exp(λ t); mean ``½ + ½ L(λ/2)`` with ``L`` the Langevin function, variance
    ``¼ (1/y² − 1/sinh² y)`` with ``y = λ/2``. ``y`` is found by bisection (bracket
    ``|y| < 1/(1 − |2m − 1|)``, since ``L(y) > 1 − 1/y`` for ``y > 0``).
    """
    r = 2.0 * m - 1.0
    ymax = 1.0 / (1.0 - r.abs()) + 1.0
    lo, hi = -ymax, ymax.clone()
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        up = _langevin(mid) < r
        lo = torch.where(up, mid, lo)
        hi = torch.where(up, hi, mid)
    y = 0.5 * (lo + hi)
    small = y.abs() < 1e-3
    ys = torch.where(small, torch.ones_like(y), y)
    v_big = 0.25 * (1.0 / ys**2 - 1.0 / torch.sinh(ys) ** 2)
    return torch.where(small, 1.0 / 12.0 - y**2 / 60.0, v_big)


def max_truncated_normal_variance(mean, low, high) -> torch.Tensor:
    """Supremum of the variance of a truncated normal on [low, high] with the given mean.

    Truncated normals on a bounded interval are the exponential family with statistics
    (x, x²) and a negative coefficient of x²; the coefficient 0 is the truncated
    exponential, so for a mean ``m`` the attainable variances are exactly
    ``(0, v_exp(m))``, with ``v_exp(m)`` the variance of the truncated exponential of mean
    ``m`` (``(high − low)²/12``, the uniform's, at the midpoint). float64.
    """
    m, lo, hi = (torch.as_tensor(v, dtype=torch.float64) for v in (mean, low, high))
    m, lo, hi = torch.broadcast_tensors(m, lo, hi)
    w = hi - lo
    mu = ((m - lo) / w).clamp(1e-15, 1 - 1e-15)
    return _exp_variance_unit(mu) * w**2


def _tn_unit_moments(eta1, eta2):
    """Objective pieces for the natural-parameter Newton solve on [0, 1].

    Returns ``A(η)`` (log-partition), the first four raw moments of t. Uses the
    truncated-normal closed forms (μ = −η1/(2η2), σ² = −1/(2η2)) and the recursion
    ``E z^k = (k−1) E z^{k−2} + (a^{k−1} φ(a) − b^{k−1} φ(b)) / Z`` for the standardised
    variable.
    """
    s2 = -0.5 / eta2
    s = torch.sqrt(s2)
    mu = eta1 * s2
    a, b = (0.0 - mu) / s, (1.0 - mu) / s
    log_z = log_diff_ndtr(b, a)
    ra = torch.exp(-0.5 * a**2 - _LOG_SQRT_2PI - log_z)
    rb = torch.exp(-0.5 * b**2 - _LOG_SQRT_2PI - log_z)
    m1 = ra - rb
    m2 = 1.0 + a * ra - b * rb
    m3 = 2.0 * m1 + a**2 * ra - b**2 * rb
    m4 = 3.0 * m2 + a**3 * ra - b**3 * rb
    # raw moments of t = mu + s z
    t1 = mu + s * m1
    t2 = mu**2 + 2 * mu * s * m1 + s2 * m2
    t3 = mu**3 + 3 * mu**2 * s * m1 + 3 * mu * s2 * m2 + s2 * s * m3
    t4 = mu**4 + 4 * mu**3 * s * m1 + 6 * mu**2 * s2 * m2 + 4 * mu * s2 * s * m3 + s2**2 * m4
    A = mu**2 / (2 * s2) + torch.log(s) + _LOG_SQRT_2PI + log_z
    # central quantities, for the Hessian Cov[(t, t²)]
    var_z = (1.0 + ra * (a - ra) - rb * (b + rb) + 2.0 * ra * rb).clamp(min=0.0)
    var_t = s2 * var_z
    return A, t1, t2, t3, t4, var_t


def fit_truncated_normal(
    mean,
    var,
    low,
    high,
    *,
    on_unattainable: str = "clamp",
    max_var_fraction: float = 0.99,
    tol: float = 1e-11,
    max_iter: int = 200,
):
    """Moment matching: ``(loc, scale)`` of the truncated normal on [low, high] with the
    given mean and variance (vectorised over broadcast batch shapes, solved in float64).

    Rule (documented in the module and in the sequential-update docs):

    * ``low < high`` finite, ``low < mean < high`` and ``var > 0`` finite are required;
      anything else is a :class:`ValueError` naming the values.
    * For a mean ``m`` the attainable variances are ``(0, v_max(m))`` with ``v_max`` from
      :func:`max_truncated_normal_variance` (the uniform's ``(high − low)²/12`` at the
      midpoint, a truncated exponential's elsewhere). A larger (or equal) variance is
      *not* attainable: with ``on_unattainable="clamp"`` (default) it is replaced by
      ``max_var_fraction · v_max(m)`` — a near-uniform/near-exponential prior — and a
      :class:`UserWarning` names the indices; with ``on_unattainable="raise"`` it is a
      :class:`ValueError` naming them.

    The solve is a damped Newton method on the convex dual ``A(η) − η1 m − η2 (v + m²)``
    in the natural parameters ``η = (μ/σ², −1/(2σ²))`` of the problem rescaled to [0, 1]
    (Hessian ``Cov[(t, t²)]``, Armijo backtracking inside ``η2 < 0``), started from the
    untruncated normal with the target moments, then polished by Newton steps on
    ``TruncatedNormal``'s own ``mean``/``variance``. Indices whose relative residual stays
    above 1e-7 raise ``RuntimeError``; in practice it is ~1e-12 except for intervals tens
    of σ from ``loc``, where the variance formula itself loses digits (~1e-8 at 30 σ).

    :returns: ``(loc, scale)``, float64 tensors of the broadcast shape. Build the
        distribution with ``TruncatedNormal(loc, scale, low, high)``.
    """
    if on_unattainable not in ("clamp", "raise"):
        raise ValueError(f"on_unattainable must be 'clamp' or 'raise', got {on_unattainable!r}")
    if not 0.0 < max_var_fraction < 1.0:
        raise ValueError(f"max_var_fraction must lie in (0, 1), got {max_var_fraction}")
    m, v, lo, hi = (
        torch.as_tensor(x, dtype=torch.float64).detach() for x in (mean, var, low, high)
    )
    m, v, lo, hi = torch.broadcast_tensors(m, v, lo, hi)
    shape = m.shape
    m, v, lo, hi = (x.reshape(-1).clone() for x in (m, v, lo, hi))

    def _idx(mask):
        flat = torch.nonzero(mask).reshape(-1).tolist()
        return [tuple(int(i) for i in np.unravel_index(k, shape)) for k in flat] if shape else [()]

    for name, x in (("mean", m), ("var", v), ("low", lo), ("high", hi)):
        bad = ~torch.isfinite(x)
        if bool(bad.any()):
            raise ValueError(f"fit_truncated_normal: {name} must be finite; bad at {_idx(bad)[:10]}")
    bad = lo >= hi
    if bool(bad.any()):
        raise ValueError(
            f"fit_truncated_normal: low must be < high; low={lo[bad].tolist()[:10]}, "
            f"high={hi[bad].tolist()[:10]} at {_idx(bad)[:10]}"
        )
    bad = (m <= lo) | (m >= hi)
    if bool(bad.any()):
        raise ValueError(
            f"fit_truncated_normal: mean must lie strictly inside (low, high); "
            f"mean={m[bad].tolist()[:10]} at {_idx(bad)[:10]}"
        )
    bad = v <= 0
    if bool(bad.any()):
        raise ValueError(
            f"fit_truncated_normal: var must be > 0; var={v[bad].tolist()[:10]} at {_idx(bad)[:10]}"
        )

    w = hi - lo
    mu_t = (m - lo) / w
    v_t = v / w**2
    vmax = _exp_variance_unit(mu_t)
    over = v_t >= vmax * (1.0 - 1e-12)
    if bool(over.any()):
        ids = _idx(over)
        msg = (
            f"fit_truncated_normal: variance not attainable by a truncated normal at indices "
            f"{ids[:20]}{' ...' if len(ids) > 20 else ''} (var={v[over].tolist()[:5]}, "
            f"max for that mean={(vmax * w**2)[over].tolist()[:5]})"
        )
        if on_unattainable == "raise":
            raise ValueError(msg)
        warnings.warn(msg + f"; clamped to {max_var_fraction} of the maximum", stacklevel=2)
        v_t = torch.where(over, max_var_fraction * vmax, v_t)

    s_t = v_t + mu_t**2
    eta1 = mu_t / v_t
    eta2 = -0.5 / v_t
    converged = torch.zeros_like(mu_t, dtype=torch.bool)
    for _ in range(max_iter):
        A, t1, t2, t3, t4, var_t = _tn_unit_moments(eta1, eta2)
        g1 = t1 - mu_t
        g2 = t2 - s_t
        # residual in moment space, relative to the target scale
        res = torch.maximum((g1.abs() / v_t.sqrt()), ((t2 - t1**2) - v_t).abs() / v_t)
        converged = res < tol
        if bool(converged.all()):
            break
        h11 = var_t
        h12 = t3 - t1 * t2
        h22 = t4 - t2**2
        det = h11 * h22 - h12**2
        ok = (det > 0) & (h11 > 0) & torch.isfinite(det)
        d1 = torch.where(ok, -(h22 * g1 - h12 * g2) / torch.where(ok, det, 1.0), -g1)
        d2 = torch.where(ok, -(-h12 * g1 + h11 * g2) / torch.where(ok, det, 1.0), -g2)
        decrement = -(g1 * d1 + g2 * d2)
        f0 = A - eta1 * mu_t - eta2 * s_t
        # trust region on η2: change it by at most a factor 4 per step. A full Newton step from
        # a strongly truncated start can otherwise jump to η2 ≈ 0 (a near-exponential law),
        # where the closed-form moments lose all digits and the iteration stalls.
        step = torch.ones_like(eta1)
        lim = torch.where(d2 > 0, (-0.75 * eta2) / d2.clamp(min=1e-300), (3.0 * eta2) / d2.clamp(max=-1e-300))
        step = torch.minimum(step, lim.clamp(min=0.0))
        accept = converged | (decrement < 1e-10)  # quadratic phase: full steps
        for _ in range(60):
            e1 = eta1 + step * d1
            e2 = eta2 + step * d2
            inside = e2 < 0
            e2s = torch.where(inside, e2, eta2)
            A_new = _tn_unit_moments(e1, e2s)[0]
            f_new = A_new - e1 * mu_t - e2s * s_t
            good = inside & torch.isfinite(f_new) & (f_new <= f0 - 1e-4 * step * decrement)
            good = good | (accept & inside)
            accept = accept | good
            if bool(accept.all()):
                break
            step = torch.where(accept, step, 0.5 * step)
        step = torch.where(accept, step, torch.zeros_like(step))
        step = torch.where(converged, torch.zeros_like(step), step)
        eta1 = eta1 + step * d1
        eta2 = eta2 + step * d2
    s2 = -0.5 / eta2
    loc = lo + w * eta1 * s2
    scale = w * torch.sqrt(s2)
    # Polish with the TruncatedNormal formulas themselves (Newton in (loc, log scale)),
    # so that TruncatedNormal(loc, scale, low, high).mean/.variance reproduce the target
    # to their own rounding, not just to that of the unit-interval parametrisation.
    target_v = v_t * w**2

    def _residual(loc_, log_scale_):
        d = TruncatedNormal(loc_, torch.exp(log_scale_), lo, hi, validate_args=False)
        return (d.mean - m) / target_v.sqrt(), d.variance / target_v - 1.0

    log_scale = torch.log(scale)
    r1, r2 = _residual(loc, log_scale)
    err = torch.maximum(r1.abs(), r2.abs())
    for _ in range(4):
        lc = loc.clone().requires_grad_(True)
        ls = log_scale.clone().requires_grad_(True)
        q1, q2 = _residual(lc, ls)
        j11, j12 = torch.autograd.grad(q1.sum(), (lc, ls), retain_graph=True)
        j21, j22 = torch.autograd.grad(q2.sum(), (lc, ls))
        det = j11 * j22 - j12 * j21
        ok = torch.isfinite(det) & (det.abs() > 0)
        det = torch.where(ok, det, torch.ones_like(det))
        dl = torch.where(ok, -(j22 * q1.detach() - j12 * q2.detach()) / det, 0.0)
        ds = torch.where(ok, -(-j21 * q1.detach() + j11 * q2.detach()) / det, 0.0)
        new_loc, new_ls = loc + dl, log_scale + ds
        n1, n2 = _residual(new_loc, new_ls)
        new_err = torch.maximum(n1.abs(), n2.abs())
        better = torch.isfinite(new_err) & (new_err < err)
        loc = torch.where(better, new_loc, loc)
        log_scale = torch.where(better, new_ls, log_scale)
        err = torch.where(better, new_err, err)
    scale = torch.exp(log_scale)
    failed = ~(err < 1e-7)
    if bool(failed.any()):
        ids = _idx(failed)
        raise RuntimeError(
            f"fit_truncated_normal: Newton did not converge at indices {ids[:20]} "
            f"(mean={m[failed].tolist()[:5]}, var={v[failed].tolist()[:5]}, "
            f"relative residual={err[failed].tolist()[:5]})"
        )
    return loc.reshape(shape), scale.reshape(shape)
