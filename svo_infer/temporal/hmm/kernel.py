"""The α grid of the hidden Markov chain, its stay/switch (+ reflected random walk) transition
kernel, and paths drawn from it (see :mod:`svo_infer.temporal.hmm`)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from svo_infer.model.distributions import TruncatedNormal

__all__ = ["AlphaGrid", "alpha_grid", "HMMKernel", "sample_paths"]

_F64 = torch.float64
_LOG2PI = math.log(2 * math.pi)


# ---------------------------------------------------------------------------- grid
@dataclass
class AlphaGrid:
    """The α grid of the chain.

    points : (G,) α [rad], uniform on the prior's support, ends included
    weights : (G,) trapezoid cell weights [rad] (sum = support length)
    log_prior : (G,) log prior masses ``log π_g`` (logsumexp = 0)
    """

    points: torch.Tensor
    weights: torch.Tensor
    log_prior: torch.Tensor

    def __len__(self) -> int:
        return self.points.shape[0]

    @property
    def prior(self) -> torch.Tensor:
        """(G,) prior masses π."""
        return self.log_prior.exp()


def alpha_grid(
    prior: TruncatedNormal | None = None,
    grid_size: int = 192,
    low: float | None = None,
    high: float | None = None,
    *,
    size: int | None = None,
) -> AlphaGrid:
    """A grid of ``grid_size`` points on ``[low, high]`` with the prior's masses.

    Parameters
    ----------
    prior : scalar TruncatedNormal, or None for a uniform prior on ``[low, high]`` (default the
        package prior, :func:`~svo_infer.model.priors.default_prior`, when ``low``/``high`` are None too).
    grid_size : G ≥ 2 (``size`` is its deprecated name).
    low, high : support [rad] (default the prior's).
    """
    from svo_infer.model.priors import as_prior

    if size is not None:
        import warnings

        warnings.warn("alpha_grid(size=...) is deprecated; use grid_size=", DeprecationWarning, stacklevel=2)
        grid_size = size
    G = int(grid_size)
    if G < 2:
        raise ValueError(f"alpha_grid: grid_size must be ≥ 2, found {grid_size!r}")
    if prior is None and low is not None and high is not None:
        lo, hi = float(low), float(high)
        logp = None
    else:
        prior = as_prior(prior, scalar=True, where="alpha_grid")
        lo = float(prior.low) if low is None else float(low)
        hi = float(prior.high) if high is None else float(high)
    pts = torch.linspace(lo, hi, G, dtype=_F64)
    w = torch.full((G,), (hi - lo) / (G - 1), dtype=_F64)
    w[0] = w[-1] = 0.5 * (hi - lo) / (G - 1)
    logp = torch.zeros(G, dtype=_F64) if prior is None else prior.log_density_inside(pts).to(_F64)
    logp = logp + w.log()
    return AlphaGrid(pts, w, logp - torch.logsumexp(logp, 0))


# ---------------------------------------------------------------------------- kernel
def _reflected_walk(grid: AlphaGrid, tau: float) -> torch.Tensor:
    """(G, G) row-stochastic random-walk kernel of scale τ, reflected at the support's ends."""
    a = grid.points
    lo, hi = float(a[0]), float(a[-1])
    W = hi - lo
    d = torch.zeros(len(a), len(a), dtype=_F64)
    for n in range(-3, 4):  # images of the reflection group (period 2W)
        for img in (a + 2 * n * W, 2 * lo - a + 2 * n * W):
            d = d + torch.exp(-0.5 * ((img[None, :] - a[:, None]) / tau) ** 2)
    k = d * grid.weights[None, :]
    return k / k.sum(-1, keepdim=True)


def _walk_of(grid: AlphaGrid, tau: float) -> torch.Tensor:
    """:func:`_reflected_walk`, memoised on the grid (a ρ search re-uses each τ's matrix)."""
    cache = grid.__dict__.setdefault("_walks", {})
    if tau not in cache:
        if len(cache) > 32:
            cache.clear()
        cache[tau] = _reflected_walk(grid, tau)
    return cache[tau]


class HMMKernel:
    """The transition ``T = (1 − ρ) K_τ + ρ 1 πᵀ`` on an :class:`AlphaGrid`.

    Parameters
    ----------
    grid : AlphaGrid (G points).
    rho : switch probability per step, float or 0-d tensor in (0, 1) (a tensor keeps autograd).
    tau : random-walk scale [rad/step] of the kept α (0: stay); a 0-d tensor that requires
        grad keeps autograd (for gradient learning or NUTS on τ).
    """

    def __init__(self, grid: AlphaGrid, rho, tau=0.0):
        self.grid = grid
        self.rho = torch.as_tensor(rho, dtype=_F64)
        tau_f = float(tau)
        if tau_f < 0 or not math.isfinite(tau_f):
            raise ValueError(f"HMMKernel: tau must be ≥ 0, found {tau!r}")
        self.tau = tau_f
        if isinstance(tau, torch.Tensor) and tau.requires_grad:  # keep the graph (no memo)
            self.tau = tau
            self.walk = _reflected_walk(grid, tau)
        else:
            self.walk = None if tau_f == 0 else _walk_of(grid, tau_f)

    def rho_n(self, n: torch.Tensor) -> torch.Tensor:
        """Switch probability over n steps (τ = 0): ``1 − (1 − ρ)^n``."""
        return 1 - (1 - self.rho) ** n

    def matrix(self) -> torch.Tensor:
        """(G, G) dense ``T[i, j] = P(α_{t+1} = α_j | α_t = α_i)``."""
        G = len(self.grid)
        K = torch.eye(G, dtype=_F64) if self.walk is None else self.walk
        return (1 - self.rho) * K + self.rho * self.grid.prior[None, :].expand(G, G)

    def predict(self, f: torch.Tensor, n: torch.Tensor) -> torch.Tensor:
        """``f T^n`` for row vectors f (B, G); n (B,) integer gaps ≥ 1."""
        pi = self.grid.prior
        if self.walk is None:
            r = self.rho_n(n.to(_F64))[:, None]
            return (1 - r) * f + r * pi * f.sum(-1, keepdim=True)
        if bool((n != 1).any()):
            raise ValueError("HMMKernel: gaps of more than one step need tau = 0")
        return (1 - self.rho) * (f @ self.walk) + self.rho * pi * f.sum(-1, keepdim=True)

    def back(self, v: torch.Tensor, n: torch.Tensor) -> torch.Tensor:
        """``T^n v`` for column vectors v (B, G); n (B,) gaps."""
        pi = self.grid.prior
        if self.walk is None:
            r = self.rho_n(n.to(_F64))[:, None]
            return (1 - r) * v + r * (v * pi).sum(-1, keepdim=True)
        if bool((n != 1).any()):
            raise ValueError("HMMKernel: gaps of more than one step need tau = 0")
        return (1 - self.rho) * (v @ self.walk.T) + self.rho * (v * pi).sum(-1, keepdim=True)



# ---------------------------------------------------------------------------- simulation
def sample_paths(kernel: HMMKernel, n_tracks: int, length: int, generator=None) -> torch.Tensor:
    """Grid indices (n_tracks, length) of α paths drawn from the chain (α_0 ~ π, then T)."""
    mat = kernel.matrix().detach()
    s = torch.multinomial(kernel.grid.prior.expand(n_tracks, -1), 1, generator=generator)[:, 0]
    out = [s]
    for _ in range(1, int(length)):
        s = torch.multinomial(mat[s], 1, generator=generator)[:, 0]
        out.append(s)
    return torch.stack(out, 1)
