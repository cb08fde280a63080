"""Batched HMC: many independent 1-D targets advanced in lockstep, each with its own adaptation.

Every (chain, window) element has its own step size (dual averaging toward a target
acceptance), its own diagonal mass (Welford variance over Stan-style warm-up windows) and its
own Metropolis accept/reject. The integrator is Pyro's ``velocity_verlet`` with a *fixed*
number of leapfrog steps (the paper: 10), unlike ``pyro.infer.HMC(num_steps=...)`` which fixes
the trajectory length. Step-size and mass adaptation use ``pyro.ops.dual_averaging`` and
``pyro.ops.welford`` on tensors, so all elements adapt at once.

The potential is supplied as a function returning per-element energies and their analytic
gradients, wrapped in a :class:`torch.autograd.Function` so that Pyro's integrator gets the
gradient without building an autograd graph of the potential.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch
from pyro.ops.dual_averaging import DualAveraging
from pyro.ops.integrator import velocity_verlet
from pyro.ops.welford import WelfordCovariance

__all__ = ["BatchedHMC", "HMCResult", "IndependenceProposal", "quadrature_inverse_mass", "warmup_windows"]

MAX_DELTA_ENERGY = 1000.0  # an energy error above this marks a divergent transition


class _Energy(torch.autograd.Function):
    @staticmethod
    def forward(ctx, z, fn):
        U, grad = fn(z.detach())
        ctx.save_for_backward(grad)
        ctx.per_element = U
        return U.sum()

    @staticmethod
    def backward(ctx, grad_out):
        (grad,) = ctx.saved_tensors
        return grad_out * grad, None


def warmup_windows(num_warmup: int, init_buffer: int = 75, term_buffer: int = 50, base: int = 25):
    """Stan's warm-up schedule: list of (start, end) slow windows for mass adaptation."""
    if num_warmup < 20:
        return []
    if init_buffer + base + term_buffer > num_warmup:
        init_buffer = int(0.15 * num_warmup)
        term_buffer = int(0.1 * num_warmup)
        base = num_warmup - init_buffer - term_buffer
    windows, start, size = [], init_buffer, base
    end_slow = num_warmup - term_buffer
    while start < end_slow:
        end = start + size
        if end + 2 * size > end_slow:
            end = end_slow
        windows.append((start, end))
        start, size = end, 2 * size
    return windows


@dataclass
class HMCResult:
    """Draws and sample statistics, each (chains, draws, N)."""

    z: torch.Tensor
    accept_prob: torch.Tensor
    diverging: torch.Tensor
    energy: torch.Tensor
    step_size: torch.Tensor
    num_steps: int
    warmup_divergences: torch.Tensor  # (chains, N)
    jumps: torch.Tensor | None = None  # (chains, N) accepted independence jumps


class IndependenceProposal:
    """Piecewise-constant density on per-element grids, mixed with a uniform on [low, high].

    grid : (N, G) increasing cell edges; density : (N, G) (unnormalised) values at the edges;
    low, high : (N,) support. ``q = (1 − w) grid-density + w uniform``, w = ``uniform_weight``.
    """

    def __init__(self, grid, density, low, high, uniform_weight=0.05):
        self.edges = grid
        cell = 0.5 * (density[:, 1:] + density[:, :-1])
        width = (grid[:, 1:] - grid[:, :-1]).clamp(min=1e-300)
        mass = cell * width
        self.cell_prob = mass / mass.sum(-1, keepdim=True)
        self.cell_dens = self.cell_prob / width
        self.cdf = torch.cat([torch.zeros_like(mass[:, :1]), torch.cumsum(self.cell_prob, -1)], -1)
        self.low, self.high, self.w = low, high, float(uniform_weight)

    def sample(self, shape, generator=None):
        C, N = shape
        dtype = self.edges.dtype
        u = torch.rand(C, N, dtype=dtype, generator=generator)
        pick_unif = torch.rand(C, N, dtype=dtype, generator=generator) < self.w
        unif = self.low + (self.high - self.low) * torch.rand(C, N, dtype=dtype, generator=generator)
        j = torch.searchsorted(self.cdf.contiguous(), u.T.contiguous()).T.clamp(1, self.edges.shape[1] - 1)
        jt = j.T
        e0, e1 = self.edges.gather(1, jt - 1).T, self.edges.gather(1, jt).T
        c0, c1 = self.cdf.gather(1, jt - 1).T, self.cdf.gather(1, jt).T
        frac = ((u - c0) / (c1 - c0).clamp(min=1e-300)).clamp(0, 1)
        return torch.where(pick_unif, unif, e0 + frac * (e1 - e0))

    def log_prob(self, x):
        inside = (x >= self.edges[:, 0]) & (x <= self.edges[:, -1])
        j = torch.searchsorted(self.edges.contiguous(), x.T.contiguous()).T.clamp(1, self.edges.shape[1] - 1)
        dens = self.cell_dens.gather(1, (j - 1).T).T
        q = (1 - self.w) * torch.where(inside, dens, torch.zeros_like(dens)) + self.w / (self.high - self.low)
        return torch.log(q)


class BatchedHMC:
    """HMC on a batch of independent scalar targets.

    Parameters
    ----------
    potential : callable
        ``potential(z) -> (U, dU/dz)`` for z (C, N), both (C, N).
    num_steps : int
        Leapfrog steps per iteration (fixed; paper: 10).
    step_size : float
        Initial step size (paper: 1.0).
    target_accept : float
        Dual-averaging target acceptance probability (paper: 0.65).
    adapt_mass : bool
        Adapt a per-element diagonal mass over Stan's slow windows.
    jitter : float
        Each iteration's step size is drawn uniformly from ``ε (1 ± jitter)``: with a fixed
        number of steps this breaks the resonance of trajectories whose length is a multiple
        of the target's period (which otherwise gives near-periodic, poorly mixing chains).
    max_trajectory : float or None
        Cap on the trajectory length ``num_steps · ε`` after warm-up, in units whitened by the
        adapted mass (default π/2, a quarter period of the adapted Gaussian approximation).
        In one dimension a longer trajectory of random phase leaves successive energies
        correlated (lag-1 autocorrelation of z² ≈ 0.5, so the folded R-hat of 4 × 200 draws
        exceeds 1.01 on ~40 % of windows); a quarter period makes successive draws nearly
        independent. ``None`` keeps the dual-averaging step size (the paper's rule) throughout.
    bounds : (low, high) tensors broadcastable to (C, N), optional
        Sample a bounded parameter directly with reflective leapfrog: a position that leaves
        [low, high] is reflected back and its momentum negated (volume-preserving and
        reversible, so the Metropolis correction stays exact). Without bounds, Pyro's
        ``velocity_verlet`` integrates an unconstrained parameter.
    """

    def __init__(self, potential: Callable, num_steps: int = 10, step_size: float = 1.0,
                 target_accept: float = 0.65, adapt_mass: bool = True, jitter: float = 0.3,
                 max_trajectory: float | None = math.pi / 2, bounds=None):
        if num_steps < 1:
            raise ValueError(f"num_steps must be ≥ 1, found {num_steps}")
        if not 0.0 < target_accept < 1.0:
            raise ValueError(f"target_accept must be in (0, 1), found {target_accept}")
        self.potential = potential
        self.num_steps = int(num_steps)
        self.step_size0 = float(step_size)
        self.target_accept = float(target_accept)
        self.adapt_mass = adapt_mass
        if not 0.0 <= jitter < 1.0:
            raise ValueError(f"jitter must be in [0, 1), found {jitter}")
        self.jitter = float(jitter)
        self.max_trajectory = max_trajectory
        self.bounds = bounds

    def _integrate(self, z, r, grad, eps, inv_mass):
        if self.bounds is None:
            z_new, r_new, _, _ = velocity_verlet(
                {"z": z}, {"z": r}, self._energy_fn, lambda rr: {"z": inv_mass * rr["z"]}, eps,
                self.num_steps, {"z": grad},
            )
            return z_new["z"], r_new["z"]
        low, high = self.bounds
        width = high - low
        for _ in range(self.num_steps):
            r = r - 0.5 * eps * grad
            z = z + eps * inv_mass * r
            # reflect into [low, high]; an odd number of reflections (y > width) flips r
            y = torch.remainder(z - low, 2 * width)
            flip = y > width
            z = low + torch.where(flip, 2 * width - y, y)
            r = torch.where(flip, -r, r)
            _, grad = self.potential(z)
            r = r - 0.5 * eps * grad
        return z, r

    def _energy_fn(self, z):
        return _Energy.apply(z["z"], self.potential)

    def run(self, z0: torch.Tensor, num_warmup: int, num_samples: int, generator=None,
            progress=None, inv_mass: torch.Tensor | None = None, jumps=None) -> HMCResult:
        """Run warm-up then sampling from z0 (C, N); returns the post-warm-up draws.

        ``inv_mass`` (N,) or (C, N): a known diagonal inverse mass (e.g. the posterior variance
        from quadrature); when given, it is used throughout instead of Welford adaptation.

        ``jumps``: an :class:`IndependenceProposal`; after every HMC transition an independence
        Metropolis–Hastings step proposes from it (accepted with the exact MH ratio against the
        same potential), so chains move between separated modes, which a fixed-length HMC
        trajectory cannot cross. Each kernel leaves the target invariant, hence so does the cycle.
        """
        C, N = z0.shape
        dtype = z0.dtype
        z = z0.clone()
        U, grad = self.potential(z)
        fixed_mass = inv_mass is not None
        inv_mass = torch.ones_like(z) if inv_mass is None else inv_mass.expand(C, N).clone()
        log_eps = torch.full_like(z, math.log(self.step_size0))
        da = DualAveraging(prox_center=math.log(10 * self.step_size0))
        welford = WelfordCovariance(diagonal=True)
        slow = warmup_windows(num_warmup) if self.adapt_mass and not fixed_mass else []
        slow_end = {e for _, e in slow}
        in_slow = [any(s <= i < e for s, e in slow) for i in range(num_warmup)]
        out = {k: torch.empty(C, num_samples, N, dtype=dtype) for k in ("z", "accept_prob", "energy", "step_size")}
        div_out = torch.zeros(C, num_samples, N, dtype=torch.bool)
        warm_div = torch.zeros(C, N, dtype=torch.long)
        jump_count = torch.zeros(C, N, dtype=torch.long)

        for i in range(num_warmup + num_samples):
            eps = log_eps.exp()
            if self.jitter:
                eps = eps * (1.0 + self.jitter * (2 * torch.rand(C, N, dtype=dtype, generator=generator) - 1))
            r = torch.randn(C, N, dtype=dtype, generator=generator) / inv_mass.sqrt()
            K0 = 0.5 * inv_mass * r * r
            zn, rn = self._integrate(z, r, grad, eps, inv_mass)
            Un, gn = self.potential(zn)
            Kn = 0.5 * inv_mass * rn * rn
            delta = (Un + Kn) - (U + K0)
            delta = torch.where(torch.isfinite(delta), delta, torch.full_like(delta, math.inf))
            diverging = delta > MAX_DELTA_ENERGY
            accept_prob = torch.exp(-delta.clamp(min=0.0))
            accept = torch.rand(C, N, dtype=dtype, generator=generator) < accept_prob
            energy = torch.where(accept, Un + Kn, U + K0)
            z = torch.where(accept, zn, z)
            U = torch.where(accept, Un, U)
            grad = torch.where(accept, gn, grad)
            if jumps is not None:
                zp = jumps.sample((C, N), generator)
                Up, gp = self.potential(zp)
                log_ratio = (U - Up) + jumps.log_prob(z) - jumps.log_prob(zp)
                take = torch.log(torch.rand(C, N, dtype=dtype, generator=generator)) < log_ratio
                z, U, grad = torch.where(take, zp, z), torch.where(take, Up, U), torch.where(take, gp, grad)
                jump_count += take.long()
            if i < num_warmup:
                warm_div += diverging.long()
                da.step(self.target_accept - accept_prob)
                log_eps, _ = da.get_state()
                if in_slow[i]:
                    welford.update(z)
                if i + 1 in slow_end:
                    inv_mass = welford.get_covariance(regularize=True).clamp(min=1e-8)
                    welford.reset()
                    da = DualAveraging(prox_center=math.log(10) + log_eps)
                if i == num_warmup - 1:
                    _, log_eps = da.get_state()
                    if self.max_trajectory is not None and (slow or fixed_mass):
                        cap = math.log(self.max_trajectory / self.num_steps)
                        log_eps = torch.clamp(log_eps, max=cap)
            else:
                j = i - num_warmup
                out["z"][:, j] = z
                out["accept_prob"][:, j] = accept_prob
                out["energy"][:, j] = energy
                out["step_size"][:, j] = eps
                div_out[:, j] = diverging
            if progress is not None:
                progress.update(1)
        return HMCResult(
            z=out["z"], accept_prob=out["accept_prob"], diverging=div_out, energy=out["energy"],
            step_size=out["step_size"], num_steps=self.num_steps, warmup_divergences=warm_div,
            jumps=jump_count,
        )


def quadrature_inverse_mass(grid: torch.Tensor, dens: torch.Tensor, z: torch.Tensor | None = None,
                            curvature_rule: bool = True) -> torch.Tensor:
    """The HMC mass rule from the exact posterior on a grid: a diagonal inverse mass (N,).

    The posterior variance of the sampled parameter (α itself, or ``z`` (N, G), its value at
    the grid points in unconstrained space), computed by quadrature. With ``curvature_rule``
    (bounded space), where ``1 / E_post[−d² log p / dα²]`` is less than half the variance it
    replaces it: in bimodal posteriors the variance is set by the mode separation while the
    leapfrog's stability is set by the curvature, and a mass from the variance alone made
    10-step trajectories unstable (energy errors > 1000 on the bundled merge's bimodal windows;
    elsewhere the variance mixes better: a smaller mass on skewed unimodal windows raised the
    share with R-hat > 1.01).

    Parameters
    ----------
    grid : (N, G) increasing α points [rad], uniform per window; dens : (N, G) density.
    """
    zz = grid if z is None else z
    dx = grid[:, 1:] - grid[:, :-1]
    w = 0.5 * (dens[:, 1:] + dens[:, :-1]) * dx
    zm = 0.5 * (zz[:, 1:] + zz[:, :-1])
    w = w / w.sum(-1, keepdim=True)
    mean = (w * zm).sum(-1, keepdim=True)
    var = (w * (zm - mean) ** 2).sum(-1).clamp(min=1e-8)
    if not curvature_rule:
        return var
    h = (grid[:, -1] - grid[:, 0]) / (grid.shape[1] - 1)
    ld = torch.log(dens.clamp(min=1e-300))
    d2 = (ld[:, 2:] - 2 * ld[:, 1:-1] + ld[:, :-2]) / (h[:, None] ** 2)
    wc = dens[:, 1:-1]
    curv = -(wc * d2).sum(-1) / wc.sum(-1).clamp(min=1e-300)
    local = torch.where(curv > 0, 1.0 / curv.clamp(min=1e-300), torch.full_like(curv, math.inf))
    return torch.where(local < 0.5 * var, local, var)
