"""Cosine noise schedule and the reverse-diffusion solvers: DDPM (ancestral, optionally
respaced), DDIM (η ≥ 0) and DPM-Solver++(2M) (deterministic ODE, or its SDE variant).

The forward process is ``q(x_t | x_0) = N(sqrt(abar_t) x_0, (1 - abar_t) I)`` with the cosine
schedule of Nichol & Dhariwal (2021): ``abar(u) = f(u) / f(0)``, ``f(u) = cos²((u + s) /
(1 + s) · π/2)``, ``u = t / T``, offset ``s = 0.008``, and ``beta_t = 1 - abar_t / abar_{t-1}``
clipped at 0.999. Everything is computed in float64 and stored as buffers.

Continuous time
---------------
The denoiser is conditioned on ``u = t / T`` (a fraction in (0, 1]), not on the integer step.
A schedule with fewer steps is then a coarser discretisation of the *same* noise levels, so a
model trained while the step curriculum (100 → 200, see :mod:`diffusion.train`) was at 100 steps
is valid for 200 and vice versa; and the solvers can respace a T-step schedule to any number
of steps ≤ T (Nichol & Dhariwal's respacing: ``beta'_i = 1 - abar_{S_i} / abar_{S_{i-1}}``).

References
----------
Ho, Jain, Abbeel (2020), *Denoising diffusion probabilistic models*.
Nichol, Dhariwal (2021), *Improved denoising diffusion probabilistic models*.
Song, Meng, Ermon (2021), *Denoising diffusion implicit models*.
Lu, Zhou, Bao, Chen, Li, Zhu (2022), *DPM-Solver++: fast solver for guided sampling of
diffusion probabilistic models* (arXiv:2211.01095).

Which solver is which
---------------------
* :class:`DDPMSolver` — ancestral, **stochastic**; with ``steps < T`` the respaced chain of
  Nichol & Dhariwal (Sec. 4).
* :class:`DDIMSolver` — η = 0: **deterministic** given x_T; η > 0: stochastic (η = 1 is the
  respaced DDPM chain with the posterior variance).
* :class:`DPMSolver` — DPM-Solver++(2M), multistep, x0 (data) prediction:
  **deterministic** ODE solver; ``stochastic=True``: SDE-DPM-Solver++(2M), stochastic.

All of them clamp the x0 prediction to ±``clip_x0`` (standardised units) the same way. (The
earlier names ``DDPMSampler``, ``DDIMSampler`` and ``DPMSolverSampler`` still work, with a
DeprecationWarning: ``svo_infer``'s samplers are its MCMC samplers.)
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from torch import nn

from ._deprecated import module_getattr

__all__ = [
    "cosine_alpha_bar",
    "NoiseSchedule",
    "DDPMSolver",
    "DDIMSolver",
    "DPMSolver",
    "respaced_timesteps",
    "timestep_grid",
    "SPACINGS",
]

SPACINGS = ("time", "logsnr")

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
    """``num`` timesteps of a ``steps``-step schedule, evenly spaced, ascending, ending at T.

    ``round(i T / num)`` for i = 1..num ("trailing" spacing: t = T, pure noise, is always
    the first reverse step; the smallest kept step is ≈ T/num). ``num = T`` gives 1..T.
    """
    if not 1 <= int(num) <= int(steps):
        raise ValueError(f"number of sampling steps must be in 1..{steps}, found {num}")
    ts = torch.linspace(0, steps, int(num) + 1, dtype=torch.float64)[1:].round().long()
    return ts


def _strictly_increasing(ts: torch.Tensor, steps: int) -> torch.Tensor:
    """Integers in 1..steps made strictly increasing with the fewest moves (len ≤ steps)."""
    ts = ts.clone()
    n = len(ts)
    ts[0] = max(int(ts[0]), 1)
    for i in range(1, n):
        ts[i] = max(int(ts[i]), int(ts[i - 1]) + 1)
    ts[-1] = min(int(ts[-1]), steps)
    for i in range(n - 2, -1, -1):
        ts[i] = min(int(ts[i]), int(ts[i + 1]) - 1)
    return ts


def timestep_grid(schedule: NoiseSchedule, num: int, spacing: str = "time") -> torch.Tensor:
    """The ``num`` kept timesteps (ascending ints in 1..T, always ending at T) of a solver.

    ``spacing``:

    * ``"time"`` — :func:`respaced_timesteps` (uniform in t).
    * ``"logsnr"`` — t = T, plus ``num − 1`` steps uniform in the half log-SNR
      λ_t = log(sqrt(abar_t) / sqrt(1 − abar_t)) between λ_{T−1} and λ_1 (DPM-Solver's
      recommended spacing), rounded to the nearest integer t and made distinct. The span
      λ_T … λ_{T−1} is left out: the clipped last cosine step (beta_T = 0.999) alone covers
      ~3.4 of λ's ~13, and no integer t lies inside it.

    ``num = T`` gives 1..T for either spacing.
    """
    steps = schedule.steps
    if spacing not in SPACINGS:
        raise ValueError(f"spacing must be one of {SPACINGS}, found {spacing!r}")
    if spacing == "time" or int(num) in (1, steps):
        return respaced_timesteps(steps, num)
    if not 1 <= int(num) <= int(steps):
        raise ValueError(f"number of sampling steps must be in 1..{steps}, found {num}")
    ab = schedule.alpha_bar
    lam = 0.5 * (ab.log() - (1 - ab).log())  # (T,), decreasing in t
    target = torch.linspace(float(lam[0]), float(lam[steps - 2]), int(num) - 1, dtype=torch.float64)
    nearest = (lam[None, : steps - 1] - target[:, None]).abs().argmin(1) + 1  # ascending t
    ts = torch.cat([nearest, torch.tensor([steps])])
    return _strictly_increasing(ts, steps)


def _as_generator(generator, seed):
    if generator is None and seed is not None:
        generator = torch.Generator().manual_seed(int(seed))
    return generator


def _initial_noise(shape, gen, dtype, x_init):
    if x_init is None:
        return torch.randn(shape, generator=gen, dtype=dtype)
    if tuple(x_init.shape) != tuple(shape):
        raise ValueError(f"x_init has shape {tuple(x_init.shape)}, expected {tuple(shape)}")
    return x_init.to(dtype).clone()


class DDPMSolver:
    """Ancestral sampling (Ho et al.; the paper's Algorithm 1), optionally respaced. Stochastic.

    Parameters
    ----------
    schedule : NoiseSchedule
        The model's T-step schedule.
    steps : int, optional
        Number of reverse steps (≤ T); default T. Fewer steps use the respaced schedule of
        Nichol & Dhariwal (2021, Sec. 4): keep the timesteps S = :func:`timestep_grid`,
        ``beta'_i = 1 − abar_{S_i} / abar_{S_{i−1}}`` (abar_{S_0} = 1), i.e. the same noise
        levels on a coarser grid, and sample ancestrally with those betas; this is how the
        "120 vs 200 steps" ablation is run. With steps = T it is exactly the T-step chain.
    variance : {"beta", "posterior"}, default "beta"
        sigma_i² = beta'_i (the paper's ``delta_t``) or the posterior variance
        beta-tilde'_i = beta'_i (1 − abar_{S_{i−1}}) / (1 − abar_{S_i}) of the respaced chain
        (the smaller of the two; they differ most at few steps).
        As in Ho et al., no noise is added at the last step (t = S_1 → x_0).
    clip_x0 : float or None, default 5.0
        The step is computed as the posterior mean of q(x_{t'} | x_t, x̂_0) with
        x̂_0 = (x_t − sqrt(1 − abar_t) ε̂) / sqrt(abar_t) clamped to ±clip_x0 (standardised
        units). Without clamping this is exactly the paper's drift
        (x_t − beta_t / sqrt(1 − abar_t) ε̂) / sqrt(alpha_t); the clamp matters only at the
        first steps, where beta_T = 0.999 makes 1/sqrt(alpha_T) ≈ 32 amplify ε̂'s error.
        None disables it.
    spacing : {"time", "logsnr"}, default "time"
        Which timesteps are kept when steps < T (:func:`timestep_grid`).

    Attributes: ``timesteps`` (steps,) ascending ints; ``betas``, ``alpha_bar``,
    ``alpha_bar_prev`` (steps,) float64 of the respaced chain (index i ↔ timestep S_{i+1}).
    """

    stochastic = True

    def __init__(
        self,
        schedule: NoiseSchedule,
        steps: int | None = None,
        variance: str = "beta",
        clip_x0: float | None = 5.0,
        spacing: str = "time",
    ):
        if variance not in ("beta", "posterior"):
            raise ValueError(f"variance must be 'beta' or 'posterior', found {variance!r}")
        self.schedule = schedule
        self.steps = int(steps or schedule.steps)
        self.variance = variance
        self.clip_x0 = clip_x0
        self.spacing = spacing
        self.timesteps = timestep_grid(schedule, self.steps, spacing)
        if self.steps == schedule.steps:  # every step kept: the T-step chain itself
            self.betas = schedule.betas.clone()
            self.alpha_bar = schedule.alpha_bar.clone()
            self.alpha_bar_prev = schedule.alpha_bar_prev.clone()
        else:
            # no clip at max_beta here: the respaced chain must keep abar at the kept steps
            # (the first respaced beta' is ~1 - 6e-8/abar_{S_{n-1}}, above 0.999)
            ab = schedule.alpha_bar[self.timesteps - 1]
            ab_prev = torch.cat([ab.new_ones(1), ab[:-1]])
            self.betas = 1 - ab / ab_prev
            self.alpha_bar, self.alpha_bar_prev = ab, ab_prev

    @property
    def posterior_variance(self) -> torch.Tensor:
        """beta-tilde' of the respaced chain, (steps,) float64."""
        return self.betas * (1 - self.alpha_bar_prev) / (1 - self.alpha_bar)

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
        x_init: torch.Tensor | None = None,
    ):
        """Generate x_0 of ``shape`` (B, ...) from x_T ~ N(0, I), in the model's standardised
        units; ``eps_fn(x_t, u)`` gets x_t of ``shape`` and u = t/T of shape (B,).

        Returns x_0, or (x_0, trace) with ``trace`` the list of x_t after each step. Random
        numbers: x_T first (unless ``x_init``, a given x_T of ``shape``, is passed), then one
        normal draw of ``shape`` per step except the last.
        """
        gen = _as_generator(generator, seed)
        x = _initial_noise(shape, gen, dtype, x_init)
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


class DDIMSolver:
    """DDIM sampling (Song et al. 2021, eq. 12) on ``steps`` ≤ T kept timesteps.

    With x̂_0 = (x_t − sqrt(1 − abar_t) ε̂) / sqrt(abar_t) (clamped to ±clip_x0, ε̂ then
    recomputed from the clamped value, as in :class:`DDPMSolver`) and t' the next kept
    timestep (abar_{t'} = 1 after the last)::

        x_{t'} = sqrt(abar_{t'}) x̂_0 + sqrt(1 − abar_{t'} − σ²) ε̂ + σ z,
        σ² = η² (1 − abar_{t'}) / (1 − abar_t) · (1 − abar_t / abar_{t'}).

    η = 0 (default) is deterministic given x_T (only the initial noise is random). η = 1 makes
    σ² the posterior variance of the respaced chain: then it is the same chain as
    ``DDPMSolver(schedule, steps, variance="posterior")`` (and draws its random numbers in the
    same order, so with the same generator the samples agree to rounding). σ = 0 at the last
    step.

    Parameters
    ----------
    schedule : NoiseSchedule
    steps : int, default 50
    clip_x0 : float or None, default 5.0
    eta : float, default 0.0
        η ≥ 0; 0 deterministic, > 0 stochastic.
    spacing : {"time", "logsnr"}, default "time"
        :func:`timestep_grid` (the default keeps t = T, T − T/steps, …, ≈ T/steps).
    """

    def __init__(
        self,
        schedule: NoiseSchedule,
        steps: int = 50,
        clip_x0: float | None = 5.0,
        eta: float = 0.0,
        spacing: str = "time",
    ):
        if eta < 0:
            raise ValueError(f"eta must be >= 0, found {eta}")
        self.schedule = schedule
        self.clip_x0 = clip_x0
        self.steps = int(steps)
        self.eta = float(eta)
        self.spacing = spacing
        self.timesteps = timestep_grid(schedule, self.steps, spacing)

    @property
    def stochastic(self) -> bool:
        return self.eta > 0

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
        x_init: torch.Tensor | None = None,
    ):
        """Generate x_0 of ``shape``; see :meth:`DDPMSolver.sample`."""
        gen = _as_generator(generator, seed)
        x = _initial_noise(shape, gen, dtype, x_init)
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
            var = 0.0
            if self.eta > 0 and i > 0:
                var = self.eta**2 * (1 - ab_next) / (1 - ab) * (1 - ab / ab_next)
                var = min(var, 1 - ab_next)
            x = math.sqrt(ab_next) * x0 + math.sqrt(1 - ab_next - var) * eps
            if var > 0:
                x = x + math.sqrt(var) * torch.randn(shape, generator=gen, dtype=dtype)
            if return_trace:
                trace.append(x.clone())
        return (x, trace) if return_trace else x


class DPMSolver:
    """DPM-Solver++ (Lu et al. 2022) in data (x0) prediction form, multistep, on kept steps.

    With α_t = sqrt(abar_t), σ_t = sqrt(1 − abar_t), λ_t = log(α_t / σ_t), a step from s to
    the next kept timestep t (h = λ_t − λ_s > 0) uses the clamped x0 prediction D_s = x̂_0(x_s)
    and, from the second step on (order 2), the previous one D_r (h_r = λ_s − λ_r,
    ρ = h_r / h)::

        D   = (1 + 1/(2ρ)) D_s − 1/(2ρ) D_r              (order 1: D = D_s)
        ODE (Lu et al. Alg. 2, "2M"):  x_t = (σ_t/σ_s) x_s − α_t (e^{−h} − 1) D
        SDE (SDE-DPM-Solver++(2M), the SDE counterpart of Lu et al.'s solver, midpoint form as
        in diffusers' "sde-dpmsolver++" / k-diffusion's dpmpp_2m_sde with η = 1):
              x_t = (σ_t/σ_s) e^{−h} x_s + α_t (1 − e^{−2h}) D + σ_t sqrt(1 − e^{−2h}) z

    The last step goes to abar = 1 (σ = 0, h = ∞) and is first order, i.e. returns D of the
    smallest kept timestep, as DDIM does. Order 1 is exactly DDIM (η = 0) for the ODE and the
    respaced DDPM chain with the posterior variance (= DDIM η = 1) for the SDE, with random
    numbers drawn in the same order.

    Parameters
    ----------
    schedule : NoiseSchedule
    steps : int, default 20
        Model evaluations (kept timesteps, ≤ T).
    order : {1, 2}, default 2
    clip_x0 : float or None, default 5.0
        Clamp of every D_s (standardised units), as in :class:`DDPMSolver`.
    spacing : {"time", "logsnr"}, default "time"
        :func:`timestep_grid`.
    stochastic : bool, default False
        False: the deterministic ODE solver (only x_T is random). True: the SDE variant.
    """

    def __init__(
        self,
        schedule: NoiseSchedule,
        steps: int = 20,
        order: int = 2,
        clip_x0: float | None = 5.0,
        spacing: str = "time",
        stochastic: bool = False,
    ):
        if order not in (1, 2):
            raise ValueError(f"order must be 1 or 2, found {order}")
        self.schedule = schedule
        self.steps = int(steps)
        self.order = int(order)
        self.clip_x0 = clip_x0
        self.spacing = spacing
        self.stochastic = bool(stochastic)
        self.timesteps = timestep_grid(schedule, self.steps, spacing)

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
        x_init: torch.Tensor | None = None,
    ):
        """Generate x_0 of ``shape``; see :meth:`DDPMSolver.sample`."""
        gen = _as_generator(generator, seed)
        x = _initial_noise(shape, gen, dtype, x_init)
        sched = self.schedule
        trace = []
        d_prev = h_prev = None
        for i in range(self.steps - 1, -1, -1):
            t = int(self.timesteps[i])
            u = torch.full((shape[0],), t / sched.steps, dtype=torch.float32)
            eps = eps_fn(x, u).to(dtype)
            ab = float(sched.alpha_bar[t - 1])
            a_s, s_s = math.sqrt(ab), math.sqrt(1 - ab)
            d = (x - s_s * eps) / a_s
            if self.clip_x0 is not None:
                d = d.clamp(-self.clip_x0, self.clip_x0)
            if i == 0:  # to abar = 1: sigma_t = 0, h = inf, first order
                x = d
            else:
                ab_t = float(sched.alpha_bar[int(self.timesteps[i - 1]) - 1])
                a_t, s_t = math.sqrt(ab_t), math.sqrt(1 - ab_t)
                h = math.log(a_t / s_t) - math.log(a_s / s_s)
                dd = d
                if self.order == 2 and d_prev is not None:
                    r = h_prev / h
                    dd = (1 + 0.5 / r) * d - (0.5 / r) * d_prev
                if self.stochastic:
                    x = (
                        (s_t / s_s * math.exp(-h)) * x
                        + (a_t * -math.expm1(-2 * h)) * dd
                        + (s_t * math.sqrt(-math.expm1(-2 * h)))
                        * torch.randn(shape, generator=gen, dtype=dtype)
                    )
                else:
                    x = (s_t / s_s) * x - (a_t * math.expm1(-h)) * dd
                d_prev, h_prev = d, h
            if return_trace:
                trace.append(x.clone())
        return (x, trace) if return_trace else x


__getattr__ = module_getattr(
    "diffusion.schedule",
    {
        "DDPMSampler": ("DDPMSolver", lambda: DDPMSolver),
        "DDIMSampler": ("DDIMSolver", lambda: DDIMSolver),
        "DPMSolverSampler": ("DPMSolver", lambda: DPMSolver),
    },
)
