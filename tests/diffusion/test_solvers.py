"""Few-step reverse-diffusion solvers: respacing, DDIM η, DPM-Solver++(2M), against truth.

The Gaussian toy: data x0 ~ N(μ, diag σ0²) in 2-D. Then x_t ~ N(a μ, a² σ0² + s²) with
a = sqrt(abar_t), s = sqrt(1 − abar_t), and the optimal (MSE) noise predictor is analytic:
ε*(x_t, t) = E[ε | x_t] = s (x_t − a μ) / (a² σ0² + s²). A correct solver fed ε* returns
samples with mean μ and sd σ0 up to its discretisation error.
"""

from __future__ import annotations

import math

import pytest
import torch

from diffusion import (
    SOLVERS,
    DDIMSolver,
    DDPMSolver,
    DiffusionConfig,
    DPMSolver,
    NoiseSchedule,
    TemporalUNet,
    timestep_grid,
)
from diffusion.predict import Predictor

torch.set_num_threads(1)

T = 200
MU = torch.tensor([1.0, -0.5], dtype=torch.float64)
SD = torch.tensor([0.6, 0.3], dtype=torch.float64)


@pytest.fixture(scope="module")
def sched():
    return NoiseSchedule(T)


def gaussian_eps(s: NoiseSchedule):
    def eps_fn(x, u):
        t = (u.double() * s.steps).round().long()
        ab = s.alpha_bar[t - 1][:, None]
        return (1 - ab).sqrt() * (x - ab.sqrt() * MU) / (ab * SD**2 + 1 - ab)

    return eps_fn


def arbitrary_eps(x, u):  # a smooth stand-in for a network
    return 0.4 * torch.tanh(x) + 0.2 * u.to(x.dtype)[:, None] - 0.1


# ---------------------------------------------------------------------- the respaced schedule
def test_full_respaced_chain_is_the_ddpm_schedule_exactly(sched):
    for spacing in ("time", "logsnr"):
        full = DDPMSolver(sched, T, spacing=spacing)
        assert torch.equal(full.timesteps, torch.arange(1, T + 1))
        assert torch.equal(full.betas, sched.betas)
        assert torch.equal(full.alpha_bar, sched.alpha_bar)
        assert torch.equal(full.alpha_bar_prev, sched.alpha_bar_prev)
        torch.testing.assert_close(full.posterior_variance, sched.posterior_variance)


@pytest.mark.parametrize("spacing", ["time", "logsnr"])
@pytest.mark.parametrize("n", [1, 2, 10, 40, 199])
def test_respaced_alpha_bar_at_kept_steps_is_the_original(sched, spacing, n):
    smp = DDPMSolver(sched, n, spacing=spacing)
    ts = smp.timesteps
    assert len(ts) == n and int(ts[-1]) == T and int(ts[0]) >= 1 and bool((ts.diff() > 0).all())
    assert torch.equal(smp.alpha_bar, sched.alpha_bar[ts - 1])
    # the respaced betas' cumulative product reproduces abar at the kept steps
    torch.testing.assert_close(
        torch.cumprod(1 - smp.betas, 0), sched.alpha_bar[ts - 1], rtol=1e-8, atol=1e-15
    )
    assert bool(((smp.betas > 0) & (smp.betas < 1)).all())
    var = smp.posterior_variance
    assert bool((var[1:] <= smp.betas[1:]).all()) and float(var[0]) == 0.0


def test_timestep_grids(sched):
    assert timestep_grid(sched, 40, "time").tolist() == list(range(5, 201, 5))
    assert timestep_grid(sched, 200, "logsnr").tolist() == list(range(1, 201))
    g = timestep_grid(sched, 20, "logsnr")
    lam = 0.5 * torch.log(sched.alpha_bar / (1 - sched.alpha_bar))[g - 1]
    # below t = T the kept steps are about evenly spaced in lambda (integer rounding aside)
    d = -lam[:-1].diff()
    assert float(d.max() / d.min()) < 3 and int(g[0]) == 1 and int(g[-1]) == T
    with pytest.raises(ValueError, match="spacing"):
        timestep_grid(sched, 10, "quadratic")
    with pytest.raises(ValueError, match="1..200"):
        DPMSolver(sched, 201)


# ---------------------------------------------------------------------- identities
@pytest.mark.parametrize("spacing", ["time", "logsnr"])
def test_ddim_eta1_and_sde_order1_are_the_respaced_posterior_chain(sched, spacing):
    kw = dict(seed=3, dtype=torch.float64)
    ref = DDPMSolver(sched, 40, variance="posterior", spacing=spacing).sample(
        arbitrary_eps, (64, 2), **kw
    )
    ddim1 = DDIMSolver(sched, 40, eta=1.0, spacing=spacing).sample(arbitrary_eps, (64, 2), **kw)
    sde1 = DPMSolver(sched, 40, order=1, stochastic=True, spacing=spacing).sample(
        arbitrary_eps, (64, 2), **kw
    )
    torch.testing.assert_close(ddim1, ref, rtol=0, atol=1e-9)
    torch.testing.assert_close(sde1, ref, rtol=0, atol=1e-9)


def test_dpm_solver_order1_is_ddim(sched):
    kw = dict(seed=5, dtype=torch.float64)
    for n in (7, 40):
        a = DDIMSolver(sched, n).sample(arbitrary_eps, (32, 3), **kw)
        b = DPMSolver(sched, n, order=1).sample(arbitrary_eps, (32, 3), **kw)
        torch.testing.assert_close(b, a, rtol=0, atol=1e-10)
        c = DPMSolver(sched, n, order=2).sample(arbitrary_eps, (32, 3), **kw)
        assert float((c - a).abs().max()) > 1e-4  # the second-order correction does something


def test_deterministic_solvers_depend_on_x_T_only(sched):
    x_T = torch.randn(16, 2, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    g = lambda s: torch.Generator().manual_seed(s)  # noqa: E731
    for smp in (
        DDIMSolver(sched, 20),
        DDIMSolver(sched, 20, spacing="logsnr"),
        DPMSolver(sched, 20),
        DPMSolver(sched, 20, spacing="logsnr"),
    ):
        a = smp.sample(arbitrary_eps, (16, 2), generator=g(1), x_init=x_T, dtype=torch.float64)
        b = smp.sample(arbitrary_eps, (16, 2), generator=g(2), x_init=x_T, dtype=torch.float64)
        assert torch.equal(a, b), type(smp).__name__
    for smp in (
        DDPMSolver(sched, 20),
        DDIMSolver(sched, 20, eta=0.5),
        DPMSolver(sched, 20, stochastic=True),
    ):
        a = smp.sample(arbitrary_eps, (16, 2), generator=g(1), x_init=x_T, dtype=torch.float64)
        b = smp.sample(arbitrary_eps, (16, 2), generator=g(2), x_init=x_T, dtype=torch.float64)
        assert not torch.allclose(a, b), type(smp).__name__
        assert smp.stochastic


def test_x0_clip_is_applied_by_every_solver(sched):
    def wild(x, u):  # implies |x0_hat| >> 5 at every step
        return -50 * x - 3

    for smp in (
        DDPMSolver(sched),
        DDPMSolver(sched, 20, variance="posterior"),
        DDIMSolver(sched, 20),
        DDIMSolver(sched, 20, eta=0.5),
        DPMSolver(sched, 20),
        DPMSolver(sched, 20, stochastic=True),
    ):
        x = smp.sample(wild, (64, 2), seed=0, dtype=torch.float64)
        assert float(x.abs().max()) <= 5.0 + 1e-9, type(smp).__name__


# ---------------------------------------------------------------------- against truth
N = 20_000


@pytest.mark.parametrize(
    "name, make, sd_tol",
    [
        # tolerance = the solver's discretisation error on this toy (measured with 4e5
        # samples) + ~5 standard errors of the sample sd (0.5 % at N = 2e4)
        ("DDPM-200 (beta)", lambda s: DDPMSolver(s), 0.035),
        ("respaced DDPM-40 (beta)", lambda s: DDPMSolver(s, 40), 0.06),
        ("DDIM-200", lambda s: DDIMSolver(s, 200), 0.04),
        (
            "DPM-Solver++(2M)-20, log-SNR",
            lambda s: DPMSolver(s, 20, spacing="logsnr"),
            0.035,
        ),
        ("DPM-Solver++(2M)-40", lambda s: DPMSolver(s, 40), 0.035),
        ("SDE-DPM-Solver++(2M)-40", lambda s: DPMSolver(s, 40, stochastic=True), 0.05),
    ],
)
def test_solvers_match_the_gaussian_truth(sched, name, make, sd_tol):
    x = make(sched).sample(gaussian_eps(sched), (N, 2), seed=11, dtype=torch.float64)
    se_mean = SD / math.sqrt(N)
    assert bool(((x.mean(0) - MU).abs() < 5 * se_mean).all()), (name, x.mean(0))
    ratio = x.std(0) / SD
    assert bool(((ratio - 1).abs() < sd_tol).all()), (name, ratio)


def test_second_order_beats_ddim_at_20_steps_on_the_gaussian(sched):
    """DDIM (first order) shrinks the variance by O(1/steps); DPM-Solver++(2M) does not."""
    x_T = torch.randn(N, 2, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    eps = gaussian_eps(sched)
    kw = dict(x_init=x_T, dtype=torch.float64)
    err = {}
    for name, smp in (("ddim", DDIMSolver(sched, 20)), ("dpm", DPMSolver(sched, 20))):
        err[name] = (smp.sample(eps, (N, 2), **kw).std(0) / SD - 1).abs().max()
    ddim = DDIMSolver(sched, 20).sample(eps, (N, 2), **kw)
    assert bool((ddim.std(0) < SD).all())  # the first-order shrinkage, 7–11 % here
    assert float(err["dpm"]) < 0.5 * float(err["ddim"])


# ---------------------------------------------------------------------- wiring
def test_predictor_builds_every_solver():
    cfg = DiffusionConfig(channels=(8, 16, 16, 32), hidden_dim=16, cond_dim=32, svo_dim=8, steps=20)
    pr = Predictor(TemporalUNet(cfg), {}, cfg)
    assert isinstance(pr.solver("ddpm"), DDPMSolver) and pr.solver("ddpm").steps == 20
    assert pr.solver("ddpm", 5, "posterior", spacing="logsnr").variance == "posterior"
    assert pr.solver("ddim", 4, eta=0.5).eta == 0.5
    d = pr.solver("dpmpp2m", 4, spacing="logsnr")
    assert isinstance(d, DPMSolver) and not d.stochastic and d.spacing == "logsnr"
    assert pr.solver("dpmpp2m-sde", 4).stochastic
    assert set(SOLVERS) == {"ddpm", "ddim", "dpmpp2m", "dpmpp2m-sde"}
    with pytest.raises(ValueError, match="solver must be"):
        pr.solver("euler")


def test_predict_runs_every_solver_and_keeps_the_alpha_draws():
    from diffusion import fit_stats, make_toy_clips, predict, toy_posterior_draws

    clips, alpha = make_toy_clips(12, seed=1)
    draws = toy_posterior_draws(alpha, 20, seed=2)
    cfg = DiffusionConfig(channels=(8, 16, 16, 32), hidden_dim=16, cond_dim=32, svo_dim=8, steps=20)
    torch.manual_seed(0)
    pr = Predictor(TemporalUNet(cfg), fit_stats(clips), cfg)
    te, d = clips[:3], draws[:3]
    ref = predict(pr, te, d, k=3, solver="ddpm", steps=5, seed=4)
    for kind, kw in (
        ("ddim", {"eta": 0.5, "spacing": "logsnr"}),
        ("ddpm", {"variance": "posterior"}),
        ("dpmpp2m", {}),
        ("dpmpp2m-sde", {"spacing": "logsnr"}),
    ):
        p = predict(pr, te, d, k=3, solver=kind, steps=5, seed=4, **kw)
        assert p.samples.shape == (3, 3, 1, 25, 2) and bool(torch.isfinite(p.samples).all())
        assert torch.equal(p.alpha, ref.alpha)  # same seed: the same α draws for every solver
    a = predict(pr, te, d, k=3, solver="dpmpp2m", steps=5, seed=4)
    assert torch.equal(
        a.samples, predict(pr, te, d, k=3, solver="dpmpp2m", steps=5, seed=4).samples
    )


def test_cli_solver_flags_and_comparison_configs():
    import argparse

    from diffusion.cli import _sampler_kw, register
    from diffusion.experiment import FAST_SOLVERS, solver_configs, solver_label

    parser = argparse.ArgumentParser()
    register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(
        "predict sample --toy 3 --checkpoint c.pt --out o.npz --sampler dpmpp2m-sde "
        "--sample-steps 40 --spacing logsnr --eta 0.5 --ddpm-variance posterior".split()
    )
    assert args.sampler == "dpmpp2m-sde" and args.sample_steps == 40
    assert _sampler_kw(args) == {"eta": 0.5, "spacing": "logsnr", "variance": "posterior"}
    old = parser.parse_args("predict evaluate --suite d --sampler ddim --sample-steps 20".split())
    assert _sampler_kw(old) == {"eta": 0.0, "spacing": "time", "variance": "beta"}
    x = parser.parse_args("predict experiment --out d --sampler ddpm --eta 0.3".split())
    assert x.sampler == "ddpm" and x.eta == 0.3
    cfgs = solver_configs(200, FAST_SOLVERS, (5, 10))
    assert cfgs[0]["kind"] == "ddpm" and cfgs[0]["steps"] == 200
    assert [(c["kind"], c["steps"]) for c in cfgs[1:3]] == [("ddim", 40), ("ddim", 20)]
    labels = [solver_label(c) for c in cfgs]
    assert len(set(zip(labels, [c["steps"] for c in cfgs], strict=True))) == len(cfgs)
    assert "deterministic" in solver_label({"kind": "dpmpp2m"})
    assert "stochastic" in solver_label({"kind": "ddim", "eta": 0.5})
    assert "stochastic" in solver_label({"kind": "ddpm", "steps": 40})


def test_solver_comparison_table():
    from diffusion import fit_stats, make_toy_clips, toy_posterior_draws
    from diffusion.experiment import solver_comparison, solver_configs

    clips, alpha = make_toy_clips(6, seed=1)

    class Part:
        def __init__(self):
            self.clips, self.draws = clips, toy_posterior_draws(alpha, 20, seed=2)

        def __len__(self):
            return len(self.clips)

    cfg = DiffusionConfig(channels=(8, 16, 16, 32), hidden_dim=16, cond_dim=32, svo_dim=8, steps=20)
    torch.manual_seed(0)
    pr = Predictor(TemporalUNet(cfg), fit_stats(clips), cfg)
    sm = solver_comparison(pr, Part(), solver_configs(20, divisors=(5,)), k=3, n_boot=200)
    assert len(sm) == 6 and list(sm.steps) == [20, 4, 4, 4, 4, 4]
    assert sm["minADE vs DDPM"].iloc[0] == 1.0 and sm["ratio CI lo"].iloc[0] == 1.0
    assert bool((sm["ratio CI lo"] <= sm["minADE vs DDPM"] + 1e-12).all())
    assert bool((sm["ratio CI hi"] >= sm["minADE vs DDPM"] - 1e-12).all())
    assert bool((sm["trajectories/s"] > 0).all()) and {"ES", "cov90@5s"} <= set(sm.columns)


def test_the_sampler_names_are_deprecated_aliases_of_the_solver_names():
    import importlib

    import diffusion

    # diffusion.predict is also the function's name: the modules through importlib
    dp, ds, ex = (
        importlib.import_module(f"diffusion.{m}") for m in ("predict", "schedule", "experiment")
    )
    from diffusion import fit_stats, make_toy_clips, predict, toy_posterior_draws

    for mod, old, new in (
        (diffusion, "SAMPLERS", "SOLVERS"),
        (dp, "SAMPLERS", "SOLVERS"),
        (diffusion, "DDPMSampler", "DDPMSolver"),
        (diffusion, "DDIMSampler", "DDIMSolver"),
        (diffusion, "DPMSolverSampler", "DPMSolver"),
        (ds, "DDPMSampler", "DDPMSolver"),
        (ds, "DDIMSampler", "DDIMSolver"),
        (ds, "DPMSolverSampler", "DPMSolver"),
        (ex, "FAST_SAMPLERS", "FAST_SOLVERS"),
        (ex, "sampler_label", "solver_label"),
        (ex, "sampler_configs", "solver_configs"),
        (ex, "sampler_comparison", "solver_comparison"),
    ):
        with pytest.warns(DeprecationWarning, match=new):
            assert getattr(mod, old) is getattr(mod, new)
    with pytest.raises(AttributeError, match="no attribute"):
        diffusion.NoSuchSampler  # noqa: B018
    clips, alpha = make_toy_clips(4, seed=1)
    draws = toy_posterior_draws(alpha, 20, seed=2)
    cfg = DiffusionConfig(channels=(8, 16, 16, 32), hidden_dim=16, cond_dim=32, svo_dim=8, steps=20)
    torch.manual_seed(0)
    pr = Predictor(TemporalUNet(cfg), fit_stats(clips), cfg)
    with pytest.warns(DeprecationWarning, match="Predictor.solver"):
        assert isinstance(pr.sampler("dpmpp2m", 4), DPMSolver)
    new = predict(pr, clips, draws, k=2, solver="ddpm", steps=4, seed=3)
    with pytest.warns(DeprecationWarning, match="solver="):
        old = predict(pr, clips, draws, k=2, sampler="ddpm", steps=4, seed=3)
    assert torch.equal(old.samples, new.samples)
    other = predict(pr, clips, draws, k=2, steps=4, seed=3)  # the default: DDIM
    assert not torch.equal(other.samples, new.samples)
    with pytest.raises(TypeError, match="solver= only"):
        predict(pr, clips, draws, k=2, solver="ddpm", sampler="ddpm")
