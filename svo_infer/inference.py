"""``estimate``: the SVO posterior of many windows by batched HMC, Pyro NUTS or exact quadrature."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pyro
import torch
from pyro.infer import MCMC, NUTS
from tqdm.auto import tqdm

from .distributions import TruncatedNormal
from .hmc import BatchedHMC, IndependenceProposal
from .likelihood import LaplaceLikelihood
from .model import BoundedSVOPotential, SVOPotential, prior_for, svo_model
from .posterior import Posterior
from .reward import RewardModel

__all__ = ["estimate", "default_prior", "grid_posterior", "METHODS", "IdentifiabilityWarning"]

METHODS = ("hmc", "nuts", "grid")
IDENTIFIABLE_RANGE = 1e-6  # [nats] a log-likelihood varying less than this over α is flat


class IdentifiabilityWarning(UserWarning):
    """The likelihood is (numerically) constant in α on some windows."""


def default_prior() -> TruncatedNormal:
    """TN(μ=0, σ=π/4) on [−π/2, π] (DESIGN.md): leaves out only the masochistic quadrant."""
    f64 = torch.float64
    return TruncatedNormal(torch.tensor(0.0, dtype=f64), torch.tensor(math.pi / 4, dtype=f64),
                           torch.tensor(-math.pi / 2, dtype=f64), torch.tensor(math.pi, dtype=f64))


def _check_windows(windows):
    bad = ~torch.isfinite(windows.states).all(-1).all(-1)
    bad |= ~torch.isfinite(windows.actions).all(-1).all(-1)
    bad |= ~torch.isfinite(windows.desired_speed)
    if bad.any():
        ids = windows.ids()
        names = ", ".join(ids[i] for i in torch.nonzero(bad)[:, 0][:8].tolist())
        raise ValueError(f"{int(bad.sum())} window(s) have NaN or infinite states/actions: {names}")


def _check_prior(prior: TruncatedNormal, n: int) -> TruncatedNormal:
    if not isinstance(prior, TruncatedNormal):
        raise TypeError(f"prior must be a svo_infer.TruncatedNormal, found {type(prior).__name__}")
    p = prior_for(prior, n)
    width = p.high - p.low
    if (width <= 0).any():
        raise ValueError(f"prior support must have low < high, found low={p.low.min():.4g}, high={p.high.max():.4g}")
    if (width > 2 * math.pi + 1e-9).any():
        raise ValueError(f"prior support longer than 2π: [{p.low.min():.4g}, {p.high.max():.4g}] "
                         f"(α is an angle; any interval of length ≤ 2π is allowed)")
    return p


def grid_posterior(loglik, prior: TruncatedNormal, grid_size: int = 512, temper=1.0):
    """Exact 1-D posterior by quadrature on an adaptive grid.

    Stage 1 evaluates the log posterior on ``grid_size / 2`` points over each window's support;
    stage 2 re-grids ``grid_size`` points over the region within 40 nats of the maximum (one
    stage-1 cell of margin on each side).

    Returns
    -------
    grid : (N, G) α points [rad]; density : (N, G) normalised density; mean, sd : (N,)
    """
    low, high = prior.low[:, None], prior.high[:, None]
    G = int(grid_size)
    t = torch.linspace(0.0, 1.0, G, dtype=torch.float64)
    t1 = torch.linspace(0.0, 1.0, G, dtype=torch.float64)

    # log prior = const − ½((α − μ)/σ)² on the support (the constant matters only per window)
    mid = 0.5 * (prior.low + prior.high)
    lp_const = (prior.log_prob(mid) + 0.5 * ((mid - prior.loc) / prior.scale) ** 2)[:, None]
    loc, scale = prior.loc[:, None], prior.scale[:, None]

    def logpost(a):
        ll = loglik(a.T, with_grad=False).T
        return temper * ll + lp_const - 0.5 * ((a - loc) / scale) ** 2

    a1 = low + (high - low) * t1
    G1 = a1.shape[1]
    lp1 = logpost(a1)
    keep = lp1 > lp1.max(-1, keepdim=True).values - 40.0
    idx = torch.arange(G1)
    first = torch.where(keep, idx, G1).min(-1).values
    last = torch.where(keep, idx, -1).max(-1).values
    lo = a1.gather(1, (first - 1).clamp(min=0)[:, None])
    hi = a1.gather(1, (last + 1).clamp(max=G1 - 1)[:, None])
    a2 = lo + (hi - lo) * t
    lp2 = logpost(a2)
    w = torch.exp(lp2 - lp2.max(-1, keepdim=True).values)
    dx = (hi - lo) / (G - 1)
    trap = torch.ones(G, dtype=torch.float64)
    trap[0] = trap[-1] = 0.5
    Z = (w * trap).sum(-1, keepdim=True) * dx
    dens = w / Z
    mean = (dens * a2 * trap).sum(-1) * dx[:, 0]
    var = (dens * (a2 - mean[:, None]) ** 2 * trap).sum(-1) * dx[:, 0]
    return a2, dens, mean, var.clamp(min=0).sqrt()


def _grid_draws(grid, dens, n_draws, generator):
    """Inverse-CDF draws (N, n_draws) from a piecewise-linear density on a grid."""
    dx = grid[:, 1:] - grid[:, :-1]
    cell = 0.5 * (dens[:, 1:] + dens[:, :-1]) * dx
    cdf = torch.cat([torch.zeros_like(cell[:, :1]), torch.cumsum(cell, -1)], -1)
    cdf = cdf / cdf[:, -1:]
    u = torch.rand(grid.shape[0], n_draws, dtype=torch.float64, generator=generator)
    j = torch.searchsorted(cdf.contiguous(), u).clamp(1, grid.shape[1] - 1)
    c0, c1 = cdf.gather(1, j - 1), cdf.gather(1, j)
    g0, g1 = grid.gather(1, j - 1), grid.gather(1, j)
    frac = ((u - c0) / (c1 - c0).clamp(min=1e-300)).clamp(0, 1)
    return g0 + frac * (g1 - g0)


def estimate(windows, prior: TruncatedNormal | None = None, reward: RewardModel | None = None,
             method: str = "hmc", laplace: str = "demo", num_warmup: int = 200,
             num_samples: int = 200, num_chains: int = 4, num_steps: int = 10,
             step_size: float = 1.0, target_accept: float = 0.65, seed: int = 0,
             progress: bool = True, degree: int = 32, grid_size: int = 512,
             likelihood: LaplaceLikelihood | None = None, temper=1.0, step_weights=None,
             nuts_plate: bool = False, init=None, mass: str = "quadrature", space: str = "bounded",
             mode_jumps: bool = True, actions: str = "both",
             warn: bool = True) -> Posterior:
    """Posterior of the SVO angle α for each of N windows.

    Parameters
    ----------
    windows : Windows
        N windows (see :func:`svo_infer.data.windows`).
    prior : TruncatedNormal, optional
        Scalar or batch (N,) prior on α [rad]; default :func:`default_prior`.
    reward : RewardModel, optional
        Reward weights; default weights if omitted.
    method : {"hmc", "nuts", "grid"}
        ``hmc``: the paper's HMC (``num_steps`` leapfrog steps, step size adapted from
        ``step_size`` toward ``target_accept``), all windows and chains in lockstep, each with
        its own adaptation. ``nuts``: Pyro's NUTS, one run per window (or one plate with
        ``nuts_plate=True``), chains one after another in this process. ``grid``: exact
        quadrature; draws by inverse CDF.
    laplace : {"demo", "optimum"}
        Where the partition function is Laplace-expanded (see :mod:`svo_infer.likelihood`).
    actions : {"both", "longitudinal", "lateral"}
        Score all actions, or one axis conditionally on the other (see
        :class:`~svo_infer.likelihood.LaplaceLikelihood`).
    num_warmup, num_samples, num_chains : int
        Paper defaults 200, 200; 4 chains.
    seed : int
        Seeds torch and Pyro; equal seeds give equal draws.
    progress : bool
        Show a progress bar (tqdm / Pyro's).
    degree : int
        Chebyshev degree of the log-likelihood interpolant.
    grid_size : int
        Points per stage of the grid method.
    likelihood : LaplaceLikelihood, optional
        Precomputed likelihood (reused by sequential updates).
    temper : float or (N,) tensor
        Power λ ∈ (0, 1] on the likelihood (1 = plain Bayes).
    init : (N,) tensor, optional
        Initial α per window for the chains (jittered); default: HMC uniform over 2–98 % of
        the support, NUTS Pyro's uniform in unconstrained (−2, 2).
    space : {"bounded", "unconstrained"}
        HMC on α itself with reflection at the support's bounds (default), or on Pyro's
        unconstrained z = logit((α − low)/(high − low)) with its log-Jacobian (whose
        exponential tails near a bound mix slowly with a fixed trajectory length).
    mode_jumps : bool
        After each HMC transition, an independence Metropolis–Hastings step proposes from the
        quadrature approximation of the posterior (mixed 5 % with a uniform on the support),
        accepted with the exact MH ratio: chains then move between separated modes (SVO
        posteriors are often bimodal — α and π − α weigh R_g alike, α and −α weigh R_i alike),
        which a 10-step HMC trajectory cannot cross. ``False`` runs the paper's HMC alone.
    mass : {"quadrature", "welford"}
        HMC's diagonal mass: the posterior variance of the unconstrained parameter computed by
        quadrature of the (1-D) posterior (default; nearly independent draws with a quarter-
        period trajectory), or Stan-style Welford adaptation over warm-up windows.

    Returns
    -------
    Posterior
        ``.mean, .sd, .hdi(p), .draws (chains, draws, N), .idata, .summary()``.

    Examples
    --------
    >>> post = estimate(windows, method="grid")          # doctest: +SKIP
    >>> post.summary()[["vehicle_id", "mean", "sd"]]     # doctest: +SKIP
    """
    if space not in ("bounded", "unconstrained"):
        raise ValueError(f"space must be 'bounded' or 'unconstrained', found {space!r}")
    if mass not in ("quadrature", "welford"):
        raise ValueError(f"mass must be 'quadrature' or 'welford', found {mass!r}")
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, found {method!r}")
    if int(num_chains) < 1:
        raise ValueError(f"num_chains must be ≥ 1, found {num_chains}")
    if int(num_samples) < 1:
        raise ValueError(f"num_samples must be ≥ 1, found {num_samples}")
    if int(num_warmup) < 0:
        raise ValueError(f"num_warmup must be ≥ 0, found {num_warmup}")
    N = len(windows)
    if N == 0:
        raise ValueError("estimate: no windows given")
    _check_windows(windows)
    prior = _check_prior(prior if prior is not None else default_prior(), N)
    low, high = float(prior.low.min()), float(prior.high.max())
    if likelihood is None:
        likelihood = LaplaceLikelihood(windows, reward, laplace=laplace, low=low, high=high,
                                       degree=degree, step_weights=step_weights, actions=actions)
    elif likelihood.low > low + 1e-12 or likelihood.high < high - 1e-12:
        raise ValueError(f"likelihood support [{likelihood.low}, {likelihood.high}] does not cover "
                         f"the prior support [{low}, {high}]")
    interp = likelihood.interpolant()
    labels = windows.ids()
    flat = (interp.coeffs[:, 1:].abs().sum(-1) < IDENTIFIABLE_RANGE)
    if warn and flat.any():
        names = ", ".join(labels[i] for i in torch.nonzero(flat)[:, 0][:8].tolist())
        warnings.warn(f"{int(flat.sum())} window(s) have a likelihood constant in α (features "
                      f"constant on the window; α is unidentifiable, posterior = prior): {names}",
                      IdentifiabilityWarning, stacklevel=2)
    diag = likelihood.diagnostics()
    if warn and diag["n_regularised"]:
        names = ", ".join(labels[i] for i in diag["regularised"][:8])
        warnings.warn(f"{diag['n_regularised']} window(s) had −H(α) not positive definite somewhere "
                      f"on the support and were regularised (eigenvalue floor): {names}", stacklevel=2)
    gen = torch.Generator().manual_seed(int(seed))
    pyro.set_rng_seed(int(seed))
    C, S = int(num_chains), int(num_samples)
    shared = all(bool((v == v[0]).all()) for v in (prior.loc, prior.scale, prior.low, prior.high))
    if shared:  # one set of prior draws serves every window with the same prior
        first = TruncatedNormal(prior.loc[0], prior.scale[0], prior.low[0], prior.high[0])
        prior_draws = first.sample((S,))[:, None].expand(S, N)[None].numpy()
    else:
        prior_draws = prior.sample((S,))[None].numpy()
    extra = {"regularised": likelihood.regularised.numpy(), "interp_error": interp.error.numpy()}
    meta = windows.meta
    pparams = {"loc": prior.loc.numpy(), "scale": prior.scale.numpy(), "low": prior.low.numpy(),
               "high": prior.high.numpy()}
    attrs = {"laplace": likelihood.laplace, "degree": likelihood.degree, "seed": seed}

    if method == "grid":
        grid, dens, mean, sd = grid_posterior(interp, prior, grid_size, temper)
        draws = _grid_draws(grid, dens, C * S, gen).T.reshape(C, S, N)
        post = Posterior(draws.numpy(), meta, {}, prior_draws, pparams, "grid", (mean.numpy(), sd.numpy()),
                         extra, attrs, grid=(grid.numpy(), dens.numpy()))
    elif method == "hmc":
        transform = SVOPotential(interp, prior, temper)
        if init is None:  # overdispersed: uniform over 2 %–98 % of the support
            z0 = transform.unconstrain(prior.low + (prior.high - prior.low)
                                       * (0.02 + 0.96 * torch.rand(C, N, dtype=torch.float64, generator=gen)))
        else:
            z0 = transform.unconstrain(torch.as_tensor(init, dtype=torch.float64).expand(C, N))
            z0 = z0 + 0.1 * torch.randn(C, N, dtype=torch.float64, generator=gen)
        if space == "bounded":
            potential = BoundedSVOPotential(interp, prior, temper)
            z0 = transform.alpha(z0)
            sampler = BatchedHMC(potential, num_steps=num_steps, step_size=step_size,
                                 target_accept=target_accept, bounds=(prior.low, prior.high))
        else:
            potential = transform
            sampler = BatchedHMC(potential, num_steps=num_steps, step_size=step_size, target_accept=target_accept)
        inv_mass, jumps = None, None
        if mass == "quadrature" or mode_jumps:
            grid, dens, _, _ = grid_posterior(interp, prior, 256, temper)
        if mass == "quadrature":
            inv_mass = _posterior_variance(grid, dens, transform, space)
            if space == "bounded":  # multimodal / stiff posteriors: the local scale is smaller
                local = _inverse_curvature(grid, dens)
                inv_mass = torch.where(local < 0.5 * inv_mass, local, inv_mass)
        if mode_jumps:
            if space != "bounded":
                raise ValueError("mode_jumps needs space='bounded'")
            jumps = IndependenceProposal(grid, dens, prior.low, prior.high)
        bar = tqdm(total=int(num_warmup) + S, desc=f"HMC {N} windows × {C} chains", disable=not progress,
                   leave=False)
        res = sampler.run(z0, int(num_warmup), S, generator=gen, progress=bar, inv_mass=inv_mass,
                          jumps=jumps)
        bar.close()
        draws = res.z if space == "bounded" else transform.alpha(res.z)
        stats = {"accept_prob": res.accept_prob.numpy(), "diverging": res.diverging.numpy(),
                 "energy": res.energy.numpy(), "step_size": res.step_size.numpy(),
                 "n_steps": np.full(res.z.shape, res.num_steps)}
        extra["warmup_divergences"] = res.warmup_divergences.sum(0).numpy()
        if res.jumps is not None and mode_jumps:
            extra["mode_jumps"] = res.jumps.sum(0).numpy()
        post = Posterior(draws.numpy(), meta, stats, prior_draws, pparams, "hmc", None, extra, attrs)
    else:
        draws, diverging = _run_nuts(interp, prior, N, C, S, int(num_warmup), seed, progress, nuts_plate,
                                     target_accept=max(target_accept, 0.8), temper=temper, init=init)
        post = Posterior(draws, meta, {"diverging": diverging}, prior_draws, pparams, "nuts", None, extra,
                         attrs)
    if warn and method != "grid":  # grid draws are independent: no MCMC diagnostics to flag
        post.warn_if_problems(labels)
    return post


def _posterior_variance(grid, dens, transform, space):
    """Posterior variance of α ("bounded") or of z = logit((α − low)/(high − low)), (N,)."""
    z = grid if space == "bounded" else transform.unconstrain(grid.T).T
    dx = grid[:, 1:] - grid[:, :-1]
    w = 0.5 * (dens[:, 1:] + dens[:, :-1]) * dx
    zm = 0.5 * (z[:, 1:] + z[:, :-1])
    w = w / w.sum(-1, keepdim=True)
    mean = (w * zm).sum(-1, keepdim=True)
    var = (w * (zm - mean) ** 2).sum(-1)
    return var.clamp(min=1e-8)


def _inverse_curvature(grid, dens):
    """1 / E_post[−d² log p / dα²] per window (N,), by second differences on the (uniform per
    window) quadrature grid; +inf where the expected curvature is not positive.

    For a Gaussian this is the variance. For a bimodal posterior, or one with a steep wall,
    the variance is set by the mode separation while the leapfrog's stability is set by the
    curvature: a mass from the variance alone made 10-step trajectories unstable there
    (energy errors > 1000 on the bundled merge's bimodal windows). It replaces the variance
    only where it is less than half of it (elsewhere the variance mixes better: a smaller
    mass on skewed unimodal windows raised the share with R-hat > 1.01)."""
    dx = (grid[:, -1] - grid[:, 0]) / (grid.shape[1] - 1)
    ld = torch.log(dens.clamp(min=1e-300))
    d2 = (ld[:, 2:] - 2 * ld[:, 1:-1] + ld[:, :-2]) / (dx[:, None] ** 2)
    w = dens[:, 1:-1]
    curv = -(w * d2).sum(-1) / w.sum(-1).clamp(min=1e-300)
    return torch.where(curv > 0, 1.0 / curv.clamp(min=1e-300), torch.full_like(curv, math.inf))


def _run_nuts(interp, prior, N, C, S, W, seed, progress, plate, target_accept, temper, init=None):
    """Pyro NUTS per window (or one plate). ``init`` (N,): start every chain there, spread by
    ±5 % of the support (Pyro's default otherwise: uniform in unconstrained (−2, 2))."""
    from pyro.infer.autoguide.initialization import init_to_value

    draws = np.empty((C, S, N))
    diverging = np.zeros((C, S, N), dtype=bool)
    groups = [np.arange(N)] if plate else [np.array([n]) for n in range(N)]
    bar = tqdm(total=len(groups) * C, desc="NUTS runs", disable=not progress, leave=False)
    for sel in groups:
        sub = interp[torch.as_tensor(sel)]
        sub_prior = TruncatedNormal(prior.loc[sel], prior.scale[sel], prior.low[sel], prior.high[sel])
        t = temper if not torch.is_tensor(temper) or temper.dim() == 0 else temper[sel]

        def loglik(alpha, sub=sub, t=t):
            return t * sub(alpha, with_grad=False)

        for c in range(C):
            pyro.set_rng_seed(int(seed) * 7919 + c * 104729 + int(sel[0]))
            strategy = {}
            if init is not None:
                lo, hi = sub_prior.low, sub_prior.high
                a0 = torch.as_tensor(init, dtype=torch.float64).reshape(-1)[sel]
                a0 = a0 + 0.05 * (hi - lo) * (2 * torch.rand(len(sel), dtype=torch.float64) - 1)
                a0 = torch.minimum(torch.maximum(a0, lo + 1e-3 * (hi - lo)), hi - 1e-3 * (hi - lo))
                strategy = {"init_strategy": init_to_value(values={"alpha": a0})}
            kernel = NUTS(svo_model, target_accept_prob=target_accept, **strategy)
            mcmc = MCMC(kernel, num_samples=S, warmup_steps=W, num_chains=1, disable_progbar=True)
            mcmc.run(loglik, sub_prior, len(sel))
            draws[c, :, sel] = mcmc.get_samples()["alpha"].numpy().T
            div = mcmc.diagnostics().get("divergences", {}).get("chain 0", [])
            for j in div:
                diverging[c, int(j), sel] = True
            bar.update(1)
    bar.close()
    return draws, diverging
