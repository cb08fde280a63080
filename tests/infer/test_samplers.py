"""Every sampler against one known posterior (NumPyro's ``test_unnormalized_normal_x64`` pattern),
and the sampler objects' own contract (checks, names, manifest round trip, warm start)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from _windows import synthetic_windows

import svo_infer as svo
from svo_infer.infer.samplers import HMC, NUTS, SAMPLERS, Grid, PaperHMC, Sampler, as_sampler
from svo_infer.model.distributions import TruncatedNormal
from svo_infer.model.likelihood import ChebyshevLogLik, InterpolatedLikelihood

# Gaussian log-likelihoods N(α; m, s) per window: with the TN(0, π/4) prior on [−π/2, π] the
# posterior is the truncated normal with the precisions added — known in closed form.
M = torch.tensor([-0.5, 0.3, 1.0, 2.5], dtype=torch.float64)
S = torch.tensor([0.2, 0.5, 0.8, 0.3], dtype=torch.float64)
LOW, HIGH = -math.pi / 2, math.pi


def _gaussian_likelihood():
    nodes = ChebyshevLogLik.nodes(LOW, HIGH, 32)
    values = -0.5 * ((nodes[None, :] - M[:, None]) / S[:, None]) ** 2  # (N, 33), a quadratic: exact
    return InterpolatedLikelihood(ChebyshevLogLik.fit(values, LOW, HIGH))


def _exact_posterior():
    prior = svo.default_prior()
    prec = 1 / prior.scale**2 + 1 / S**2
    var = 1 / prec
    loc = var * (prior.loc / prior.scale**2 + M / S**2)
    tn = TruncatedNormal(loc, var.sqrt(), torch.full_like(M, LOW), torch.full_like(M, HIGH))
    return tn.mean.numpy(), tn.stddev.numpy()


@pytest.mark.parametrize("sampler", [
    Grid(),
    HMC(),
    HMC(mode_jumps=False),
    HMC(mass="welford", space="unconstrained", mode_jumps=False),
    PaperHMC(),
    pytest.param(NUTS(num_warmup=150, num_samples=200, num_chains=2), marks=pytest.mark.statistical),
], ids=lambda s: f"{s.name}-{getattr(s, 'mass', '')}-{getattr(s, 'mode_jumps', '')}-{getattr(s, 'space', '')}")
def test_sampler_matches_known_posterior(sampler):
    wins = synthetic_windows(len(M), seed=0)  # ids and meta only: the likelihood is given
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # NUTS trajectories are chaotic; keep reductions in one order
    try:
        post = svo.estimate(wins, likelihood=_gaussian_likelihood(), sampler=sampler, seed=2, progress=False,
                            warn=False)
    finally:
        torch.set_num_threads(threads)
    mean, sd = _exact_posterior()
    n = post.num_chains * post.num_draws
    assert post.draws.shape == (sampler.num_chains, sampler.num_samples, len(M))
    if sampler.mcmc:
        s = post.summary()
        z = (post.draws.mean((0, 1)) - mean) / s["mcse_mean"].to_numpy()
        print(f"{sampler.name}: z {np.round(z, 2)}, sd ratio {np.round(post.sd / sd, 3)}, "
              f"R-hat {np.round(s['r_hat'].to_numpy(), 3)}")
        assert np.abs(z).max() < 4.0
        ess = s["ess_bulk"].to_numpy()
        assert (np.abs(post.sd / sd - 1) < np.maximum(0.1, 4 / np.sqrt(2 * ess))).all()
        assert int(s["divergences"].sum()) == 0
    else:  # quadrature moments are exact; the draws are independent
        np.testing.assert_allclose(post.mean, mean, atol=1e-6)
        np.testing.assert_allclose(post.sd, sd, rtol=1e-5)
        assert np.abs(post.draws.mean((0, 1)) - mean).max() < 4 * sd.max() / math.sqrt(n)


def test_sampler_objects_check_their_options():
    with pytest.raises(ValueError, match="HMC: num_chains"):
        HMC(num_chains=0)
    with pytest.raises(ValueError, match="target_accept"):
        HMC(target_accept=1.5)
    with pytest.raises(ValueError, match="mass"):
        HMC(mass="diag")
    with pytest.raises(ValueError, match="mode_jumps needs space='bounded'"):
        HMC(space="unconstrained")
    with pytest.raises(ValueError, match="Grid: grid_size"):
        Grid(grid_size=2)
    with pytest.warns(DeprecationWarning, match="use Grid\\(grid_size"):
        assert Grid(size=64).grid_size == 64
    with pytest.raises(ValueError, match="NUTS: num_samples"):
        NUTS(num_samples=0)
    with pytest.raises(ValueError, match="sampler must be"):
        as_sampler("mala")
    assert isinstance(as_sampler("paper-hmc"), PaperHMC)
    assert isinstance(as_sampler(None), Grid)
    for name, cls in SAMPLERS.items():
        s = cls()
        assert s.name == name and isinstance(s, Sampler)
        back = Sampler.from_dict(s.to_dict())
        assert type(back) is cls and back.to_dict() == s.to_dict()


def test_paper_hmc_is_the_papers_sampler():
    """Fixed 10 leapfrog steps, dual averaging toward 0.65 from 1.0, no jumps, no cap, unit mass."""
    p = PaperHMC()
    assert (p.num_steps, p.step_size, p.target_accept, p.num_warmup, p.num_samples) == (10, 1.0, 0.65, 200, 200)
    assert (p.mass, p.mode_jumps, p.max_trajectory, p.jitter, p.space) == ("unit", False, None, 0.0, "unconstrained")
    wins = synthetic_windows(len(M), seed=0)
    post = svo.estimate(wins, likelihood=_gaussian_likelihood(), sampler=p, progress=False, warn=False)
    assert "mode_jumps" not in post.extra
    assert (post.sample_stats["n_steps"] == 10).all()
    # the default HMC caps the post-warm-up step at a quarter period; the paper's does not
    capped = svo.estimate(wins, likelihood=_gaussian_likelihood(), sampler=HMC(jitter=0.0), progress=False,
                          warn=False)
    cap = math.pi / 2 / 10
    assert (capped.sample_stats["step_size"] <= cap + 1e-12).all()
    assert post.method == "paper-hmc" and "paper-hmc" in post.attrs["sampler"]


def test_warm_start_carries_mean_and_step_size():
    wins = synthetic_windows(len(M), seed=0)
    post = svo.estimate(wins, likelihood=_gaussian_likelihood(), sampler=HMC(num_warmup=60, num_samples=40),
                        progress=False, warn=False)
    nxt = HMC(num_warmup=60, num_samples=40).warm_start(post)
    assert nxt.num_warmup == 50
    np.testing.assert_allclose(nxt.init.numpy(), post.mean)
    assert nxt.step_size == pytest.approx(float(np.median(post.sample_stats["step_size"][:, -1])))
    assert Grid().warm_start(post).to_dict() == Grid().to_dict()
