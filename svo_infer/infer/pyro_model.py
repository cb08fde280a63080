"""The Pyro model of SVO angles and its fast potential energy.

``svo_model``: one ``pyro.plate`` over N windows, ``alpha ~ TruncatedNormal`` and
``pyro.factor`` with the MaxEnt-IRL log-likelihood. Pyro's NUTS runs it directly
(``method="nuts"``); the batched HMC (``method="hmc"``) uses :class:`SVOPotential`, the same
potential energy in Pyro's unconstrained space (``biject_to(interval)``: an affine sigmoid)
with hand-derived gradients; a test checks it against ``initialize_model``'s potential.
"""

from __future__ import annotations

import pyro
import torch
import torch.nn.functional as F

from svo_infer.model.distributions import TruncatedNormal

__all__ = ["svo_model", "svo_rational_model", "SVOPotential", "BoundedSVOPotential"]


def svo_model(loglik, prior: TruncatedNormal, n: int):
    """Pyro model: ``alpha[n] ~ prior``, factor ``loglik(alpha)`` (a callable (N,) → (N,))."""
    with pyro.plate("window", n):
        alpha = pyro.sample("alpha", prior)
        pyro.factor("irl_loglik", loglik(alpha))
    return alpha


class BoundedSVOPotential:
    """Potential energy U(α) = −log p(α | data) on [low, high] (for reflective HMC), (C, N)."""

    def __init__(self, loglik, prior: TruncatedNormal, temper=1.0):
        self.loglik = loglik
        self.prior = prior
        self.low, self.high = prior.low, prior.high
        self.temper = temper

    def __call__(self, alpha: torch.Tensor):
        ll, dll = self.loglik(alpha)
        r = (alpha - self.prior.loc) / self.prior.scale
        U = -(self.temper * ll + self.prior.log_density_inside(alpha))
        dU = -(self.temper * dll - r / self.prior.scale)
        return U, dU


class SVOPotential:
    """Potential energy U(z) = −log p(α(z) | data) − log|dα/dz| per (chain, window).

    ``α = low + (high − low) σ(z)`` — the map Pyro's ``biject_to(constraints.interval)`` uses.

    Parameters
    ----------
    loglik : callable ``alpha (C, N) -> (ll, dll/dα)``, e.g. a ChebyshevLogLik
    prior : TruncatedNormal with batch shape (N,)
    temper : float or (N,) tensor, power on the likelihood (1 = Bayes)
    """

    def __init__(self, loglik, prior: TruncatedNormal, temper=1.0):
        self.loglik = loglik
        self.prior = prior
        self.low = prior.low
        self.high = prior.high
        self.width = self.high - self.low
        self.temper = temper

    def alpha(self, z: torch.Tensor) -> torch.Tensor:
        return self.low + self.width * torch.sigmoid(z)

    def unconstrain(self, alpha: torch.Tensor) -> torch.Tensor:
        p = ((alpha - self.low) / self.width).clamp(1e-12, 1 - 1e-12)
        return torch.log(p) - torch.log1p(-p)

    def __call__(self, z: torch.Tensor):
        s = torch.sigmoid(z)
        alpha = self.low + self.width * s
        ll, dll = self.loglik(alpha)
        r = (alpha - self.prior.loc) / self.prior.scale
        lp = self.prior.log_density_inside(alpha)
        dlp = -r / self.prior.scale
        logjac = torch.log(self.width) - F.softplus(-z) - F.softplus(z)
        U = -(self.temper * ll + lp + logjac)
        dU = -((self.temper * dll + dlp) * self.width * s * (1 - s) + (1 - 2 * s))
        return U, dU




def svo_rational_model(parts, prior: TruncatedNormal, rationality, n: int):
    """Pyro model with both sites: ``alpha[n] ~ prior``, ``beta[n] ~ Gamma(shape, rate)``, factor
    ``β Q(α) + (dof/2) log β + ½ L(α) − (dof/2) log 2π`` from the likelihood's parts
    (:class:`~svo_infer.model.likelihood.LikelihoodParts`; ``rationality``: its Gamma prior)."""
    import math

    import pyro.distributions as dist

    f64 = torch.float64
    shape = torch.tensor(float(rationality.shape), dtype=f64).expand(n)
    rate = torch.tensor(float(rationality.rate), dtype=f64).expand(n)
    with pyro.plate("window", n):
        alpha = pyro.sample("alpha", prior)
        beta = pyro.sample("beta", dist.Gamma(shape, rate))
        q, ld = parts.terms(alpha)
        pyro.factor("irl_loglik", beta * q + 0.5 * parts.dof * torch.log(beta) + 0.5 * ld
                    - 0.5 * parts.dof * math.log(2 * math.pi))
    return alpha, beta
