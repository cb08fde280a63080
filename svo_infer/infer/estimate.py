"""``estimate``: the SVO posterior of many windows, one plate, with any :mod:`~svo_infer.infer.samplers`."""

from __future__ import annotations

import json
import logging
import warnings

import numpy as np
import pyro
import torch

from svo_infer.infer.checks import window_checks
from svo_infer.infer.grid import information
from svo_infer.infer.posterior import Posterior
from svo_infer.infer.samplers import Sampler, as_sampler
from svo_infer.model.distributions import TruncatedNormal
from svo_infer.model.likelihood import (
    INTERP_TOL,
    MAX_DEGREE,
    LikelihoodSpec,
    WindowLikelihood,
    as_spec,
)
from svo_infer.model.priors import as_prior, default_prior
from svo_infer.model.reward import RewardModel

__all__ = ["estimate", "default_prior", "IdentifiabilityWarning", "build_likelihood"]

logger = logging.getLogger(__name__)

IDENTIFIABLE_RANGE = 1e-6  # [nats] a log-likelihood varying less than this over α is flat
WEAK_DATA_KL = 0.1  # [nats] windows whose data term adds less information than this are flagged


class IdentifiabilityWarning(UserWarning):
    """α is not identified on some windows: the likelihood is constant in α, or the scored
    actions add less than ``WEAK_DATA_KL`` nats to what the Laplace normaliser alone says."""


def _check_windows(windows):
    bad = ~torch.isfinite(windows.states).all(-1).all(-1)
    bad |= ~torch.isfinite(windows.actions).all(-1).all(-1)
    bad |= ~torch.isfinite(windows.desired_speed)
    if bad.any():
        ids = windows.ids()
        names = ", ".join(ids[i] for i in torch.nonzero(bad)[:, 0][:8].tolist())
        raise ValueError(f"{int(bad.sum())} window(s) have NaN or infinite states/actions: {names}")


def build_likelihood(windows, likelihood=None, reward: RewardModel | None = None, low: float | None = None,
                     high: float | None = None, where: str = "estimate") -> WindowLikelihood:
    """The :class:`~svo_infer.model.likelihood.WindowLikelihood` an entry point works with.

    ``likelihood``: None or a :class:`LikelihoodSpec` (built on [low, high]), or an already
    built likelihood of exactly these windows whose support covers [low, high].
    """
    if isinstance(likelihood, WindowLikelihood):
        if reward is not None:
            raise ValueError(f"{where}: reward= cannot be combined with a prebuilt likelihood")
        if len(likelihood) != len(windows):
            raise ValueError(f"{where}: likelihood holds {len(likelihood)} windows, given {len(windows)}")
        if low is not None and (likelihood.low > low + 1e-12 or likelihood.high < high - 1e-12):
            raise ValueError(f"{where}: likelihood support [{likelihood.low}, {likelihood.high}] does not cover "
                             f"the prior support [{low}, {high}]")
        return likelihood
    spec = as_spec(likelihood, reward, where)
    return spec.build(windows, low, high)


def _warn_likelihood(lik: WindowLikelihood, labels, stacklevel=3):
    interp = lik.interpolant()
    flat = interp.coeffs[:, 1:].abs().sum(-1) < IDENTIFIABLE_RANGE
    if flat.any():
        names = ", ".join(labels[i] for i in torch.nonzero(flat)[:, 0][:8].tolist())
        warnings.warn(f"{int(flat.sum())} window(s) have a likelihood constant in α (features "
                      f"constant on the window; α is unidentifiable, posterior = prior): {names}",
                      IdentifiabilityWarning, stacklevel=stacklevel)
    rough = interp.error > INTERP_TOL
    if rough.any():
        names = ", ".join(labels[i] for i in torch.nonzero(rough)[:, 0][:8].tolist())
        warnings.warn(f"{int(rough.sum())} window(s) have an estimated interpolation error above {INTERP_TOL} nats "
                      f"after refinement up to degree {MAX_DEGREE} (max {float(interp.error.max()):.3g}): {names}",
                      stacklevel=stacklevel)
    diag = lik.diagnostics()
    restricted = set(diag.get("restricted", []))
    if restricted:
        rep = lik.support_report()
        names = ", ".join(f"{labels[i]} ({100 * rep['support_excluded'][i]:.0f} %)" for i in sorted(restricted)[:8])
        warnings.warn(f"{len(restricted)} window(s) have α where −H(α) is not positive definite: the MaxEnt law does "
                      f"not exist there, so their likelihood is 0 and the support is restricted (share of the support "
                      f"excluded; columns support_excluded, support_low, support_high): {names}", stacklevel=stacklevel)
    reg = [i for i in diag["regularised"] if i not in restricted]
    if reg:
        names = ", ".join(labels[i] for i in reg[:8])
        warnings.warn(f"{len(reg)} window(s) had −H(α) not positive definite somewhere "
                      f"on the support and were regularised (eigenvalue floor): {names}", stacklevel=stacklevel)


def estimate(windows, *, prior=None, reward: RewardModel | None = None,
             likelihood: LikelihoodSpec | WindowLikelihood | None = None,
             sampler: Sampler | str = "grid", seed: int = 0, progress: bool = True, temper=1.0,
             warn: bool = True) -> Posterior:
    """Posterior of the SVO angle α for each of N windows (one plate, one batched run).

    Parameters
    ----------
    windows : Windows
        N windows (see :func:`svo_infer.data.windows`).
    prior : TruncatedNormal, optional
        Scalar or batch (N,) prior on α [rad]; default :func:`~svo_infer.model.priors.default_prior`.
    reward : RewardModel, optional
        Shorthand for ``likelihood=LikelihoodSpec(reward=reward)``.
    likelihood : LikelihoodSpec or WindowLikelihood, optional
        What the likelihood is (reward, Laplace expansion, scored actions, degree, attention),
        or a prebuilt likelihood of these windows (reused by sequential updates).
    sampler : Sampler or str
        :class:`~svo_infer.infer.samplers.Grid` (default: the exact posterior by quadrature),
        :class:`~svo_infer.infer.samplers.HMC`, :class:`~svo_infer.infer.samplers.PaperHMC`,
        :class:`~svo_infer.infer.samplers.NUTS`, or their names.
    seed : int
        Seeds torch and Pyro; equal seeds give equal draws.
    progress : bool
        Show a progress bar (tqdm / Pyro's).
    temper : float or (N,) tensor
        Power λ ∈ (0, 1] on the likelihood (1 = plain Bayes).
    warn : bool
        Warn about unidentifiable or regularised windows and failed MCMC diagnostics.

    Returns
    -------
    Posterior
        ``.mean, .sd, .hdi(p), .draws (chains, draws, N), .idata, .summary()``.

    Examples
    --------
    >>> post = estimate(windows)                                  # doctest: +SKIP
    >>> post = estimate(windows, sampler=HMC(num_chains=2), seed=1)  # doctest: +SKIP
    >>> post.summary()[["vehicle_id", "mean", "sd"]]              # doctest: +SKIP
    """
    sampler = as_sampler(sampler, "estimate")
    N = len(windows)
    if N == 0:
        raise ValueError("estimate: no windows given")
    _check_windows(windows)
    prior = as_prior(prior, N, where="estimate")
    low, high = float(prior.low.min()), float(prior.high.max())
    lik = build_likelihood(windows, likelihood, reward, low, high)
    labels = windows.ids()
    if warn:
        _warn_likelihood(lik, labels)
    pyro.set_rng_seed(int(seed))
    S = int(sampler.num_samples)
    shared = all(bool((v == v[0]).all()) for v in (prior.loc, prior.scale, prior.low, prior.high))
    if shared:  # one set of prior draws serves every window with the same prior
        first = TruncatedNormal(prior.loc[0], prior.scale[0], prior.low[0], prior.high[0])
        prior_draws = first.sample((S,))[:, None].expand(S, N)[None].numpy()
    else:
        prior_draws = prior.sample((S,))[None].numpy()
    out = sampler.run(lik, prior, seed=seed, progress=progress, temper=temper)
    info = information(lik, prior)
    if warn:
        weak = info["kl_data"] < WEAK_DATA_KL
        if weak.any():
            names = ", ".join(labels[i] for i in np.flatnonzero(weak)[:8])
            warnings.warn(f"α weakly identified on {int(weak.sum())} of {N} window(s): their actions add less than "
                          f"{WEAK_DATA_KL} nats to what the Laplace normaliser alone says (KL columns kl_data, "
                          f"kl_normaliser, kl_prior of the summary): {names}", IdentifiabilityWarning, stacklevel=2)
    extra = {"regularised": lik.regularised.numpy(), "interp_error": lik.interpolant().error.numpy(),
             **info, **out.extra}
    # posterior predictive PIT of the recorded actions and the sign check (svo_infer.infer.checks)
    extra.update(window_checks(lik, out.draws.reshape(-1, N), out.variables.get("beta")))
    if hasattr(lik, "support_report"):  # where the MaxEnt law exists (indefinite="restrict")
        extra.update(lik.support_report())
    if getattr(lik, "censor_reasons", None):  # constrained first actions left out of the likelihood
        extra.update({k: v.numpy() for k, v in lik.censor_reasons.items()})
    pparams = {"loc": prior.loc.numpy(), "scale": prior.scale.numpy(), "low": prior.low.numpy(),
               "high": prior.high.numpy()}
    attrs = {"laplace": lik.laplace, "degree": lik.degree, "seed": seed,
             "sampler": json.dumps(sampler.to_dict(), default=float)}
    post = Posterior(out.draws, windows.meta, out.sample_stats, prior_draws, pparams, sampler.name,
                     out.exact_moments, extra, attrs, grid=out.grid, variables=out.variables)
    if warn and sampler.mcmc:  # grid draws are independent: no MCMC diagnostics to flag
        post.warn_if_problems(labels)
    logger.debug("estimate: %d windows with %s", N, sampler.name)
    return post
