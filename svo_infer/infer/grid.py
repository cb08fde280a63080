"""The exact one-dimensional posterior of α by quadrature on an adaptive grid.

The reference for every sampler (tests compare HMC/NUTS against it) and the default
estimator for the one-dimensional model (:class:`svo_infer.infer.samplers.Grid`).
"""

from __future__ import annotations

import torch

from svo_infer.model.distributions import TruncatedNormal

__all__ = ["grid_posterior", "grid_draws", "information"]


def grid_posterior(loglik, prior: TruncatedNormal, grid_size: int = 512, temper=1.0):
    """Exact 1-D posterior by quadrature on an adaptive grid.

    Stage 1 evaluates the log posterior on ``grid_size`` points over each window's support;
    stage 2 re-grids ``grid_size`` points over the region within 40 nats of the maximum (one
    stage-1 cell of margin on each side).

    Parameters
    ----------
    loglik : callable ``(alpha (G, N), with_grad=False) -> (G, N)`` log-likelihood, e.g. a
        :class:`~svo_infer.model.likelihood.WindowLikelihood`; −inf where the likelihood is 0 (a
        support restricted to where the MaxEnt law exists): the density is 0 there.
    prior : TruncatedNormal with batch shape (N,).
    grid_size : points per stage.
    temper : float or (N,) power on the likelihood.

    Returns
    -------
    grid : (N, G) α points [rad]; density : (N, G) normalised density [1/rad]; mean, sd : (N,) [rad]
    """
    low, high = prior.low[:, None], prior.high[:, None]
    G = int(grid_size)
    t = torch.linspace(0.0, 1.0, G, dtype=torch.float64)

    def logpost(a):  # a (N, G)
        at = a.T
        return (temper * loglik(at, with_grad=False) + prior.log_density_inside(at)).T

    a1 = low + (high - low) * t
    G1 = a1.shape[1]
    lp1 = logpost(a1)
    empty = ~torch.isfinite(lp1).any(-1)
    if bool(empty.any()):
        raise ValueError(f"grid_posterior: the log posterior is -inf at every one of the {G1} grid points of "
                         f"{int(empty.sum())} window(s) (e.g. window {int(torch.nonzero(empty)[0, 0])}): their "
                         f"likelihood's support (where the MaxEnt law exists) holds no grid point; use a larger "
                         f"grid_size or LikelihoodSpec(indefinite='floor')")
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


def grid_draws(grid, dens, n_draws: int, generator=None):
    """Inverse-CDF draws (N, n_draws) from a piecewise-linear density on a grid (N, G)."""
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


def information(loglik, prior: TruncatedNormal, grid_size: int = 128) -> dict:
    """How much a window's data say about α, by quadrature on a uniform grid over the support.

    ``kl_prior``: KL(posterior ‖ prior) [nats], all the information about α.
    ``kl_normaliser``: KL(p_L ‖ prior) of the "posterior" ``p_L ∝ prior · exp(½ L(α))`` that the
    log-determinant of the Laplace normaliser alone gives (no actions enter it).
    ``kl_data``: KL(posterior ‖ p_L), what the data term (the scored actions) adds to it — small
    values mean α is read from the normaliser's shape, not from the driver's actions.

    Parameters
    ----------
    loglik : a :class:`~svo_infer.model.likelihood.WindowLikelihood` (needs ``parts()``).
    prior : TruncatedNormal (N,).

    Returns
    -------
    dict of (N,) arrays.
    """
    low, high = prior.low[:, None], prior.high[:, None]
    t = torch.linspace(0.0, 1.0, int(grid_size), dtype=torch.float64)
    a = (low + (high - low) * t).T  # (G, N)
    lp = prior.log_density_inside(a)
    ll = loglik(a, with_grad=False)
    half_logdet = 0.5 * loglik.parts().terms(a)[1]

    def normalised(logw):
        w = torch.exp(logw - logw.max(0).values)
        return w / w.sum(0)

    post, pl, pr = normalised(lp + ll), normalised(lp + half_logdet), normalised(lp)

    def kl(p, q):
        return (p * (torch.log(p.clamp(min=1e-300)) - torch.log(q.clamp(min=1e-300)))).sum(0).clamp(min=0)

    return {"kl_prior": kl(post, pr).numpy(), "kl_normaliser": kl(pl, pr).numpy(), "kl_data": kl(post, pl).numpy()}
