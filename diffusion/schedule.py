"""Cosine noise schedule and the DDPM / DDIM samplers.

The forward process is ``q(x_t | x_0) = N(sqrt(abar_t) x_0, (1 - abar_t) I)`` with the cosine
schedule of Nichol & Dhariwal (2021): ``abar(u) = f(u) / f(0)``, ``f(u) = cos²((u + s) /
(1 + s) · π/2)``, ``u = t / T``, offset ``s = 0.008``, and ``beta_t = 1 - abar_t / abar_{t-1}``
clipped at 0.999. Everything is computed in float64 and stored as buffers.

Continuous time
---------------
The denoiser is conditioned on ``u = t / T`` (a fraction in (0, 1]), not on the integer step.
A schedule with fewer steps is then a coarser discretisation of the *same* noise levels, so a
model trained while the step curriculum (100 → 200, see :mod:`diffusion.train`) was at 100 steps
is valid for 200 and vice versa; and the samplers can respace a T-step schedule to any number
of steps ≤ T (Nichol & Dhariwal's respacing: ``beta'_i = 1 - abar_{S_i} / abar_{S_{i-1}}``).

References
----------
Ho, Jain, Abbeel (2020), *Denoising diffusion probabilistic models*.
Nichol, Dhariwal (2021), *Improved denoising diffusion probabilistic models*.
Song, Meng, Ermon (2021), *Denoising diffusion implicit models*.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from torch import nn

__all__ = ["cosine_alpha_bar", "NoiseSchedule", "DDPMSampler", "DDIMSampler", "respaced_timesteps"]

EpsFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]
"""A denoiser ``eps_fn(x_t, u)``: x_t (B, ...) and u = t/T (B,) → predicted noise (B, ...)."""


def cosine_alpha_bar(u: torch.Tensor, s: float = 0.008) -> torch.Tensor:
    """Cumulative signal fraction abar(u) of the cosine schedule at times u ∈ [0, 1] (float64)."""
    u = torch.as_tensor(u, dtype=torch.float64)
    f = torch.cos((u + s) / (1 + s) * math.pi / 2) ** 2
    f0 = math.cos(s / (1 + s) * math.pi / 2) ** 2
    return f / f0


class NoiseSchedule(nn.Module):
    """A discrete cosine schedule with ``steps`` = T steps.

    Parameters
    ----------
    steps : int
        Number of diffusion steps T (paper: 200).
    offset : float, default 0.008
        The cosine schedule's offset s.
    max_beta : float, default 0.999
        Clip for beta_t (the last steps of the cosine schedule would otherwise reach 1).

    Buffers (float64, index 0 ↔ t = 1): ``betas``, ``alphas``, ``alpha_bar``,
    ``alpha_bar_prev`` (abar_{t-1}, with abar_0 = 1), ``posterior_variance`` (beta-tilde),
    ``posterior_mean_coef1/2``.
    """

    def __init__(self, steps: int = 200, offset: float = 0.008, max_beta: float = 0.999):
        super().__init__()
        if int(steps) < 1:
            raise ValueError(f"NoiseSchedule: steps must be >= 1, found {steps}")
        self.steps = int(steps)
        self.offset = float(offset)
        self.max_beta = float(max_beta)
        t = torch.arange(0, self.steps + 1, dtype=torch.float64)
        abar_grid = cosine_alpha_bar(t / self.steps, self.offset)
        betas = (1 - abar_grid[1:] / abar_grid[:-1]).clamp(max=self.max_beta)
        self._set_from_betas(betas)

    def _set_from_betas(self, betas: torch.Tensor):
        betas = betas.to(torch.float64)
        alphas = 1 - betas
        alpha_bar = torch.cumprod(alphas, 0)
        alpha_bar_prev = torch.cat([alpha_bar.new_ones(1), alpha_bar[:-1]])
        post_var = betas * (1 - alpha_bar_prev) / (1 - alpha_bar)
        for name, value in {
            "betas": betas,
            "alphas": alphas,
            "alpha_bar": alpha_bar,
            "alpha_bar_prev": alpha_bar_prev,
            "posterior_variance": post_var,
            "posterior_mean_coef1": betas * alpha_bar_prev.sqrt() / (1 - alpha_bar),
            "posterior_mean_coef2": (1 - alpha_bar_prev) * alphas.sqrt() / (1 - alpha_bar),
        }.items():
            self.register_buffer(name, value, persistent=False)

    # ------------------------------------------------------------------ helpers
    def _check_t(self, t: torch.Tensor) -> torch.Tensor:
        t = torch.as_tensor(t, dtype=torch.long)
        if t.numel() and (int(t.min()) < 1 or int(t.max()) > self.steps):
            raise ValueError(f"timesteps must lie in 1..{self.steps}, found {t.min()}..{t.max()}")
        return t

    @staticmethod
    def _gather(buf: torch.Tensor, t: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
        v = buf[t - 1].to(like.dtype)
        return v.reshape(v.shape + (1,) * (like.dim() - v.dim()))

    def fraction(self, t: torch.Tensor) -> torch.Tensor:
        """u = t / T, the denoiser's (continuous) time input, float32."""
        return torch.as_tensor(t, dtype=torch.float32) / self.steps

    # ------------------------------------------------------------------ forward process
    def q_sample(self, x0: torch.Tensor, t: torch.Tensor, noise: torch.Tensor | None = None):
        """Draw x_t ~ q(x_t | x_0) = N(sqrt(abar_t) x_0, (1 - abar_t) I); t: (B,) in 1..T."""
        t = self._check_t(t)
        if noise is None:
            noise = torch.randn_like(x0)
        ab = self._gather(self.alpha_bar, t, x0)
        return ab.sqrt() * x0 + (1 - ab).sqrt() * noise

    def q_posterior(self, x0: torch.Tensor, xt: torch.Tensor, t: torch.Tensor):
        """Mean and variance of q(x_{t-1} | x_t, x_0) (Ho et al. eq. 6-7); returns (mean, var)."""
        t = self._check_t(t)
        mean = (
            self._gather(self.posterior_mean_coef1, t, xt) * x0
            + self._gather(self.posterior_mean_coef2, t, xt) * xt
        )
        return mean, self._gather(self.posterior_variance, t, xt)

    def predict_x0(self, xt: torch.Tensor, t: torch.Tensor, eps: torch.Tensor) -> torch.Tensor:
        """x_0 implied by x_t and the noise: (x_t - sqrt(1 - abar_t) eps) / sqrt(abar_t)."""
        t = self._check_t(t)
        ab = self._gather(self.alpha_bar, t, xt)
        return (xt - (1 - ab).sqrt() * eps) / ab.sqrt()

    def p_mean(self, xt: torch.Tensor, t: torch.Tensor, eps: torch.Tensor) -> torch.Tensor:
        """The paper's drift (Algorithm 1): (x_t - beta_t / sqrt(1 - abar_t) eps) / sqrt(alpha_t).

        With the true noise this equals the posterior mean of q(x_{t-1} | x_t, x_0).
        """
        t = self._check_t(t)
        a = self._gather(self.alphas, t, xt)
        ab = self._gather(self.alpha_bar, t, xt)
        return (xt - (1 - a) / (1 - ab).sqrt() * eps) / a.sqrt()


def respaced_timesteps(steps: int, num: int) -> torch.Tensor:
    """``num`` timesteps of a ``steps``-step schedule, evenly spaced, ascending, ending at T."""
    if not 1 <= int(num) <= int(steps):
        raise ValueError(f"number of sampling steps must be in 1..{steps}, found {num}")
    ts = torch.linspace(0, steps, int(num) + 1, dtype=torch.float64)[1:].round().long()
    return ts


def _as_generator(generator, seed):
    if generator is None and seed is not None:
        generator = torch.Generator().manual_seed(int(seed))
    return generator


class DDPMSampler:
    """Ancestral sampling (Ho et al.; the paper's Algorithm 1), optionally respaced.

    Parameters
    ----------
    schedule : NoiseSchedule
        The model's T-step schedule.
    steps : int, optional
        Number of reverse steps (≤ T); default T. Fewer steps use the respaced schedule of
        Nichol & Dhariwal (the same noise levels, a coarser grid); this is how the "120 vs
        200 steps" ablation is run.
    variance : {"beta", "posterior"}, default "beta"
        sigma_t² = beta_t (the paper's ``delta_t``) or the posterior variance beta-tilde_t.
        As in Ho et al., no noise is added at the last step (t = 1 → x_0).
    clip_x0 : float or None, default 5.0
        The step is computed as the posterior mean of q(x_{t-1} | x_t, x̂_0) with
        x̂_0 = (x_t − sqrt(1 − abar_t) ε̂) / sqrt(abar_t) clamped to ±clip_x0 (standardised
        units). Without clamping this is exactly the paper's drift
        (x_t − beta_t / sqrt(1 − abar_t) ε̂) / sqrt(alpha_t); the clamp matters only at the
        first steps, where beta_T = 0.999 makes 1/sqrt(alpha_T) ≈ 32 amplify ε̂'s error.
        None disables it.
    """

    def __init__(
        self,
        schedule: NoiseSchedule,
        steps: int | None = None,
        variance: str = "beta",
        clip_x0: float | None = 5.0,
    ):
        if variance not in ("beta", "posterior"):
            raise ValueError(f"variance must be 'beta' or 'posterior', found {variance!r}")
        self.schedule = schedule
        self.steps = int(steps or schedule.steps)
        self.variance = variance
        self.clip_x0 = clip_x0
        self.timesteps = respaced_timesteps(schedule.steps, self.steps)
        ab = schedule.alpha_bar[self.timesteps - 1]
        ab_prev = torch.cat([ab.new_ones(1), ab[:-1]])
        self.betas = (1 - ab / ab_prev).clamp(max=schedule.max_beta)
        self.alpha_bar, self.alpha_bar_prev = ab, ab_prev

    @torch.no_grad()
    def sample(
        self,
        eps_fn: EpsFn,
        shape,
        *,
        generator=None,
        seed=None,
        dtype=torch.float32,
        return_trace: bool = False,
    ):
        """Generate x_0 of ``shape`` from x_T ~ N(0, I).

        Returns x_0, or (x_0, trace) with ``trace`` the list of x_t after each step.
        """
        gen = _as_generator(generator, seed)
        x = torch.randn(shape, generator=gen, dtype=dtype)
        trace = []
        for i in range(self.steps - 1, -1, -1):
            t = int(self.timesteps[i])
            u = torch.full((shape[0],), t / self.schedule.steps, dtype=torch.float32)
            eps = eps_fn(x, u).to(dtype)
            beta = float(self.betas[i])
            alpha = 1 - beta
            ab = float(self.alpha_bar[i])
            ab_prev = float(self.alpha_bar_prev[i])
            if self.clip_x0 is None:
                mean = (x - beta / math.sqrt(1 - ab) * eps) / math.sqrt(alpha)
            else:
                x0 = ((x - math.sqrt(1 - ab) * eps) / math.sqrt(ab)).clamp(
                    -self.clip_x0, self.clip_x0
                )
                mean = (beta * math.sqrt(ab_prev) * x0 + (1 - ab_prev) * math.sqrt(alpha) * x) / (
                    1 - ab
                )
            if i > 0:
                if self.variance == "beta":
                    var = beta
                else:
                    var = beta * (1 - ab_prev) / (1 - ab)
                x = mean + math.sqrt(var) * torch.randn(shape, generator=gen, dtype=dtype)
            else:
                x = mean
            if return_trace:
                trace.append(x.clone())
        return (x, trace) if return_trace else x


class DDIMSampler:
    """Deterministic DDIM sampling (eta = 0) on ``steps`` ≤ T evenly spaced timesteps.

    ``x_{t'} = sqrt(abar_{t'}) x0_hat + sqrt(1 - abar_{t'}) eps_hat``, where t' is the next
    timestep of the grid (abar = 1 after the last). Only the initial noise is random.
    ``clip_x0`` (default 5.0, standardised units; None disables) clamps x0_hat, and ε̂ is
    recomputed from the clamped value (see :class:`DDPMSampler`).
    """

    def __init__(self, schedule: NoiseSchedule, steps: int = 50, clip_x0: float | None = 5.0):
        self.schedule = schedule
        self.clip_x0 = clip_x0
        self.steps = int(steps)
        self.timesteps = respaced_timesteps(schedule.steps, self.steps)

    @torch.no_grad()
    def sample(
        self,
        eps_fn: EpsFn,
        shape,
        *,
        generator=None,
        seed=None,
        dtype=torch.float32,
        return_trace: bool = False,
    ):
        """Generate x_0 of ``shape``; see :meth:`DDPMSampler.sample`."""
        gen = _as_generator(generator, seed)
        x = torch.randn(shape, generator=gen, dtype=dtype)
        sched = self.schedule
        trace = []
        for i in range(self.steps - 1, -1, -1):
            t = int(self.timesteps[i])
            u = torch.full((shape[0],), t / sched.steps, dtype=torch.float32)
            eps = eps_fn(x, u).to(dtype)
            ab = float(sched.alpha_bar[t - 1])
            ab_next = float(sched.alpha_bar[int(self.timesteps[i - 1]) - 1]) if i > 0 else 1.0
            x0 = (x - math.sqrt(1 - ab) * eps) / math.sqrt(ab)
            if self.clip_x0 is not None:
                x0 = x0.clamp(-self.clip_x0, self.clip_x0)
                eps = (x - math.sqrt(ab) * x0) / math.sqrt(1 - ab)
            x = math.sqrt(ab_next) * x0 + math.sqrt(1 - ab_next) * eps
            if return_trace:
                trace.append(x.clone())
        return (x, trace) if return_trace else x
