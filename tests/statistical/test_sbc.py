"""Simulation-based calibration and recovery of α on windows simulated from the model's Laplace Gaussian."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.stats
import torch
from _sbc import rank_uniformity
from _windows import laplace_windows, synthetic_windows

from svo_infer.infer.estimate import estimate
from svo_infer.infer.samplers import HMC, Grid
from svo_infer.model.likelihood import LikelihoodSpec
from svo_infer.model.priors import default_prior
from svo_infer.model.reward import RewardModel


def test_simulated_actions_round_trip():
    base = synthetic_windows(5, seed=0)
    w, u, u_star, A = laplace_windows(base, 0.7, seed=1, return_opt=True)
    torch.testing.assert_close(w.flat_actions(), u, rtol=0, atol=1e-10)
    assert w.residual.max() < 1e-10
    torch.testing.assert_close(w.states[:, 0], base.states[:, 0])
    assert torch.linalg.eigvalsh(A).min() > 0


def _sbc(method, R, laplace, reward, seed, L=99, **kw):
    base = synthetic_windows(R, seed=seed)
    prior = default_prior()
    g = torch.Generator().manual_seed(seed)
    alpha = prior.icdf(torch.rand(R, generator=g, dtype=torch.float64))
    w = laplace_windows(base, alpha, reward=reward, seed=seed + 1)
    if method == "grid":
        post = estimate(w, likelihood=LikelihoodSpec(reward=reward, laplace=laplace),
                        sampler=Grid(num_chains=1, num_samples=L), progress=False, seed=seed, warn=False)
        draws = post.draws.reshape(-1, R)
    else:
        post = estimate(w, likelihood=LikelihoodSpec(reward=reward, laplace=laplace), sampler=HMC(**kw),
                        progress=False, seed=seed, warn=False)
        draws = post.draws[:, ::8].reshape(-1, R)  # thin 4 x 200 -> 100 nearly independent draws
    return rank_uniformity(draws, alpha)


@pytest.mark.slow
@pytest.mark.parametrize("laplace", ["demo", "optimum"])
def test_sbc_grid(laplace, runslow, informative_reward):
    R = 1000 if runslow else 200
    if laplace == "optimum":
        R = R // 2
    for name, reward in (("default", RewardModel()), ("informative", informative_reward)):
        p, counts = _sbc("grid", R, laplace, reward, seed=3)
        print(f"SBC grid laplace={laplace} reward={name} R={R}: chi2 p={p:.3f}, counts={counts.tolist()}")
        assert p > 0.01


@pytest.mark.slow
def test_sbc_hmc(runslow):
    R = 400 if runslow else 120
    p, counts = _sbc("hmc", R, "demo", RewardModel(), seed=5)
    print(f"SBC hmc R={R}: chi2 p={p:.3f}, counts={counts.tolist()}")
    assert p > 0.01


@pytest.mark.slow
def test_recovery(runslow, informative_reward):
    n = 40 if runslow else 20
    base = synthetic_windows(n, seed=11)
    truths = [-math.pi / 4, 0.0, math.pi / 4, math.pi / 2, 3 * math.pi / 4]
    for name, reward in (("informative", informative_reward), ("default", RewardModel())):
        t_all, m_all, cov = [], [], []
        for k, a in enumerate(truths):
            w = laplace_windows(base, a, reward=reward, seed=100 + k)
            spec = LikelihoodSpec(reward=reward, scoring="window", rationality=None, nuisance=None)  # the windows' own model
            post = estimate(w, likelihood=spec, sampler="grid", progress=False, seed=k, warn=False)
            h = post.hdi(0.9)
            t_all += [a] * n
            m_all += list(post.mean)
            cov += list((h[:, 0] <= a) & (a <= h[:, 1]))
            print(f"recovery {name} α={a:+.3f}: mean of posterior means {np.mean(post.mean):+.3f}, "
                  f"90% HDI coverage {np.mean(cov[-n:]):.2f}")
        rho = scipy.stats.spearmanr(t_all, m_all)[0]
        print(f"recovery {name}: coverage {np.mean(cov):.3f}, Spearman {rho:.3f}")
        if name == "informative":
            assert np.mean(cov) >= 0.8
            assert rho >= 0.8
