"""Laplace likelihood against closed forms, quadrature, importance sampling; interpolant; regularisation."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.integrate
import scipy.stats
import torch
from _windows import is_log_z, synthetic_windows

from svo_infer.model.likelihood import LaplaceLikelihood, laplace_log_likelihood
from svo_infer.model.reward import RewardModel, trig_combine

LOW, HIGH = -math.pi / 2, math.pi
# whole-window scoring with β = 1 and the driver's tastes assumed (the settings of these closed-form
# and quadrature checks of the Laplace law; LaplaceLikelihood defaults to LikelihoodSpec()'s
# first-action scoring with β and the tastes inferred — the tastes' integral is checked against
# quadrature in test_nuisance.py)
WINDOW = dict(scoring="window", rationality=None, nuisance=None)


def _spd(d, g, lo, hi):
    Q, _ = torch.linalg.qr(torch.randn(d, d, generator=g, dtype=torch.float64))
    lam = lo + (hi - lo) * torch.rand(d, generator=g, dtype=torch.float64)
    return Q @ torch.diag(lam) @ Q.T


def _quadratic_groups(N, d, seed=0):
    """Group tuple of a concave quadratic reward: −H(α) = A0 + cos α A_i + sin α A_g ≻ 0 on [−π, π]."""
    g = torch.Generator().manual_seed(seed)
    Ai = torch.stack([_spd(d, g, 0.1, 1.0) for _ in range(N)])
    Ag = torch.stack([_spd(d, g, 0.1, 1.0) for _ in range(N)])
    A0 = torch.stack([_spd(d, g, 2.0, 4.0) for _ in range(N)])  # λ_min(A0) ≥ 2 > |cos|+|sin| ≤ √2
    grad = torch.randn(N, 3, d, generator=g, dtype=torch.float64)
    value = torch.randn(N, 3, generator=g, dtype=torch.float64)
    hess = -torch.stack([A0, Ai, Ag], 1)
    return value, grad, hess


def _closed_form_logp(grad, hess, alpha):
    """log N(u; u + A⁻¹g, A⁻¹) of the Gaussian exp(R)/∫exp(R), R(u') quadratic about the demo u."""
    out = np.empty(alpha.shape)
    for p in range(alpha.shape[0]):
        for n in range(alpha.shape[1]):
            a = float(alpha[p, n])
            coef = np.array([1.0, math.cos(a), math.sin(a)])
            gv = np.einsum("k,kd->d", coef, grad[n].numpy())
            A = -np.einsum("k,kde->de", coef, hess[n].numpy())
            cov = np.linalg.inv(A)
            u = np.zeros(len(gv))
            out[p, n] = scipy.stats.multivariate_normal(mean=u + cov @ gv, cov=cov).logpdf(u)
    return out


@pytest.mark.parametrize("d", [1, 2, 7, 28])
def test_laplace_exact_for_concave_quadratic(d):
    N = 5
    groups = _quadratic_groups(N, d, seed=d)
    alpha = torch.empty(6, N, dtype=torch.float64).uniform_(-math.pi, math.pi, generator=torch.Generator().manual_seed(1))
    ll, ok = laplace_log_likelihood(groups, alpha)
    assert ok.all()
    truth = _closed_form_logp(groups[1], groups[2], alpha)
    rel = np.abs(ll.numpy() - truth) / np.abs(truth)
    print(f"d={d}: max relative error of demo-mode Laplace vs closed form {rel.max():.2e}")
    assert rel.max() <= 1e-8


@pytest.mark.parametrize("d", [1, 2])
def test_closed_form_normaliser_by_quadrature(d):
    """log Z of exp(R), R(u') = r + gᵀu' + ½u'ᵀHu', by brute-force quadrature = Laplace value."""
    value, grad, hess = _quadratic_groups(1, d, seed=10 + d)
    for a in (-1.2, 0.4, 2.9):
        alpha = torch.tensor([[a]], dtype=torch.float64)
        ll, _ = laplace_log_likelihood((value, grad, hess), alpha)
        gv = trig_combine(grad, alpha)[0, 0].numpy()
        H = trig_combine(hess, alpha)[0, 0].numpy()
        r0 = 0.0  # R at the demo u = 0; log P(u=0) = r0 − log Z
        mode = np.linalg.solve(-H, gv)
        sd = np.sqrt(np.diag(np.linalg.inv(-H)))

        def f(*x, r0=r0, gv=gv, H=H):
            x = np.asarray(x[::-1])  # dblquad passes (y, x)
            return math.exp(r0 + gv @ x + 0.5 * x @ H @ x)

        lim = [(m - 12 * s, m + 12 * s) for m, s in zip(mode, sd, strict=True)]
        if d == 1:
            Z, _ = scipy.integrate.quad(f, *lim[0], epsabs=0, epsrel=1e-12, limit=200)
        else:
            Z, _ = scipy.integrate.dblquad(f, *lim[0], *lim[1], epsabs=0, epsrel=1e-11)
        logp_quad = r0 - math.log(Z)
        assert abs(float(ll) - logp_quad) <= 1e-8 * abs(logp_quad) + 1e-10


def _no_neighbour_windows(n=4, seed=0):
    w = synthetic_windows(n, seed=seed)
    w.neighbour_mask = torch.zeros_like(w.neighbour_mask)
    g = torch.Generator().manual_seed(seed)
    w.initial_accel = 0.5 * torch.randn(n, 2, generator=g, dtype=torch.float64)
    return w


def test_demo_and_optimum_agree_on_quadratic_reward():
    """Without neighbours R_g ≡ 0 and R_0, R_i are exactly quadratic in u: both modes are exact."""
    w = _no_neighbour_windows(4)
    rm = RewardModel()
    alpha = torch.linspace(LOW, HIGH, 7, dtype=torch.float64)[:, None].expand(-1, len(w))
    demo = LaplaceLikelihood(w, rm, laplace="demo", **WINDOW).log_prob(alpha)
    opt = LaplaceLikelihood(w, rm, laplace="optimum", **WINDOW).log_prob(alpha)
    # truth: the Gaussian with the autograd Hessian/gradient of R_α at the demo
    u = w.flat_actions()
    truth = np.empty(alpha.shape)
    for p in range(alpha.shape[0]):
        a = alpha[p]
        gv = torch.autograd.functional.jacobian(lambda x, a=a: rm.reward(w, x, a).sum(), u)
        H = torch.autograd.functional.hessian(lambda x, a=a: rm.reward(w, x, a).sum(), u)
        for n in range(len(w)):
            A = -H[n, :, n].numpy()
            cov = np.linalg.inv(A)
            truth[p, n] = scipy.stats.multivariate_normal(u[n].numpy() + cov @ gv[n].numpy(), cov).logpdf(u[n].numpy())
    err_d = np.abs(demo.numpy() - truth).max()
    err_o = np.abs(opt.numpy() - truth).max()
    print(f"quadratic real reward: |demo - truth| {err_d:.2e}, |optimum - truth| {err_o:.2e} nats")
    assert err_d < 1e-8 * np.abs(truth).max()
    assert err_o < 1e-8 * np.abs(truth).max()


def test_demo_and_optimum_close_with_far_neighbours():
    """Neighbours 300 m away: features nearly quadratic, the two modes agree to 1e-6 nats."""
    w = synthetic_windows(4, seed=2)
    w.neighbours = w.neighbours.clone()
    w.neighbours[..., 0] += torch.tensor([300.0, -300.0, 300.0], dtype=torch.float64)[None, :, None]
    alpha = torch.linspace(LOW, HIGH, 5, dtype=torch.float64)[:, None].expand(-1, len(w))
    demo = LaplaceLikelihood(w, laplace="demo", **WINDOW).log_prob(alpha)
    opt = LaplaceLikelihood(w, laplace="optimum", **WINDOW).log_prob(alpha)
    err = (demo - opt).abs().max().item()
    print(f"far neighbours: max |demo - optimum| = {err:.2e} nats")
    assert err < 1e-6


@pytest.mark.parametrize("features", ["paper", "response"])
def test_log_z_against_importance_sampling(features):
    """Laplace log Z(α) on the real reward (the paper's features and the response reward) vs
    importance sampling (30k draws, d = 28) on 3 windows × 4 α."""
    rm = RewardModel() if features == "paper" else RewardModel.response()
    w = synthetic_windows(3, seed=5)
    u = w.flat_actions()
    errs_o, errs_d = [], []
    for n in range(len(w)):
        w1 = w[n]
        for a in (-math.pi / 2 + 0.05, 0.0, math.pi / 2, 3 * math.pi / 4):
            log_z, se, ess = is_log_z(rm, w1, a, 30000, seed=17 * n + 1)
            at = torch.tensor([[a]], dtype=torch.float64)
            r_demo = float(rm.reward(w1, u[n : n + 1], at[0]))
            lz_opt = r_demo - float(LaplaceLikelihood(w1, rm, laplace="optimum", **WINDOW).log_prob(at))
            lz_demo = r_demo - float(LaplaceLikelihood(w1, rm, laplace="demo", **WINDOW).log_prob(at))
            errs_o.append(lz_opt - log_z)
            errs_d.append(lz_demo - log_z)
            print(f"window {n} α={a:+.3f}: log Z IS {log_z:.4f} ± {se:.4f} (ESS {ess:.0f}); "
                  f"Laplace optimum err {lz_opt - log_z:+.4f}, demo err {lz_demo - log_z:+.4f} nats")
            assert se < 0.01
    errs_o, errs_d = np.abs(errs_o), np.abs(errs_d)
    print(f"max |log Z error|: optimum {errs_o.max():.4f}, demo {errs_d.max():.4f} nats")
    assert errs_o.max() < 0.05
    if features == "paper":
        assert errs_d.max() < 0.15
    else:  # measured 0.74 nats on the response reward (docs/model.md): the optimum is the accurate one
        assert errs_d.max() > errs_o.max()


@pytest.mark.parametrize("features", ["paper", "response"])
def test_chebyshev_interpolant_matches_exact(features):
    w = synthetic_windows(4, seed=4)
    reward = RewardModel.paper() if features == "paper" else RewardModel.response()
    # the optimum's node values carry Newton's stopping noise: a last step < 1e-6 m/s² (_NEWTON_TOL)
    # leaves −H(u*) exact to O(1e-6 · ∂³R): 1.2e-8 nats measured on the paper's reward (1e-9 m/s²
    # gave < 1e-8), below 1e-6 on the response reward's smooth gates (10³ below INTERP_TOL)
    tol = {"paper": 1e-7, "response": 1e-6}[features]
    for laplace in ("demo", "optimum"):
        L = LaplaceLikelihood(w, reward=reward, laplace=laplace, degree=48, **WINDOW)
        interp = L.interpolant()
        g = torch.Generator().manual_seed(3)
        alpha = LOW + (HIGH - LOW) * torch.rand(9, len(w), generator=g, dtype=torch.float64)
        exact = L.log_prob(alpha)
        ll, dll = interp(alpha)
        ll_plain = interp(alpha, with_grad=False)
        err = (ll - exact).abs().max().item()
        h = 1e-5
        fd = (L.log_prob(alpha + h) - L.log_prob(alpha - h)) / (2 * h)
        derr = ((dll - fd).abs() / (1 + fd.abs())).max().item()
        print(f"{laplace}: interpolant max error {err:.2e} nats, d/dα vs FD {derr:.2e}, "
              f"reported error {interp.error.max().item():.2e}")
        assert err < (1e-8 if laplace == "demo" else tol)
        torch.testing.assert_close(ll_plain, ll, rtol=1e-10, atol=1e-10)
        assert derr < 1e-5


def test_regularised_window_is_listed_and_smooth():
    """The previous rule, ``indefinite="floor"``: a finite, smooth, floored likelihood."""
    w = synthetic_windows(3, seed=6)
    rm = RewardModel(weights={"effort": -1.0})  # −H(α) indefinite for every α here
    L = LaplaceLikelihood(w, rm, laplace="demo", indefinite="floor", **WINDOW)
    diag = L.diagnostics()
    assert diag["n_regularised"] >= 1
    # check indefiniteness truly happens on the listed windows
    _, _, he = rm.derivatives(w).groups(rm.weight_vector())
    alpha = torch.linspace(LOW, HIGH, 301, dtype=torch.float64)
    lam = torch.linalg.eigvalsh(-trig_combine(he, alpha[:, None].expand(-1, len(w)))).min(-1).values
    indefinite = (lam <= 0).any(0)
    assert set(np.flatnonzero(indefinite.numpy())) <= set(diag["regularised"])
    assert indefinite.any()
    # finite and smooth: second differences converge (a kink would make them grow like 1/h)
    a = torch.linspace(LOW + 0.01, HIGH - 0.01, 601, dtype=torch.float64)[:, None].expand(-1, len(w))
    ll = L.log_prob(a)
    assert torch.isfinite(ll).all()
    d2 = []
    for h in (1e-2, 1e-3):
        d2.append(((L.log_prob(a + h) - 2 * ll + L.log_prob(a - h)) / h**2).abs().max().item())
    print(f"regularised windows {diag['regularised']}: max |d²ll/dα²| at h=1e-2: {d2[0]:.3g}, h=1e-3: {d2[1]:.3g}")
    assert d2[1] < 1.5 * d2[0] + 1.0
    ll_i, _ = L(a)
    assert torch.isfinite(ll_i).all()


def test_chebyshev_direct_and_clenshaw_paths_agree():
    """Small batches use the cosine table, large ones the Clenshaw recurrence: same values."""
    from svo_infer.model.likelihood import _DIRECT_MAX, ChebyshevLogLik

    g = torch.Generator().manual_seed(0)
    n = 8
    vals = torch.randn(n, 33, generator=g, dtype=torch.float64).cumsum(-1)
    interp = ChebyshevLogLik.fit(vals, -math.pi / 2, math.pi)
    a_small = -math.pi / 2 + 1.5 * math.pi * torch.rand(4, n, generator=g, dtype=torch.float64)
    a_small[0, 0], a_small[0, 1] = -math.pi / 2, math.pi  # the bounds
    reps = _DIRECT_MAX // n + 1  # a batch above the threshold holding the same points first
    a_large = torch.cat([a_small, a_small[:1].expand(reps, -1)])
    ll_s, d_s = interp(a_small)
    ll_l, d_l = interp(a_large)
    torch.testing.assert_close(ll_s, ll_l[:4], rtol=0, atol=1e-11)
    torch.testing.assert_close(d_s, d_l[:4], rtol=0, atol=1e-10)
    # and against the values at the nodes (interpolation is exact there)
    nodes = ChebyshevLogLik.nodes(-math.pi / 2, math.pi, 32)
    ll_n, _ = interp(nodes[:, None].expand(-1, n).contiguous())
    torch.testing.assert_close(ll_n, vals.T, rtol=0, atol=1e-10)


def test_interpolation_degree_adapts_per_window_to_the_error_target():
    """Started at a low degree, windows whose estimated error exceeds INTERP_TOL are refitted at
    higher degrees until they meet it; the interpolant then agrees with direct evaluation."""
    from svo_infer.model.likelihood import INTERP_TOL, LikelihoodSpec

    w = synthetic_windows(12, seed=2)
    lik = LikelihoodSpec(degree=6).build(w)
    parts = lik.parts()
    used = lik.degree_used
    assert (used > 6).any() and parts.data.coeffs.shape[1] == int(used.max()) + 1
    assert float((parts.data.error + 0.5 * parts.logdet.error).max()) <= INTERP_TOL
    g = torch.Generator().manual_seed(0)
    a = LOW + (HIGH - LOW) * torch.rand(25, len(w), generator=g, dtype=torch.float64)
    assert float((lik(a, with_grad=False) - lik.log_prob(a)).abs().max()) <= INTERP_TOL
    # windows that met the target at the start keep their coefficients (zeros above)
    low = torch.nonzero(used == 6)[:, 0]
    if len(low):
        assert (parts.data.coeffs[low, 7:] == 0).all()


def test_law_nowhere_defined_is_an_error():
    """effort −1: −H(α) is positive definite at no α of these windows — no MaxEnt law at all."""
    w = synthetic_windows(3, seed=6)
    with pytest.raises(ValueError, match="positive definite at no α"):
        LaplaceLikelihood(w, RewardModel(weights={"effort": -1.0}), laplace="demo", **WINDOW).parts()


@pytest.mark.parametrize("laplace", ["demo", "optimum"])
def test_support_restricted_where_the_law_does_not_exist(laplace):
    """effort 0.5: −H(α) is not positive definite on ~30 % of [−π/2, π]. There the likelihood is
    0 (−inf), the support is reported, the grid posterior puts no mass there and HMC refuses."""
    import warnings

    from svo_infer import estimate
    from svo_infer.model.likelihood import LikelihoodSpec

    w = synthetic_windows(3, seed=6)
    if laplace == "optimum":  # a Newton solve per scanned and bisected α: one window suffices
        w = w[[0]]
    rm = RewardModel(weights={"effort": 0.5})
    spec = LikelihoodSpec(reward=rm, laplace=laplace)
    L = spec.build(w)
    iv = L.support_intervals()
    rep = L.support_report()
    assert L.restricted.all() and L.diagnostics()["n_restricted"] == len(w)
    assert ((rep["support_excluded"] > 0.2) & (rep["support_excluded"] < 0.5)).all()
    a = torch.linspace(LOW, HIGH, 1501, dtype=torch.float64)[:, None].expand(-1, len(w))
    ll, li = L.log_prob(a), L(a, with_grad=False)
    inside = torch.isfinite(ll)
    assert (torch.isfinite(li) == inside).all() and inside.any(0).all() and (~inside).any(0).all()
    if laplace == "demo":  # the support is exactly where −H at the demonstration is positive definite
        _, _, he = rm.derivatives(w).groups(rm.weight_vector())
        lam = torch.linalg.eigvalsh(-trig_combine(he, a)).min(-1).values
        assert ((lam > 0) == inside).all()
        for n in range(len(w)):  # the boundaries, bisected: λ_min changes sign within 1e-9 rad
            for lo, hi in iv[n]:
                for b in (lo, hi):
                    if LOW < b < HIGH:
                        e = torch.tensor([b - 1e-9, b + 1e-9], dtype=torch.float64)
                        lb = torch.linalg.eigvalsh(-trig_combine(he[n:n + 1], e[:, None])).min(-1).values
                        assert (lb[0] > 0) != (lb[1] > 0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        post = estimate(w, likelihood=L, sampler="grid", progress=False)
        s = post.summary()
        np.testing.assert_allclose(s["support_excluded"], rep["support_excluded"])
        for n in range(len(w)):  # no draw outside the support
            d = post.draws[..., n].ravel()
            ok = np.zeros(d.shape, dtype=bool)
            for lo, hi in iv[n]:
                ok |= (d >= lo) & (d <= hi)
            assert ok.all()
        for sampler in ("hmc", "paper-hmc", "nuts"):
            with pytest.raises(ValueError, match="restricted support"):
                estimate(w, likelihood=L, sampler=sampler, progress=False)
        # the previous rule stays reachable: finite everywhere
        if laplace == "demo":
            lf = spec.replace(indefinite="floor").build(w)
            assert torch.isfinite(lf.log_prob(a)).all() and not lf.restricted.any()


def test_support_survives_subset_power_and_composite():
    """Subsets keep a window's support, a power of 0 lifts it, a composite intersects them."""
    from svo_infer.model.likelihood import LikelihoodSpec

    w = synthetic_windows(3, seed=6)
    L = LikelihoodSpec(reward=RewardModel(weights={"effort": 0.5})).build(w)
    iv = L.support_intervals()
    assert L.subset([2, 0]).support_intervals() == [iv[2], iv[0]]
    assert L.scaled(torch.tensor([1.0, 0.0, 1.0], dtype=torch.float64)).support_intervals()[1] == [(LOW, HIGH)]
    comp = L.composite([[0, 1, 2]]).support_intervals()
    assert comp[0] == iv[0]
    lo = max(iv[n][0][0] for n in range(3))
    hi = min(iv[n][-1][1] for n in range(3))
    assert comp[2][0][0] == pytest.approx(lo) and comp[2][-1][1] == pytest.approx(hi)


def test_named_configurations():
    """LikelihoodSpec.paper() is the paper's model, .social() this release's; fields override."""
    from svo_infer import ConstraintRule, RationalityPrior
    from svo_infer.model.likelihood import LikelihoodSpec
    from svo_infer.model.reward import PAPER_FEATURES, RESPONSE_FEATURES

    p = LikelihoodSpec.paper()
    assert (p.laplace, p.rationality, p.scoring, p.censor, p.indefinite) == ("demo", None, "window", None, "floor")
    assert p.reward.features == PAPER_FEATURES
    s = LikelihoodSpec.social(actions="longitudinal")
    assert (s.laplace, s.scoring, s.indefinite, s.actions) == ("optimum", "first-action", "restrict", "longitudinal")
    assert isinstance(s.rationality, RationalityPrior) and isinstance(s.censor, ConstraintRule)
    assert s.reward.features == RESPONSE_FEATURES
    assert LikelihoodSpec.named("default") == LikelihoodSpec()
    assert LikelihoodSpec.named("paper", actions="longitudinal").actions == "longitudinal"
    with pytest.raises(ValueError, match="unknown configuration 'nice'"):
        LikelihoodSpec.named("nice")


def test_laplace_likelihood_defaults_are_the_default_model():
    """Without keywords LaplaceLikelihood is LikelihoodSpec()'s model (not the paper's): the same
    spec, every keyword default equal to the spec's field default, the same numbers."""
    import dataclasses
    import inspect

    from svo_infer.model.likelihood import LikelihoodSpec

    spec = LikelihoodSpec()
    sig = inspect.signature(LaplaceLikelihood).parameters
    shared = [f for f in dataclasses.fields(LikelihoodSpec) if f.name in sig]
    assert {f.name for f in shared} >= {"laplace", "actions", "degree", "newton_steps", "rationality", "scoring",
                                         "censor", "indefinite", "reward"}
    for f in shared:
        field_default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        assert sig[f.name].default == field_default, f.name
    w = synthetic_windows(4, seed=2)
    bare, built = LaplaceLikelihood(w), spec.build(w)
    assert bare.spec == spec and bare.laplace == "optimum" and bare.scoring == "first-action"
    assert bare.rationality == spec.rationality and bare.censor == spec.censor and bare.censor is not None
    alpha = torch.linspace(LOW, HIGH, 9, dtype=torch.float64)[:, None].expand(-1, len(w))
    assert torch.equal(bare.log_prob(alpha), built.log_prob(alpha))
    assert torch.equal(bare(alpha, with_grad=False), built(alpha, with_grad=False))
    # and not the paper's model
    paper = LikelihoodSpec.paper().build(w)
    assert not torch.allclose(bare.log_prob(alpha), paper.log_prob(alpha))


def test_spec_choice_annotations_match_the_validated_choices():
    """The Literal annotations of LikelihoodSpec list exactly the choices __post_init__ accepts."""
    import typing

    from svo_infer.model.constraints import ConstraintRule
    from svo_infer.model.likelihood import (
        ACTION_SETS,
        INDEFINITE_RULES,
        LAPLACE_MODES,
        LikelihoodSpec,
    )
    from svo_infer.model.likelihood.constants import SCORINGS

    hints = typing.get_type_hints(LikelihoodSpec)
    for name, choices in (("laplace", LAPLACE_MODES), ("actions", tuple(ACTION_SETS)), ("scoring", SCORINGS),
                          ("indefinite", INDEFINITE_RULES)):
        assert typing.get_origin(hints[name]) is typing.Literal, name
        assert set(typing.get_args(hints[name])) == set(choices), name
        for c in choices:  # each accepted at run time
            LikelihoodSpec(**{name: c})
        with pytest.raises(ValueError, match=name):
            LikelihoodSpec(**{name: "nonsense"})
    args = typing.get_args(hints["censor"])
    assert ConstraintRule in args and type(None) in args
    assert typing.Literal["auto"] in args
