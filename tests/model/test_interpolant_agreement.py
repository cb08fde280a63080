"""The fast paths agree with their references: the optimum expansion's batched Newton solve
(against an independent Newton solution on recorded windows) and the vectorised MCMC
diagnostics of ``Posterior.summary()`` (against ArviZ)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
from _windows import _optimum_actions

import svo_infer as svo
from svo_infer.infer.posterior import mcmc_diagnostics
from svo_infer.model.likelihood import LikelihoodSpec
from svo_infer.model.reward import RewardModel

SAMPLE = Path(svo.__file__).parent / "sample_data" / "highd" / "01_tracks.csv"


@pytest.mark.parametrize("features", ["paper", "response"])
def test_optimum_parts_match_an_independent_newton_solution(features):
    rm = RewardModel() if features == "paper" else RewardModel.response()
    wins = svo.windows(svo.resample(svo.read_tracks(SAMPLE), hz=5), stride=5)
    busy = torch.argsort(wins.neighbour_mask.any(-1).sum(1), descending=True, stable=True)
    w = wins[busy[:4].numpy()]
    lik = LikelihoodSpec(reward=rm, laplace="optimum", scoring="window").build(w)  # Q, L of the whole plan
    alphas = torch.tensor([-1.2, 0.3, 1.9, 3.0], dtype=torch.float64)
    q, ld = lik.direct_parts(alphas[:, None].expand(-1, len(w)))
    u = w.flat_actions()
    for j, a in enumerate(alphas):
        at = a.expand(len(w))
        u_star, A, _ = _optimum_actions(rm, w, at)
        q_ref = rm.reward(w, u, at) - rm.reward(w, u_star, at)
        ld_ref = torch.linalg.slogdet(A)[1]
        torch.testing.assert_close(q[j], q_ref, rtol=0, atol=1e-8)
        torch.testing.assert_close(ld[j], ld_ref, rtol=0, atol=1e-8)


def test_combined_equals_contracted_per_feature_derivatives():
    """``RewardModel.combined`` (no per-feature Hessians) = the per-feature derivatives contracted."""
    wins = svo.windows(svo.resample(svo.read_tracks(SAMPLE), hz=5), stride=20)
    g = torch.Generator().manual_seed(0)
    for rm in (RewardModel(), RewardModel.response()):
        a = -math.pi / 2 + 1.5 * math.pi * torch.rand(len(wins), generator=g, dtype=torch.float64)
        fw = rm.angle_weights(a)
        u = wins.flat_actions() + 0.2 * torch.randn(len(wins), 28, generator=g, dtype=torch.float64)
        v, gr, H = rm.combined(wins, u, fw)
        D = rm.derivatives(wins, u)
        torch.testing.assert_close(v, (D.value * fw).sum(-1), rtol=0, atol=1e-10)
        torch.testing.assert_close(gr, torch.einsum("nf,nfd->nd", fw, D.grad), rtol=0, atol=1e-10)
        torch.testing.assert_close(H, torch.einsum("nf,nfde->nde", fw, D.hess), rtol=0, atol=1e-10)


@pytest.mark.parametrize("shape", [(4, 200, 40), (2, 50, 7), (1, 40, 5), (4, 7, 6)])
def test_vectorised_diagnostics_equal_arviz(shape):
    import arviz as az

    rng = np.random.default_rng(1)
    x = rng.standard_normal(shape).cumsum(1) * 0.2 + rng.standard_normal(shape)
    x[..., 0] = 0.5  # constant draws
    x[..., 1] = np.round(x[..., 1], 1)  # ties
    ours = mcmc_diagnostics(x)
    post = az.from_dict(posterior={"alpha": x}, dims={"alpha": ["window"]}).posterior
    ref = {"r_hat": az.rhat(post)["alpha"].values, "ess_bulk": az.ess(post, method="bulk")["alpha"].values,
           "ess_tail": az.ess(post, method="tail")["alpha"].values,
           "mcse_mean": az.mcse(post, method="mean")["alpha"].values}
    for k, v in ref.items():
        np.testing.assert_allclose(ours[k], v, rtol=1e-10, atol=1e-12, equal_nan=True, err_msg=k)


def test_clenshaw_on_windows_of_mixed_degree_equals_the_cosine_sum():
    """Tables padded to the largest degree are evaluated with each window's own recurrence
    length (windows ordered by degree): the value, its analytic derivative and its autograd
    derivative equal the direct sums Σ c_k cos(k arccos x)."""
    from svo_infer.model.likelihood.interpolant import ChebyshevLogLik

    g = torch.Generator().manual_seed(0)
    N, M1 = 300, 65
    degree = torch.randint(4, 40, (N,), generator=g)
    degree[:5] = M1 - 1  # a few at the table's full degree
    keep = torch.arange(M1)[None, :] <= degree[:, None]
    values = torch.randn(N, M1, generator=g, dtype=torch.float64)
    fit = ChebyshevLogLik.fit(values, -1.5, 3.1)
    f = ChebyshevLogLik(fit.coeffs * keep, fit.dcoeffs * keep, -1.5, 3.1, fit.error)
    alpha = -1.5 + 4.6 * torch.rand(40, N, generator=g, dtype=torch.float64)
    x, half = f._x(alpha)
    T = torch.cos(torch.acos(x)[..., None] * torch.arange(M1, dtype=torch.float64))
    want, dwant = (T * f.coeffs).sum(-1), (T * f.dcoeffs).sum(-1) / half
    ll, dll = f(alpha)
    torch.testing.assert_close(ll, want, rtol=0, atol=1e-11)
    torch.testing.assert_close(dll, dwant, rtol=0, atol=1e-9)
    a = alpha.clone().requires_grad_(True)
    plain = f(a, with_grad=False)
    torch.testing.assert_close(plain.detach(), ll, rtol=0, atol=0)
    plain.sum().backward()
    h = 1e-6
    fd = (f(alpha + h, with_grad=False) - f(alpha - h, with_grad=False)) / (2 * h)
    assert ((a.grad - fd).abs() / (1 + fd.abs())).max() < 1e-6


def test_many_interpolants_at_once_equal_their_own_evaluations():
    """:func:`evaluate_many` (one T_k(x) table per block, all coefficient tables contracted at
    once) equals each interpolant's Clenshaw evaluation, windows of mixed degree and tables of
    different lengths included."""
    from svo_infer.model.likelihood.interpolant import ChebyshevLogLik, evaluate_many

    g = torch.Generator().manual_seed(1)
    N = 70
    tables = []
    for M1 in (17, 33, 65):
        degree = torch.randint(3, M1, (N,), generator=g)
        keep = torch.arange(M1)[None, :] <= degree[:, None]
        fit = ChebyshevLogLik.fit(torch.randn(N, M1, generator=g, dtype=torch.float64), -1.5, 3.1)
        tables.append(ChebyshevLogLik(fit.coeffs * keep, fit.dcoeffs * keep, -1.5, 3.1, fit.error))
    alpha = -1.5 + 4.6 * torch.rand(3, 40, N, generator=g, dtype=torch.float64)
    alpha[0, 0] = -1.5  # the ends of the interval
    alpha[0, 1] = 3.1
    got = evaluate_many(tables, alpha)
    assert got.shape == (3, 40, N, 3)
    for j, f in enumerate(tables):
        want = f(alpha, with_grad=False)
        torch.testing.assert_close(got[..., j], want, rtol=0, atol=1e-12 * (1 + float(want.abs().max())))
