"""TruncatedNormal against scipy.stats.truncnorm (and mpmath in the far tails)."""

from __future__ import annotations

import math
import warnings

import mpmath
import numpy as np
import pyro
import pyro.distributions as pdist
import pytest
import scipy.stats as st
import torch
from pyro.infer.mcmc.util import initialize_model
from torch.distributions import biject_to, constraints, transforms

from svo_infer.model.distributions import (
    TruncatedNormal,
    fit_truncated_normal,
    log_diff_ndtr,
    max_truncated_normal_variance,
    ndtri_log,
)

PI = math.pi

# (loc, scale, low, high): one table drives every parametrised test (NumPyro style).
CASES = [
    pytest.param(0.0, 1.0, -1.0, 2.0, id="straddle"),
    pytest.param(0.0, PI / 4, -PI / 2, PI, id="svo-default-prior"),
    pytest.param(2.0, 0.3, -PI / 2, PI, id="narrow-inside"),
    pytest.param(0.0, 1.0, 5.0, 6.0, id="right-tail-5-6sd"),
    pytest.param(0.0, 1.0, -6.0, -5.0, id="left-tail-5-6sd"),
    pytest.param(1.0, 2.0, -30.0, 30.0, id="wide"),
    pytest.param(-3.0, 0.5, 0.0, 0.1, id="thin-interval-outside"),
    pytest.param(10.0, 0.2, 0.0, 4.0, id="loc-far-right-of-interval"),
]
FAR_CASES = [
    pytest.param(0.0, 1.0, 30.0, 31.0, id="right-30sd"),
    pytest.param(0.0, 1.0, -31.0, -30.0, id="left-30sd"),
    pytest.param(5.0, 0.1, 8.0, 9.0, id="right-30sd-shifted"),
]


def _scipy(loc, scale, low, high):
    return st.truncnorm((low - loc) / scale, (high - loc) / scale, loc=loc, scale=scale)


def _dist(loc, scale, low, high, dtype=torch.float64, validate_args=False):
    t = lambda v: torch.tensor(v, dtype=dtype)  # noqa: E731
    return TruncatedNormal(t(loc), t(scale), t(low), t(high), validate_args=validate_args)


def _grid(low, high, n=41):
    return np.linspace(low, high, n)


# --------------------------------------------------------------------- vs scipy
@pytest.mark.parametrize("loc, scale, low, high", CASES)
def test_log_prob_cdf_icdf_match_scipy(loc, scale, low, high):
    d, ref = _dist(loc, scale, low, high), _scipy(loc, scale, low, high)
    x = _grid(low, high)
    xt = torch.tensor(x)
    np.testing.assert_allclose(d.log_prob(xt).numpy(), ref.logpdf(x), rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(d.cdf(xt).numpy(), ref.cdf(x), rtol=1e-9, atol=1e-12)
    inner = x[1:-1]
    np.testing.assert_allclose(
        d.log_cdf(torch.tensor(inner)).numpy(), ref.logcdf(inner), rtol=1e-9, atol=1e-12
    )
    np.testing.assert_allclose(
        d.log_survival_function(torch.tensor(inner)).numpy(), ref.logsf(inner), rtol=1e-9, atol=1e-12
    )
    u = np.concatenate([[1e-12, 1e-6], np.linspace(0.01, 0.99, 25), [1 - 1e-6]])
    np.testing.assert_allclose(
        d.icdf(torch.tensor(u)).numpy(), ref.ppf(u), rtol=1e-9, atol=1e-9 * (high - low)
    )
    # icdf ∘ cdf is the identity (where 1 − F is not lost to rounding)
    keep = (ref.sf(x) > 1e-6) & (ref.cdf(x) > 1e-250)
    np.testing.assert_allclose(
        d.icdf(d.cdf(xt)).numpy()[keep], x[keep], atol=1e-8 * (high - low)
    )


def _mp_reference(loc, scale, low, high):
    """mpmath (50 digits) reference, computed in the tail that keeps the digits."""
    mpmath.mp.dps = 50
    a, b = mpmath.mpf(low - loc) / scale, mpmath.mpf(high - loc) / scale
    flip = a + b > 0

    def mass_below(z):  # Φ(z) − Φ(a)
        return mpmath.ncdf(-a) - mpmath.ncdf(-z) if flip else mpmath.ncdf(z) - mpmath.ncdf(a)

    Z = mass_below(b)
    ra, rb = mpmath.npdf(a) / Z, mpmath.npdf(b) / Z
    mean = loc + scale * (ra - rb)
    var = scale**2 * (1 + a * ra - b * rb - (ra - rb) ** 2)
    ent = mpmath.log(mpmath.sqrt(2 * mpmath.pi * mpmath.e) * scale * Z) + (a * ra - b * rb) / 2
    return Z, mean, var, ent, mass_below


@pytest.mark.parametrize("loc, scale, low, high", CASES)
def test_moments_and_entropy_match_scipy(loc, scale, low, high):
    d, ref = _dist(loc, scale, low, high), _scipy(loc, scale, low, high)
    Z, mean, var, ent, _ = _mp_reference(loc, scale, low, high)
    # scipy (its entropy loses ~1e-7 on thin/far intervals, so a looser check) ...
    assert float(d.mean) == pytest.approx(ref.mean(), rel=1e-10, abs=1e-12)
    assert float(d.variance) == pytest.approx(ref.var(), rel=1e-6)
    assert float(d.stddev) == pytest.approx(ref.std(), rel=1e-6)
    assert float(d.entropy()) == pytest.approx(ref.entropy(), rel=1e-6, abs=1e-6)
    # ... and 50-digit mpmath
    assert float(d.mean) == pytest.approx(float(mean), rel=1e-12, abs=1e-14)
    assert float(d.variance) == pytest.approx(float(var), rel=1e-6)  # cancellation at 30-50 σ
    assert float(d.entropy()) == pytest.approx(float(ent), rel=1e-9, abs=1e-9)
    assert float(d.log_normalizer) == pytest.approx(float(mpmath.log(Z)), rel=1e-10, abs=1e-14)


@pytest.mark.parametrize("loc, scale, low, high", FAR_CASES)
def test_far_tail_finite_and_accurate_in_log_space(loc, scale, low, high):
    d = _dist(loc, scale, low, high)
    Z, mean, var, ent, mass_below = _mp_reference(loc, scale, low, high)
    assert float(d.log_normalizer) == pytest.approx(float(mpmath.log(Z)), rel=1e-12)
    assert float(d.mean) == pytest.approx(float(mean), rel=1e-12)
    assert float(d.variance) == pytest.approx(float(var), rel=1e-6)
    assert float(d.entropy()) == pytest.approx(float(ent), rel=1e-8, abs=1e-8)
    x = _grid(low, high, 11)
    xt = torch.tensor(x)
    lp = d.log_prob(xt)
    assert torch.isfinite(lp).all()
    mp_lp = [
        float(-((mpmath.mpf(v) - loc) / scale) ** 2 / 2 - mpmath.log(scale * mpmath.sqrt(2 * mpmath.pi) * Z))
        for v in x
    ]
    np.testing.assert_allclose(lp.numpy(), mp_lp, rtol=1e-12)
    lc = d.log_cdf(torch.tensor(x[1:]))
    mp_lc = [float(mpmath.log(mass_below((mpmath.mpf(v) - loc) / scale) / Z)) for v in x[1:]]
    assert torch.isfinite(lc).all()
    np.testing.assert_allclose(lc.numpy(), mp_lc, rtol=1e-9, atol=1e-12)
    u = torch.tensor([1e-10, 0.1, 0.5, 0.9, 1 - 1e-10])
    q = d.icdf(u)
    assert torch.isfinite(q).all() and (q >= low).all() and (q <= high).all()
    np.testing.assert_allclose(d.cdf(q).numpy(), u.numpy(), rtol=1e-7, atol=1e-12)
    s = d.rsample((2000,))
    assert torch.isfinite(s).all() and (s >= low).all() and (s <= high).all()
    assert float(s.mean()) == pytest.approx(float(mean), abs=5 * math.sqrt(float(var) / 2000))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_far_tail_float32_and_float64_finite(dtype):
    d = _dist(0.0, 1.0, 30.0, 31.0, dtype=dtype)
    for v in (d.log_prob(torch.tensor([30.0, 30.5], dtype=dtype)), d.mean, d.variance,
              d.entropy(), d.rsample((100,)), d.log_normalizer):
        assert v.dtype == dtype
        assert torch.isfinite(v).all()
    assert float(d.mean) == pytest.approx(30.0332, abs=1e-3)


def test_log_diff_ndtr_and_ndtri_log():
    y = torch.tensor([-30.0, 2.0, 40.0, 0.5], dtype=torch.float64)
    x = torch.tensor([-31.0, -2.0, 39.0, 0.49], dtype=torch.float64)
    out = log_diff_ndtr(y, x)
    mpmath.mp.dps = 50
    ref = [
        float(mpmath.log(mpmath.ncdf(-a) - mpmath.ncdf(-b)))
        if a + b > 0
        else float(mpmath.log(mpmath.ncdf(b) - mpmath.ncdf(a)))
        for a, b in zip(x.tolist(), y.tolist(), strict=True)
    ]
    np.testing.assert_allclose(out.numpy(), ref, rtol=1e-10)
    lp = torch.tensor([-1000.0, -454.0, -50.0, -1.0, -1e-3, -1e-12], dtype=torch.float64)
    z = ndtri_log(lp)
    np.testing.assert_allclose(torch.special.log_ndtr(z).numpy(), lp.numpy(), rtol=1e-12)


# --------------------------------------------------------------------- sampling
@pytest.mark.parametrize("loc, scale, low, high", CASES)
def test_sampling_moments_and_ks(loc, scale, low, high):
    torch.manual_seed(0)
    d, ref = _dist(loc, scale, low, high), _scipy(loc, scale, low, high)
    n = 4000
    s = d.sample((n,))
    assert s.shape == (n,)
    assert (s >= low).all() and (s <= high).all()
    se = math.sqrt(ref.var() / n)
    assert float(s.mean()) == pytest.approx(ref.mean(), abs=5 * se)
    assert float(s.var()) == pytest.approx(ref.var(), rel=0.15)
    assert st.kstest(s.numpy(), ref.cdf).pvalue > 1e-3


@pytest.mark.parametrize("loc, scale, low, high", CASES[:5] + FAR_CASES[:1])
def test_rsample_gradients_match_finite_differences(loc, scale, low, high):
    torch.manual_seed(1)
    u = torch.rand(64, dtype=torch.float64).clamp(1e-6, 1 - 1e-6)
    loc_t = torch.tensor(loc, dtype=torch.float64, requires_grad=True)
    scale_t = torch.tensor(scale, dtype=torch.float64, requires_grad=True)
    lo, hi = torch.tensor(low, dtype=torch.float64), torch.tensor(high, dtype=torch.float64)

    def f(l_, s_):
        return TruncatedNormal(l_, s_, lo, hi, validate_args=False).icdf(u)

    x = f(loc_t, scale_t)
    gl, gs = torch.autograd.grad(x.sum(), (loc_t, scale_t))
    # per-sample derivative by central differences (x is elementwise in u)
    h = 1e-6
    with torch.no_grad():
        dl = (f(loc_t + h, scale_t) - f(loc_t - h, scale_t)) / (2 * h)
        ds = (f(loc_t, scale_t + h) - f(loc_t, scale_t - h)) / (2 * h)
    assert float(gl) == pytest.approx(float(dl.sum()), rel=1e-5, abs=1e-7)
    assert float(gs) == pytest.approx(float(ds.sum()), rel=1e-5, abs=1e-7)
    # and per sample, through rsample's reparameterised path
    jl = torch.autograd.functional.jacobian(lambda l_: f(l_, scale_t.detach()), loc_t.detach())
    np.testing.assert_allclose(jl.numpy(), dl.numpy(), rtol=1e-5, atol=1e-7)
    # rsample itself carries gradients
    s = TruncatedNormal(loc_t, scale_t, lo, hi).rsample((10,))
    g = torch.autograd.grad(s.sum(), loc_t)[0]
    assert torch.isfinite(g)


def test_log_prob_gradients_finite_in_tail():
    loc = torch.tensor(0.0, dtype=torch.float64, requires_grad=True)
    d = TruncatedNormal(loc, torch.tensor(1.0, dtype=torch.float64), 30.0, 31.0)
    lp = d.log_prob(torch.tensor(30.2, dtype=torch.float64))
    (g,) = torch.autograd.grad(lp, loc)
    # d/dloc [−(x−μ)²/2 − log Z] = (x − μ) − E[x − μ] = x − mean (scale 1)
    assert float(g) == pytest.approx(30.2 - float(d.mean.detach()), rel=1e-8)


# --------------------------------------------------------------------- shapes, support
def test_batch_shapes_broadcast_and_expand():
    loc = torch.zeros(3, 1, dtype=torch.float64)
    scale = torch.ones(4, dtype=torch.float64)
    d = TruncatedNormal(loc, scale, -1.0, torch.tensor([1.0, 2.0, 3.0, 4.0], dtype=torch.float64))
    assert d.batch_shape == (3, 4) and d.event_shape == ()
    assert d.sample().shape == (3, 4)
    assert d.rsample((5, 2)).shape == (5, 2, 3, 4)
    assert d.log_prob(torch.zeros(3, 4, dtype=torch.float64)).shape == (3, 4)
    for v in (d.mean, d.variance, d.stddev, d.entropy(), d.log_normalizer):
        assert v.shape == (3, 4)
    assert d.cdf(torch.zeros(2, 1, 1, dtype=torch.float64)).shape == (2, 3, 4)
    e = d.expand((7, 3, 4))
    assert isinstance(e, TruncatedNormal) and e.batch_shape == (7, 3, 4)
    assert e.sample().shape == (7, 3, 4)
    assert torch.allclose(e.mean[0], d.mean)
    scalar = TruncatedNormal(0.0, 1.0, -1.0, 1.0)
    assert scalar.batch_shape == () and scalar.sample().shape == ()
    ind = d.to_event(1)
    assert ind.batch_shape == (3,) and ind.event_shape == (4,)
    assert ind.log_prob(d.sample()).shape == (3,)


def test_outside_support():
    d = _dist(0.0, 1.0, -1.0, 1.0, validate_args=False)
    x = torch.tensor([-2.0, 0.0, 2.0], dtype=torch.float64)
    lp = d.log_prob(x)
    assert lp[0] == -math.inf and lp[2] == -math.inf and torch.isfinite(lp[1])
    assert d.cdf(x).tolist() == [0.0, 0.5, 1.0] or np.allclose(d.cdf(x).numpy(), [0, 0.5, 1])
    dv = _dist(0.0, 1.0, -1.0, 1.0, validate_args=True)
    with pytest.raises(ValueError):
        dv.log_prob(x)
    with pytest.raises(ValueError):
        dv.icdf(torch.tensor([1.5], dtype=torch.float64))


def test_parameter_validation_messages():
    with pytest.raises(ValueError, match=r"low must be < high.*low=\[2\].*high=\[1\]"):
        TruncatedNormal(0.0, 1.0, 2.0, 1.0)
    with pytest.raises(ValueError, match="low must be < high"):
        TruncatedNormal(0.0, 1.0, torch.tensor([0.0, 1.0]), torch.tensor([1.0, 1.0]))
    with pytest.raises(ValueError, match=r"scale must be > 0.*-1"):
        TruncatedNormal(0.0, -1.0, 0.0, 1.0)
    with pytest.raises(ValueError, match="scale must be > 0"):
        TruncatedNormal(0.0, 0.0, 0.0, 1.0, validate_args=False)
    with pytest.raises(ValueError, match="high must be finite"):
        TruncatedNormal(0.0, 1.0, 0.0, math.inf)


def test_support_is_interval_and_biject_to_is_sigmoid_affine():
    d = _dist(0.0, PI / 4, -PI / 2, PI)
    assert isinstance(d.support, constraints.interval)
    assert float(d.support.lower_bound) == pytest.approx(-PI / 2)
    assert float(d.support.upper_bound) == pytest.approx(PI)
    t = biject_to(d.support)
    assert isinstance(t, transforms.ComposeTransform)
    kinds = [type(p) for p in t.parts]
    assert kinds == [transforms.SigmoidTransform, transforms.AffineTransform]
    y = t(torch.tensor([-50.0, 0.0, 50.0], dtype=torch.float64))
    assert (y >= -PI / 2).all() and (y <= PI).all()
    assert pdist.transforms.biject_to(d.support)(torch.tensor(0.0)).item() == pytest.approx(PI / 4)
    assert d.support.check(torch.tensor([0.0, 4.0])).tolist() == [True, False]


def test_pyro_model_plate_and_initialize_model():
    n = 3
    lo, hi = -PI / 2, PI

    def model():
        with pyro.plate("windows", n):
            a = pyro.sample(
                "alpha",
                TruncatedNormal(torch.tensor(0.0, dtype=torch.float64), PI / 4, lo, hi),
            )
            pyro.factor("lik", -0.5 * ((a - 1.0) / 0.3) ** 2)
        return a

    pyro.set_rng_seed(0)
    tr = pyro.poutine.trace(model).get_trace()
    site = tr.nodes["alpha"]
    assert site["value"].shape == (n,)
    assert site["fn"].batch_shape == (n,)
    tr.compute_log_prob()
    assert site["log_prob"].shape == (n,)
    init_params, potential_fn, transforms_, _ = initialize_model(model, num_chains=1)
    assert isinstance(transforms_["alpha"], transforms.ComposeTransform)
    u = init_params["alpha"]
    assert u.shape == (n,)
    pe = potential_fn({"alpha": torch.zeros(n, dtype=torch.float64)})
    assert torch.isfinite(pe)
    # unconstrained 0 maps to the interval's midpoint
    # (initialize_model's transforms map constrained → unconstrained)
    mid = transforms_["alpha"].inv(torch.zeros(n, dtype=torch.float64))
    assert torch.allclose(mid, torch.full((n,), (lo + hi) / 2, dtype=torch.float64))
    # gradient of the potential is finite far out in unconstrained space
    z = torch.full((n,), 15.0, dtype=torch.float64, requires_grad=True)
    (g,) = torch.autograd.grad(potential_fn({"alpha": z}), z)
    assert torch.isfinite(g).all()


def test_short_nuts_run_matches_exact_mean():
    from pyro.infer import MCMC, NUTS

    lo, hi = -PI / 2, PI

    def model():
        pyro.sample("alpha", TruncatedNormal(torch.tensor(2.5, dtype=torch.float64), 0.5, lo, hi))

    pyro.set_rng_seed(0)
    mcmc = MCMC(NUTS(model), num_samples=300, warmup_steps=150, disable_progbar=True)
    mcmc.run()
    s = mcmc.get_samples()["alpha"]
    ref = _scipy(2.5, 0.5, lo, hi)
    assert (s <= hi).all()
    assert float(s.mean()) == pytest.approx(ref.mean(), abs=0.12)


# --------------------------------------------------------------------- moment matching
@pytest.mark.parametrize("loc, scale, low, high", CASES)
def test_fit_round_trip_recovers_parameters(loc, scale, low, high):
    d = _dist(loc, scale, low, high)
    mloc, mscale = fit_truncated_normal(d.mean, d.variance, low, high)
    f = _dist(float(mloc), float(mscale), low, high)
    assert float(f.mean) == pytest.approx(float(d.mean), rel=1e-8, abs=1e-10 * (high - low))
    # 1e-8 as asked; where the interval is ≥ 30 σ from loc the variance formula itself
    # has ~1e-8 relative rounding noise (documented), so 1e-7 there
    far = min(abs(low - loc), abs(high - loc)) / scale >= 20
    assert float(f.variance) == pytest.approx(float(d.variance), rel=1e-7 if far else 1e-8)
    # (loc, scale) identifiable except where the interval is ~flat in the parent normal
    if scale < 5 * (high - low):
        assert float(mscale) == pytest.approx(scale, rel=1e-5)


def test_fit_vectorised_over_a_batch():
    lo, hi = -PI / 2, PI
    means = torch.tensor([[-1.0, 0.0, 0.5], [1.0, 2.0, 3.0]], dtype=torch.float64)
    vmax = max_truncated_normal_variance(means, lo, hi)
    var = vmax * torch.tensor([[0.01, 0.5, 0.9], [0.99, 0.2, 0.05]], dtype=torch.float64)
    loc, scale = fit_truncated_normal(means, var, lo, hi)
    assert loc.shape == scale.shape == (2, 3)
    f = TruncatedNormal(loc, scale, lo, hi)
    np.testing.assert_allclose(f.mean.numpy(), means.numpy(), rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(f.variance.numpy(), var.numpy(), rtol=1e-8)


def test_max_variance_is_uniform_at_midpoint_and_a_supremum():
    lo, hi = -PI / 2, PI
    w = hi - lo
    assert float(max_truncated_normal_variance((lo + hi) / 2, lo, hi)) == pytest.approx(w**2 / 12)
    # truncated normals with growing scale approach the bound from below
    for loc in (0.0, 2.0, 10.0):
        prev = 0.0
        for scale in (0.5, 2.0, 10.0, 100.0):
            d = _dist(loc, scale, lo, hi)
            vm = float(max_truncated_normal_variance(d.mean, lo, hi))
            assert float(d.variance) < vm
            prev = float(d.variance) / vm
        assert prev > 0.99


def test_fit_unattainable_variance_clamps_with_warning_or_raises():
    lo, hi = 0.0, 1.0
    m = torch.tensor([0.5, 0.5, 0.3], dtype=torch.float64)
    v = torch.tensor([0.01, 0.2, 0.01], dtype=torch.float64)  # index 1 ≥ 1/12
    with pytest.warns(UserWarning, match=r"not attainable.*\(1,\)"):
        loc, scale = fit_truncated_normal(m, v, lo, hi)
    f = TruncatedNormal(loc, scale, lo, hi)
    assert float(f.variance[1]) == pytest.approx(0.99 / 12, rel=1e-8)
    assert float(f.variance[0]) == pytest.approx(0.01, rel=1e-8)
    with pytest.raises(ValueError, match=r"not attainable.*\(1,\)"):
        fit_truncated_normal(m, v, lo, hi, on_unattainable="raise")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fit_truncated_normal(m[[0, 2]], v[[0, 2]], lo, hi)


def test_fit_bad_inputs():
    with pytest.raises(ValueError, match="mean must lie strictly inside"):
        fit_truncated_normal(1.5, 0.01, 0.0, 1.0)
    with pytest.raises(ValueError, match="var must be > 0"):
        fit_truncated_normal(0.5, 0.0, 0.0, 1.0)
    with pytest.raises(ValueError, match="low must be < high"):
        fit_truncated_normal(0.5, 0.01, 1.0, 0.0)
    with pytest.raises(ValueError, match="mean must be finite"):
        fit_truncated_normal(float("nan"), 0.01, 0.0, 1.0)


def test_fit_robust_over_the_attainable_region():
    """Regression: a full Newton step from a strongly truncated start used to jump to the
    near-exponential limit and stall (e.g. mean 2.534, var 0.229 on [−π/2, π] — 63 % of the
    maximum — failed with residual 1). A dense sweep of means 1e-3 rad inside the support and
    variances up to 0.99 of the maximum now fits to the stated tolerance."""
    lo, hi = -math.pi / 2, math.pi
    L, H = torch.tensor(lo, dtype=torch.float64), torch.tensor(hi, dtype=torch.float64)
    g = torch.Generator().manual_seed(0)
    m = torch.linspace(lo + 1e-3, hi - 1e-3, 4001, dtype=torch.float64)
    vmax = max_truncated_normal_variance(m, lo, hi)
    for v in (0.99 * vmax, torch.rand(4001, dtype=torch.float64, generator=g) * 0.99 * vmax + 1e-9,
              torch.tensor([0.22870175236938592], dtype=torch.float64).expand(4001).minimum(0.99 * vmax)):
        loc, scale = fit_truncated_normal(m, v, lo, hi)
        d = TruncatedNormal(loc, scale, L, H)
        assert float(((d.mean - m).abs() / v.sqrt()).max()) < 1e-7
        assert float((d.variance / v - 1).abs().max()) < 1e-7
    loc, scale = fit_truncated_normal(torch.tensor(2.5344861558358414, dtype=torch.float64),
                                      torch.tensor(0.22870175236938592, dtype=torch.float64), lo, hi)
    assert float(TruncatedNormal(loc, scale, L, H).mean) == pytest.approx(2.5344861558358414, abs=1e-9)
