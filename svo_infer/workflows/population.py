r"""A hierarchical (population) SVO model of a site, fitted by Pyro NUTS.

.. math::

    μ_{pop} \sim \mathcal N(0, 1),\qquad σ_{pop} \sim \mathrm{HalfNormal}(0.5),\qquad
    α_n \mid μ_{pop}, σ_{pop} \sim \mathcal{TN}(μ_{pop}, σ_{pop}; \mathrm{low}, \mathrm{high}),
    \qquad u_n \mid α_n \sim P(u_n \mid α_n)

* ``μ_pop`` [rad] is the location of the parent normal of the site's SVO distribution; its
  hyper-prior ``N(0, 1)`` is centred on individualistic driving and puts ±2 sd at ±115°, i.e.
  it covers the whole default support [−π/2, π] weakly (μ may lie outside the support: the TN
  is then a tail; sampling μ on the real line avoids a second boundary for NUTS).
* ``σ_pop`` [rad] is the spread between drivers; ``HalfNormal(0.5)`` keeps most mass below
  ≈ 1 rad (57°) — a population wider than that is nearly flat on the support, which the data
  then have to show.
* The likelihood of window n is the library's Laplace likelihood, through its Chebyshev
  interpolant (``LikelihoodSpec(...).build(...).interpolant()``, evaluated by the autograd-friendly basis
  expansion ``interp(alpha, with_grad=False)``).
* Centred parametrisation (``α_n`` sampled directly): every window's likelihood informs its own
  α, which is the regime where the centred form mixes well; a test checks R-hat and
  divergences on a simulated site.

NUTS chains run one after another in this process (no multiprocessing). Per-driver estimates
(``alpha[window]``) borrow strength: they shrink toward the population distribution.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd
import pyro
import pyro.distributions as dist
import torch
from pyro.infer import MCMC, NUTS

from svo_infer.model.distributions import TruncatedNormal
from svo_infer.model.reward import RewardModel

if TYPE_CHECKING:  # pragma: no cover
    import arviz as az

__all__ = ["fit_population", "population_model", "PopulationFit"]


def population_model(loglik, n: int, low: float, high: float, mu_loc: float = 0.0, mu_scale: float = 1.0,
                     sigma_scale: float = 0.5):
    """Pyro model: hyper-priors, ``alpha[n] ~ TN(mu_pop, sigma_pop, low, high)`` in a plate,
    ``pyro.factor`` with ``loglik(alpha)`` ((n,) → (n,))."""
    f64 = torch.float64
    mu = pyro.sample("mu_pop", dist.Normal(torch.tensor(mu_loc, dtype=f64), torch.tensor(mu_scale, dtype=f64)))
    sigma = pyro.sample("sigma_pop", dist.HalfNormal(torch.tensor(sigma_scale, dtype=f64)))
    lo = torch.tensor(low, dtype=f64).expand(n)
    hi = torch.tensor(high, dtype=f64).expand(n)
    # Pyro's step-size search can try extreme points (σ = exp(z) = inf); clamping only there
    # keeps the density finite (it is then vanishingly small and the proposal is rejected).
    mu_c = mu.clamp(-1e3, 1e3)
    sigma_c = sigma.clamp(1e-6, 1e3)
    with pyro.plate("window", n):
        alpha = pyro.sample("alpha", TruncatedNormal(mu_c.expand(n), sigma_c.expand(n), lo, hi))
        pyro.factor("irl_loglik", loglik(alpha))
    return alpha


@dataclass
class PopulationFit:
    """``idata`` (ArviZ: posterior ``mu_pop``, ``sigma_pop``, ``alpha[window]``; sample_stats
    ``diverging``), ``summary`` (``az.summary`` of every variable, 90 % HDI) and ``windows``
    (one row per window: id, vehicle, posterior mean/sd/90 % HDI of α). Unpacks as
    ``idata, summary = fit_population(...)``."""

    idata: az.InferenceData
    summary: pd.DataFrame
    windows: pd.DataFrame

    def __iter__(self):
        return iter((self.idata, self.summary))


def fit_population(windows, *, reward: RewardModel | None = None, likelihood=None, sampler=None,
                   low: float = -math.pi / 2, high: float = math.pi, mu_scale: float = 1.0,
                   sigma_scale: float = 0.5, seed: int = 0, progress: bool = True,
                   jit: bool = True) -> PopulationFit:
    """Fit the population model to N windows (one per driver, or several) with Pyro NUTS.

    Parameters
    ----------
    windows : Windows of one site.
    reward, likelihood : the likelihood (:class:`~svo_infer.model.likelihood.LikelihoodSpec`; e.g. the
        ``FitResult.likelihood`` of :func:`svo_infer.workflows.reward_learning.fit_reward`, with its attention and
        scored actions).
    sampler : :class:`~svo_infer.infer.samplers.NUTS` settings (default ``NUTS(num_warmup=300,
        num_samples=300, num_chains=2, target_accept=0.8)``); chains run sequentially.
    low, high : support of α [rad] (default [−π/2, π]).
    mu_scale, sigma_scale : hyper-prior scales (``N(0, mu_scale)``, ``HalfNormal(sigma_scale)``).
    seed, progress : seeds Pyro per chain; Pyro's progress bar.
    jit : compile the potential with TorchScript tracing (Pyro's ``jit_compile``; ~2-4× faster).
    """
    import arviz as az

    from svo_infer.infer.samplers import NUTS as NUTSConfig
    from svo_infer.infer.samplers import as_sampler
    from svo_infer.model.likelihood import as_spec

    cfg = as_sampler(sampler if sampler is not None else NUTSConfig(num_warmup=300, num_samples=300, num_chains=2),
                     "fit_population")
    if not isinstance(cfg, NUTSConfig):
        raise ValueError(f"fit_population: the population model is sampled with NUTS; found sampler {cfg.name!r}")
    n = len(windows)
    if n == 0:
        raise ValueError("fit_population: no windows given")
    lik = as_spec(likelihood, reward, "fit_population").build(windows, low, high)
    interp = lik.interpolant()

    def loglik(alpha):
        return interp(alpha, with_grad=False)

    num_warmup, num_samples, num_chains, target_accept = (cfg.num_warmup, cfg.num_samples, cfg.num_chains,
                                                          cfg.target_accept)
    C, S = int(num_chains), int(num_samples)
    mu = np.empty((C, S))
    sigma = np.empty((C, S))
    alpha = np.empty((C, S, n))
    diverging = np.zeros((C, S), dtype=bool)
    for c in range(C):
        pyro.set_rng_seed(int(seed) * 7919 + 104729 * c)
        kernel = NUTS(population_model, target_accept_prob=target_accept, jit_compile=jit,
                      ignore_jit_warnings=True)
        mcmc = MCMC(kernel, num_samples=S, warmup_steps=int(num_warmup), num_chains=1,
                    disable_progbar=not progress)
        mcmc.run(loglik, n, float(low), float(high), 0.0, float(mu_scale), float(sigma_scale))
        smp = mcmc.get_samples()
        mu[c] = smp["mu_pop"].numpy()
        sigma[c] = smp["sigma_pop"].numpy()
        alpha[c] = smp["alpha"].numpy()
        for j in mcmc.diagnostics().get("divergences", {}).get("chain 0", []):
            diverging[c, int(j)] = True
    ids = windows.ids()
    idata = az.from_dict(
        posterior={"mu_pop": mu, "sigma_pop": sigma, "alpha": alpha},
        sample_stats={"diverging": diverging},
        coords={"window": ids},
        dims={"alpha": ["window"]},
        attrs={"model": "svo_infer.workflows.population", "low": float(low), "high": float(high),
               "mu_prior": f"Normal(0, {mu_scale})", "sigma_prior": f"HalfNormal({sigma_scale})"},
    )
    summary = az.summary(idata, hdi_prob=0.9)
    flat = alpha.reshape(C * S, n)
    hdi = az.hdi(alpha, hdi_prob=0.9) if C * S > 2 else np.stack([flat.min(0), flat.max(0)], -1)
    per = pd.DataFrame({
        "window": ids, "recording": windows.recording, "vehicle_id": windows.vehicle_id,
        "mean": flat.mean(0), "sd": flat.std(0), "hdi_low": np.asarray(hdi)[:, 0], "hdi_high": np.asarray(hdi)[:, 1],
    })
    return PopulationFit(idata=idata, summary=summary, windows=per)
