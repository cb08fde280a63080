"""The driver's tastes integrated out of the likelihood (svo_infer.model.likelihood.nuisance),
against numerical integrals over the desired speed and the progress weight."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch
from scipy import integrate, special

import svo_infer as svo
from svo_infer.model.likelihood import NuisancePrior
from svo_infer.model.reward import RewardModel

ALPHAS = torch.tensor([-1.0, 0.0, 0.6, 1.3, 2.2], dtype=torch.float64)


def _free(w):
    """The windows without neighbours: every feature is quadratic, the Laplace law exact."""
    return dataclasses.replace(w, neighbour_mask=torch.zeros_like(w.neighbour_mask))


def _shifted(w, dv):
    return dataclasses.replace(w, desired_speed=w.desired_speed + dv)


def _loglik(w, spec, alpha):
    return spec.build(w).log_prob(alpha.expand(len(w), -1).T.contiguous())  # (P, N)


@pytest.mark.parametrize("laplace", ["optimum", "demo"])
@pytest.mark.parametrize("scoring", ["first-action", "window"])
def test_desired_speed_integral_is_exact(synthetic_windows, laplace, scoring):
    """β = 1: log ∫ P(u | α, v) N(v; 0, σ²) dv by 60-point Gauss–Hermite equals the closed form."""
    w = _free(synthetic_windows(n=3, seed=2))
    sigma = 2.5
    base = dict(laplace=laplace, scoring=scoring, rationality=None, actions="longitudinal")
    closed = _loglik(w, svo.LikelihoodSpec(nuisance=NuisancePrior(desired_speed=sigma, progress=None), **base),
                     ALPHAS)
    x, wx = np.polynomial.hermite.hermgauss(60)
    fixed = svo.LikelihoodSpec(nuisance=None, **base)
    vals = torch.stack([_loglik(_shifted(w, math.sqrt(2) * sigma * xi), fixed, ALPHAS) for xi in x])
    numeric = torch.logsumexp(vals + torch.log(torch.as_tensor(wx / math.sqrt(math.pi)))[:, None, None], 0)
    assert torch.isfinite(closed).all()
    assert float((closed - numeric).abs().max()) < 1e-7
    # and it is not the fixed-speed likelihood: the integral matters
    assert float((closed - vals[len(x) // 2]).abs().max()) > 1e-3


def test_conjugate_prior_with_rationality(synthetic_windows):
    """β ~ Gamma(a, b), v | β ~ N(0, σ²/β): a double integral by quadrature equals the closed form."""
    w = _free(synthetic_windows(n=2, seed=4))
    sigma, rat = 3.0, svo.RationalityPrior(2.0, 2.0)
    spec = svo.LikelihoodSpec(nuisance=NuisancePrior(desired_speed=sigma, progress=None), rationality=rat,
                              actions="longitudinal")
    closed = _loglik(w, spec, ALPHAS)
    fixed = svo.LikelihoodSpec(nuisance=None, rationality=None, actions="longitudinal")
    # Q(α, v) is exactly quadratic in v here: three builds give it everywhere; L does not depend on v
    qs = []
    for dv in (-1.0, 0.0, 1.0):
        lik = fixed.build(_shifted(w, dv))
        lik.parts()
        qs.append(lik.direct_parts(ALPHAS.expand(len(w), -1).T.contiguous()))
    (qm, ld), (q0, _), (qp, _) = qs
    c2, c1 = 0.5 * (qp + qm) - q0, 0.5 * (qp - qm)
    dof = 1.0
    a, b = rat.shape, rat.rate
    for i in range(len(ALPHAS)):
        for n in range(len(w)):
            def inner(beta, i=i, n=n):
                sd = sigma / math.sqrt(beta)

                def f(v):
                    q = float(q0[i, n] + c1[i, n] * v + c2[i, n] * v * v)
                    return math.exp(beta * q) * math.exp(-0.5 * (v / sd) ** 2) / (sd * math.sqrt(2 * math.pi))
                val = integrate.quad(f, -12 * sd, 12 * sd, limit=200)[0]
                prior = math.exp(a * math.log(b) + (a - 1) * math.log(beta) - b * beta - special.gammaln(a))
                return val * beta ** (0.5 * dof) * prior

            tot = integrate.quad(inner, 0.0, math.inf, limit=200)[0]
            ref = math.log(tot) + 0.5 * float(ld[i, n]) - 0.5 * dof * math.log(2 * math.pi)
            assert abs(float(closed[i, n]) - ref) < 1e-6, (i, n, float(closed[i, n]), ref)


def test_progress_first_order_against_reweighted_reward(synthetic_windows):
    """The progress multiplier κ: the first-order closed form against a quadrature over κ with the
    speed weight really rescaled (curvature included). Agreement within 0.05 nats on quadratic
    windows, and far closer than ignoring κ."""
    w = _free(synthetic_windows(n=3, seed=1))
    s_k = 0.3
    base = dict(rationality=None, actions="longitudinal")
    closed = _loglik(w, svo.LikelihoodSpec(nuisance=NuisancePrior(desired_speed=None, progress=s_k), **base),
                     ALPHAS)
    x, wx = np.polynomial.hermite.hermgauss(40)
    th = RewardModel.response().weights["speed"]
    vals = []
    for xi in x:
        k = 1.0 + math.sqrt(2) * s_k * xi
        rw = RewardModel.response(weights={"speed": th * k})
        vals.append(_loglik(w, svo.LikelihoodSpec(reward=rw, nuisance=None, **base), ALPHAS))
    vals = torch.stack(vals)
    numeric = torch.logsumexp(vals + torch.log(torch.as_tensor(wx / math.sqrt(math.pi)))[:, None, None], 0)
    err = float((closed - numeric).abs().max())
    ignored = float((vals[len(x) // 2] - numeric).abs().max())
    print(f"progress: first order vs quadrature max |Δ| = {err:.4f} nats; κ ignored: {ignored:.4f}")
    assert err < 0.05
    assert err < 0.5 * ignored


def test_nuisance_posterior_finds_the_desired_speed(synthetic_windows, laplace_windows):
    """Windows drawn from the model with desired speed v_true, estimated assuming v_true + 6 m/s:
    the posterior of desired_speed, pooled over the windows (one driver), covers v_true."""
    base = synthetic_windows(n=40, seed=7)
    rw = RewardModel.response()
    drawn = laplace_windows(_free(base), torch.full((40,), 0.3, dtype=torch.float64), reward=rw, seed=3)
    v_true = drawn.desired_speed.clone()
    assumed = dataclasses.replace(drawn, desired_speed=v_true + 6.0,
                                  vehicle_id=np.zeros(len(drawn), np.int64),
                                  recording=np.full(len(drawn), "r"))
    spec = svo.LikelihoodSpec(reward=rw, scoring="window", censor=None)
    lik = spec.build(assumed).composite([list(range(len(drawn)))])
    mean, V = lik.parts().nuisance.posterior(torch.full((1, len(lik)), 0.3, dtype=torch.float64))
    j = lik.parts().nuisance.names.index("desired_speed")
    est, sd = float(mean[0, -1, j]), math.sqrt(float(V[0, -1, j, j]))
    assert abs(est - float(v_true[0])) < 3 * sd + 0.5, (est, float(v_true[0]), sd)
    assert abs(est - float(v_true[0] + 6.0)) > 2.0  # it moved off the assumed value


def test_spec_validation():
    with pytest.raises(ValueError, match="positive sd"):
        NuisancePrior(desired_speed=-1.0)
    with pytest.raises(ValueError, match="at least one"):
        NuisancePrior(desired_speed=None, progress=None)
    with pytest.raises(ValueError, match="indefinite='restrict'"):
        svo.LikelihoodSpec(nuisance=NuisancePrior(), indefinite="floor")
    assert svo.LikelihoodSpec(indefinite="floor").nuisance is None  # "auto"
    assert svo.LikelihoodSpec().nuisance == NuisancePrior()
    assert svo.LikelihoodSpec.paper().nuisance is None
    assert svo.LikelihoodSpec(nuisance=None).replace(actions="longitudinal").nuisance is None
    assert svo.LikelihoodSpec().replace(indefinite="floor").nuisance is None


def test_nuisance_draws_where_the_statistics_are_extreme(synthetic_windows):
    """Next to a support edge a = J₁ᵀPJ₁ is huge and (a + Σ⁻¹)⁻¹ nearly singular, and an interpolant
    can overshoot a below 0: the draws of ν stay finite, and a is projected onto the PSD cone."""
    from svo_infer.infer.samplers import SamplerOutput, _with_beta
    from svo_infer.model.likelihood.nuisance import _conditional, _unpack

    w = synthetic_windows(n=2, seed=5)
    lik = svo.LikelihoodSpec(rationality=None, actions="longitudinal").build(w)
    nu = lik.parts().nuisance
    for st in nu.stats[:3]:  # the packed a (upper triangle of 2 × 2)
        st.coeffs *= 1e12
        st.dcoeffs *= 1e12
    nu._memo.clear()
    out = _with_beta(SamplerOutput(np.zeros((1, 5, 2)), {}, {}), lik, seed=0)
    for name in nu.names:
        assert np.isfinite(out.variables[name]).all()
    a, _ = _unpack(torch.tensor([[-1.0, 0.0, 2.0, 0.3, 0.1]], dtype=torch.float64), 2)
    assert float(torch.linalg.eigvalsh(a).min()) >= 0.0
    assert torch.allclose(a, torch.tensor([[[0.0, 0.0], [0.0, 2.0]]], dtype=torch.float64))
    # the closed-form 2 × 2 algebra (projection, inverse, log-determinant) against linalg, on
    # PSD, rank-1-up-to-rounding and indefinite statistics
    g = torch.Generator().manual_seed(2)
    J = torch.randn(400, 2, 2, generator=g, dtype=torch.float64)
    A = J @ J.transpose(-1, -2)
    A[100:200] = J[100:200, :, :1] @ J[100:200, :, :1].transpose(-1, -2) - 1e-12 * torch.eye(2, dtype=torch.float64)
    A[200:] = A[200:] - 2.0 * torch.eye(2, dtype=torch.float64)  # indefinite or negative definite
    bvec = torch.randn(400, 2, generator=g, dtype=torch.float64)
    stats = torch.cat([A[:, 0, 0:1], A[:, 0, 1:2], A[:, 1, 1:2], bvec], -1)
    var = torch.tensor([9.0, 0.25], dtype=torch.float64)
    b, V, Vb, logdet = _conditional(stats, var)
    lam, Q = torch.linalg.eigh(A)
    Ap = (Q * lam.clamp(min=0.0)[..., None, :]) @ Q.transpose(-1, -2)
    Vr = torch.linalg.inv(Ap + torch.diag(1.0 / var))
    torch.testing.assert_close(V, Vr, rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(Vb, (Vr @ bvec[..., None])[..., 0], rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(logdet, torch.logdet(torch.eye(2, dtype=torch.float64) + var[:, None] * Ap),
                               rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(b, bvec, rtol=0, atol=0)
