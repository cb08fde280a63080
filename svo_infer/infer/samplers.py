"""Sampler configurations, in the style of Pyro's ``MCMC(kernel)``: each owns its options, their
checks, its warm start and its entry in a batch manifest.

=================  ===========================================================================
``Grid()``         The exact posterior by quadrature on an adaptive grid (default for the
                   one-dimensional model); draws by inverse CDF, independent by construction.
``HMC()``          Batched HMC on α with reflection at the support's bounds, a mass from the
                   grid posterior, a quarter-period trajectory cap — **and** after every HMC
                   transition an independence Metropolis–Hastings step whose proposal is the
                   grid posterior itself (``mode_jumps=True``). Measured: that jump is accepted
                   on about 97 % of iterations and, after warm-up, the step size sits at its
                   cap on every window, so the draws come mostly from the grid posterior and
                   the dual-averaging rule is overridden. It is exact (both kernels leave the
                   posterior invariant), not the paper's sampler.
``PaperHMC()``     The paper's sampler as the paper describes it: HMC with a fixed number of
                   leapfrog steps (10), step size adapted by dual averaging from 1.0 toward
                   acceptance 0.65 over 200 warm-up iterations, 200 draws, in Pyro's
                   unconstrained space, unit mass, no quadrature, no cap, no jumps. On bimodal
                   windows (α and −α, or α and π − α, weigh a reward group alike) its chains
                   stay in the mode they start in; R-hat across 4 overdispersed chains flags it.
``NUTS()``         Pyro's NUTS on the same Pyro model (the reference MCMC), one run per window
                   or one plate, chains one after another in this process.
=================  ===========================================================================

A string is accepted wherever a sampler is: ``"grid"``, ``"hmc"``, ``"paper-hmc"``, ``"nuts"``
give the defaults (:func:`as_sampler`).

Restricted supports: with ``LikelihoodSpec(indefinite="restrict")`` (the default) a window may have
α where the MaxEnt law does not exist (likelihood 0, log-likelihood −inf). ``Grid`` handles them
exactly (zero density there); ``HMC``, ``PaperHMC`` and ``NUTS`` need a finite potential on the
whole prior support and raise a ``ValueError`` naming those windows (use ``Grid`` for them, or
``indefinite="floor"`` for the previous finite, floored likelihood).
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from dataclasses import InitVar, dataclass
from typing import ClassVar

import numpy as np
import pyro
import torch
from tqdm.auto import tqdm

from svo_infer.infer.grid import grid_draws, grid_posterior
from svo_infer.infer.hmc import BatchedHMC, IndependenceProposal, quadrature_inverse_mass
from svo_infer.infer.pyro_model import (
    BoundedSVOPotential,
    SVOPotential,
    svo_model,
    svo_rational_model,
)
from svo_infer.model.distributions import TruncatedNormal
from svo_infer.model.likelihood.nuisance import psd_cholesky

__all__ = ["Sampler", "Grid", "HMC", "PaperHMC", "NUTS", "SAMPLERS", "as_sampler", "make_sampler", "SamplerOutput"]


@dataclass
class SamplerOutput:
    """What a sampler returns: draws (C, S, N) [rad], per-draw ``sample_stats`` (C, S, N),
    per-window ``extra`` diagnostics (N,), optional exact moments and grid."""

    draws: np.ndarray
    sample_stats: dict
    extra: dict
    exact_moments: tuple | None = None
    grid: tuple | None = None
    variables: dict = dataclasses.field(default_factory=dict)


def _with_beta(out: SamplerOutput, loglik, seed: int) -> SamplerOutput:
    """Add exact draws of the rationality β | α (Gamma, closed form) to α draws of the
    β-marginal, when the likelihood infers β, and of the integrated nuisance parameters
    ν | α, β (Gaussian, closed form; ``desired_speed`` [m/s], ``progress``): together they are
    draws of the joint posterior."""
    C, S, N = out.draws.shape
    alpha = torch.as_tensor(out.draws).reshape(C * S, N)
    rng = np.random.default_rng([int(seed), 20_261_216])
    if getattr(loglik, "rationality", None) is not None and "beta" not in out.variables:
        shape, rate = loglik.beta_conditional(alpha)
        shape = np.broadcast_to(np.asarray(shape, dtype=np.float64), (C * S, N))
        beta = rng.gamma(shape, 1.0 / rate.numpy())
        out.variables["beta"] = beta.reshape(C, S, N)
    parts = loglik.parts() if hasattr(loglik, "parts") else None
    nu = None if parts is None else parts.nuisance
    if nu is not None and not all(n in out.variables for n in nu.names):
        mean, V = nu.posterior(alpha)  # (CS, N, m), (CS, N, m, m) per unit β
        beta = out.variables.get("beta")
        b = 1.0 if beta is None else torch.as_tensor(beta.reshape(C * S, N))[..., None, None]
        cov = V / b
        L = psd_cholesky(0.5 * (cov + cov.transpose(-1, -2)))  # (nearly singular next to a support edge)
        z = torch.as_tensor(np.random.default_rng([int(seed), 20_261_222]).standard_normal(mean.shape))
        draw = (mean + (L * z[..., None, :]).sum(-1)).numpy()
        for j, name in enumerate(nu.names):
            out.variables[name] = draw[..., j].reshape(C, S, N)
    return out


def _refuse_restricted(loglik, sampler: str) -> None:
    """MCMC samplers need a finite log-likelihood on the whole prior support: refuse windows
    whose support is restricted (``LikelihoodSpec(indefinite="restrict")`` found α where the
    MaxEnt law does not exist), naming them. The exact grid handles them (zero density there)."""
    restricted = getattr(loglik, "restricted", None)
    if restricted is None:
        return
    bad = np.flatnonzero(np.asarray(restricted))
    if len(bad):
        rep = loglik.support_report()["support_excluded"]
        names = ", ".join(f"{int(i)} ({100 * rep[i]:.0f} % excluded)" for i in bad[:8])
        raise ValueError(
            f"{sampler}: {len(bad)} window(s) have a restricted support — α where −H(α) is not positive definite, "
            f"so the MaxEnt law does not exist and the likelihood is 0 — and {sampler} needs a finite "
            f"log-likelihood over the whole prior support: windows {names}. Use sampler=Grid() (exact on a "
            f"restricted support), or LikelihoodSpec(indefinite='floor') for the previous finite, floored likelihood")


def _positive_int(name, value, minimum=1):
    if int(value) != value or int(value) < minimum:
        raise ValueError(f"{name} must be an integer ≥ {minimum}, found {value!r}")


@dataclass(frozen=True, eq=False)
class Sampler:
    """Base class: ``num_chains × num_samples`` draws per window; ``init`` (N,) optional start."""

    name: ClassVar[str] = ""
    mcmc: ClassVar[bool] = True

    def replace(self, **changes) -> Sampler:
        """A copy with some options changed."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        """JSON-serialisable configuration (batch manifests, NetCDF attrs); ``init`` left out."""
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "init"}
        return {"sampler": self.name, **d}

    @classmethod
    def from_dict(cls, d: dict) -> Sampler:
        """Inverse of :meth:`to_dict`."""
        d = dict(d)
        name = d.pop("sampler")
        if name not in SAMPLERS:
            raise ValueError(f"unknown sampler {name!r}; known: {tuple(SAMPLERS)}")
        return SAMPLERS[name](**d)

    def with_init(self, init) -> Sampler:
        """The same sampler with chains started near ``init`` (N,) [rad] (ignored by Grid)."""
        return self

    def warm_start(self, posterior) -> Sampler:
        """The sampler for the next step of a recursive sequential update, warm-started from
        this step's :class:`~svo_infer.infer.posterior.Posterior` (default: unchanged)."""
        return self

    def run(self, loglik, prior: TruncatedNormal, *, seed: int = 0, progress: bool = True,
            temper=1.0) -> SamplerOutput:  # pragma: no cover - abstract
        """Draws from ``p(α) L(α)^temper`` for N windows.

        loglik : a :class:`~svo_infer.model.likelihood.WindowLikelihood` (or any callable
            ``alpha (..., N), with_grad -> ll[, dll]``); prior : TruncatedNormal (N,).
        """
        raise NotImplementedError


@dataclass(frozen=True, eq=False)
class Grid(Sampler):
    """Exact quadrature (``grid_size`` points per stage, see :func:`svo_infer.infer.grid.grid_posterior`);
    ``num_chains × num_samples`` independent inverse-CDF draws per window. The one sampler that
    accepts a restricted support (``LikelihoodSpec(indefinite="restrict")``): the density is 0
    where the likelihood is; HMC, PaperHMC and NUTS refuse such windows with a ValueError."""

    grid_size: int = 512
    num_chains: int = 4
    num_samples: int = 200
    size: InitVar[int | None] = None  # deprecated name of grid_size
    name: ClassVar[str] = "grid"
    mcmc: ClassVar[bool] = False

    def __post_init__(self, size=None):
        if size is not None:
            warnings.warn("Grid(size=...) is deprecated; use Grid(grid_size=...)", DeprecationWarning, stacklevel=3)
            object.__setattr__(self, "grid_size", size)
        _positive_int("Grid: grid_size", self.grid_size, 8)
        _positive_int("Grid: num_chains", self.num_chains)
        _positive_int("Grid: num_samples", self.num_samples)

    def run(self, loglik, prior, *, seed=0, progress=True, temper=1.0):
        gen = torch.Generator().manual_seed(int(seed))
        C, S = int(self.num_chains), int(self.num_samples)
        grid, dens, mean, sd = grid_posterior(loglik, prior, self.grid_size, temper)
        draws = grid_draws(grid, dens, C * S, gen).T.reshape(C, S, -1)
        out = SamplerOutput(draws.numpy(), {}, {}, (mean.numpy(), sd.numpy()), (grid.numpy(), dens.numpy()))
        return _with_beta(out, loglik, seed)


@dataclass(frozen=True, eq=False)
class HMC(Sampler):
    """Batched HMC for many windows and chains in lockstep (each its own step size and
    accept/reject), with options beyond the paper's sampler (module docstring).

    Parameters
    ----------
    num_warmup, num_samples, num_chains : 200, 200, 4.
    num_steps : leapfrog steps per iteration (fixed; 10).
    step_size : initial step size (1.0), adapted by dual averaging toward ``target_accept``.
    target_accept : 0.65.
    mass : ``"quadrature"`` (the posterior variance by quadrature, or the inverse mean
        curvature where that is under half of it — :func:`svo_infer.infer.hmc.quadrature_inverse_mass`),
        ``"welford"`` (Stan-style adaptation over warm-up windows) or ``"unit"``.
    mode_jumps : after each transition, an independence MH step proposing from the grid
        posterior (mixed 5 % with a uniform); accepted ≈ 97 % of the time on real windows.
    max_trajectory : cap on ``num_steps · ε`` in mass-whitened units after warm-up (π/2, a
        quarter period); None keeps the dual-averaging step size.
    jitter : each iteration's step size is drawn from ε (1 ± jitter).
    space : ``"bounded"`` (α with reflective leapfrog) or ``"unconstrained"`` (Pyro's
        logit transform with its log-Jacobian).
    num_warmup_next : warm-up of a warm-started recursive step (default ``max(50, num_warmup // 4)``).
    init : (N,) start of the chains [rad] (jittered); default uniform over 2–98 % of the support.
    """

    num_warmup: int = 200
    num_samples: int = 200
    num_chains: int = 4
    num_steps: int = 10
    step_size: float = 1.0
    target_accept: float = 0.65
    mass: str = "quadrature"
    mode_jumps: bool = True
    max_trajectory: float | None = math.pi / 2
    jitter: float = 0.3
    space: str = "bounded"
    num_warmup_next: int | None = None
    init: object = None
    name: ClassVar[str] = "hmc"

    def __post_init__(self):
        cls = type(self).__name__
        _positive_int(f"{cls}: num_warmup", self.num_warmup, 0)
        _positive_int(f"{cls}: num_samples", self.num_samples)
        _positive_int(f"{cls}: num_chains", self.num_chains)
        _positive_int(f"{cls}: num_steps", self.num_steps)
        if not float(self.step_size) > 0:
            raise ValueError(f"{cls}: step_size must be > 0, found {self.step_size!r}")
        if not 0.0 < float(self.target_accept) < 1.0:
            raise ValueError(f"{cls}: target_accept must be in (0, 1), found {self.target_accept!r}")
        if self.mass not in ("quadrature", "welford", "unit"):
            raise ValueError(f"{cls}: mass must be 'quadrature', 'welford' or 'unit', found {self.mass!r}")
        if self.space not in ("bounded", "unconstrained"):
            raise ValueError(f"{cls}: space must be 'bounded' or 'unconstrained', found {self.space!r}")
        if self.mode_jumps and self.space != "bounded":
            raise ValueError(f"{cls}: mode_jumps needs space='bounded'")
        if not 0.0 <= float(self.jitter) < 1.0:
            raise ValueError(f"{cls}: jitter must be in [0, 1), found {self.jitter!r}")
        if self.max_trajectory is not None and not float(self.max_trajectory) > 0:
            raise ValueError(f"{cls}: max_trajectory must be > 0 or None, found {self.max_trajectory!r}")
        if self.num_warmup_next is not None:
            _positive_int(f"{cls}: num_warmup_next", self.num_warmup_next, 0)

    def with_init(self, init):
        return self.replace(init=None if init is None else torch.as_tensor(init, dtype=torch.float64))

    def warm_start(self, posterior):
        """Start at the previous posterior mean, with its final adapted step size (median over
        windows and chains) and a shorter warm-up."""
        W = self.num_warmup_next if self.num_warmup_next is not None else max(50, int(self.num_warmup) // 4)
        step = posterior.sample_stats.get("step_size")
        eps = float(np.median(step[:, -1])) if step is not None else self.step_size
        return self.replace(init=torch.as_tensor(posterior.mean), num_warmup=W, step_size=eps)

    def run(self, loglik, prior, *, seed=0, progress=True, temper=1.0):
        _refuse_restricted(loglik, type(self).__name__)
        gen = torch.Generator().manual_seed(int(seed))
        C, S = int(self.num_chains), int(self.num_samples)
        N = prior.batch_shape[0]
        interp = loglik.interpolant() if hasattr(loglik, "interpolant") else loglik
        transform = SVOPotential(interp, prior, temper)
        if self.init is None:  # overdispersed: uniform over 2 %–98 % of the support
            a0 = prior.low + (prior.high - prior.low) * (0.02 + 0.96 * torch.rand(C, N, dtype=torch.float64,
                                                                                   generator=gen))
            z0 = transform.unconstrain(a0)
        else:
            z0 = transform.unconstrain(torch.as_tensor(self.init, dtype=torch.float64).expand(C, N))
            z0 = z0 + 0.1 * torch.randn(C, N, dtype=torch.float64, generator=gen)
        kw = dict(num_steps=self.num_steps, step_size=self.step_size, target_accept=self.target_accept,
                  adapt_mass=self.mass == "welford", jitter=self.jitter, max_trajectory=self.max_trajectory)
        if self.space == "bounded":
            potential = BoundedSVOPotential(interp, prior, temper)
            z0 = transform.alpha(z0)
            sampler = BatchedHMC(potential, bounds=(prior.low, prior.high), **kw)
        else:
            sampler = BatchedHMC(transform, **kw)
        inv_mass, jumps = None, None
        if self.mass == "quadrature" or self.mode_jumps:
            grid, dens, _, _ = grid_posterior(interp, prior, 256, temper)
        if self.mass == "quadrature":
            z = None if self.space == "bounded" else transform.unconstrain(grid.T).T
            inv_mass = quadrature_inverse_mass(grid, dens, z, curvature_rule=self.space == "bounded")
        if self.mode_jumps:
            jumps = IndependenceProposal(grid, dens, prior.low, prior.high)
        bar = tqdm(total=int(self.num_warmup) + S, desc=f"{self.name.upper()} {N} windows × {C} chains",
                   disable=not progress, leave=False)
        res = sampler.run(z0, int(self.num_warmup), S, generator=gen, progress=bar, inv_mass=inv_mass,
                          jumps=jumps)
        bar.close()
        draws = res.z if self.space == "bounded" else transform.alpha(res.z)
        stats = {"accept_prob": res.accept_prob.numpy(), "diverging": res.diverging.numpy(),
                 "energy": res.energy.numpy(), "step_size": res.step_size.numpy(),
                 "n_steps": np.full(res.z.shape, res.num_steps)}
        extra = {"warmup_divergences": res.warmup_divergences.sum(0).numpy()}
        if self.mode_jumps:
            extra["mode_jumps"] = res.jumps.sum(0).numpy()
        # with a rationality prior: HMC on α's β-marginal, then β from its exact conditional
        return _with_beta(SamplerOutput(draws.numpy(), stats, extra), loglik, seed)


@dataclass(frozen=True, eq=False)
class PaperHMC(HMC):
    """The paper's HMC (Sec. "Bayesian IRL", Table of hyper-parameters): 10 fixed leapfrog
    steps, step size adapted by dual averaging from 1.0 toward acceptance 0.65 during 200
    warm-up iterations, 200 draws; in Pyro's unconstrained space with unit mass; no quadrature
    mass, no trajectory cap, no step-size jitter, no mode jumps. Kept to reproduce the paper;
    it cannot cross between the separated modes SVO posteriors often have (see docs/model.md)."""

    mass: str = "unit"
    mode_jumps: bool = False
    max_trajectory: float | None = None
    jitter: float = 0.0
    space: str = "unconstrained"
    name: ClassVar[str] = "paper-hmc"


@dataclass(frozen=True, eq=False)
class NUTS(Sampler):
    """Pyro's NUTS on :func:`svo_infer.infer.pyro_model.svo_model` (the reference MCMC).

    Parameters
    ----------
    num_warmup, num_samples, num_chains : 200, 200, 4 (chains one after another, in-process).
    target_accept : 0.8.
    plate : one NUTS run over all windows (one plate) instead of one run per window.
    init : (N,) start of every chain [rad], spread by ±5 % of the support (default: Pyro's,
        uniform in unconstrained (−2, 2)).
    """

    num_warmup: int = 200
    num_samples: int = 200
    num_chains: int = 4
    target_accept: float = 0.8
    plate: bool = False
    init: object = None
    name: ClassVar[str] = "nuts"

    def __post_init__(self):
        _positive_int("NUTS: num_warmup", self.num_warmup, 0)
        _positive_int("NUTS: num_samples", self.num_samples)
        _positive_int("NUTS: num_chains", self.num_chains)
        if not 0.0 < float(self.target_accept) < 1.0:
            raise ValueError(f"NUTS: target_accept must be in (0, 1), found {self.target_accept!r}")

    def with_init(self, init):
        return self.replace(init=None if init is None else torch.as_tensor(init, dtype=torch.float64))

    def warm_start(self, posterior):
        return self.with_init(posterior.mean)

    def run(self, loglik, prior, *, seed=0, progress=True, temper=1.0):
        from pyro.infer import MCMC
        from pyro.infer import NUTS as PyroNUTS
        from pyro.infer.autoguide.initialization import init_to_value

        _refuse_restricted(loglik, "NUTS")
        rational = getattr(loglik, "rationality", None) is not None
        if rational and not (torch.is_tensor(temper) or float(temper) == 1.0):
            raise ValueError("NUTS: a tempered likelihood with a rationality prior is not supported")
        interp = loglik.interpolant() if hasattr(loglik, "interpolant") else loglik
        parts = loglik.parts() if rational else None
        N = prior.batch_shape[0]
        C, S, W = int(self.num_chains), int(self.num_samples), int(self.num_warmup)
        draws = np.empty((C, S, N))
        beta = np.empty((C, S, N)) if rational else None
        diverging = np.zeros((C, S, N), dtype=bool)
        groups = [np.arange(N)] if self.plate else [np.array([n]) for n in range(N)]
        bar = tqdm(total=len(groups) * C, desc="NUTS runs", disable=not progress, leave=False)
        for sel in groups:
            idx = torch.as_tensor(sel)
            sub_prior = TruncatedNormal(prior.loc[sel], prior.scale[sel], prior.low[sel], prior.high[sel])
            if rational:  # both sites: α and β
                model = svo_rational_model
                args = (parts.subset(idx), sub_prior, loglik.rationality, len(sel))
            else:
                sub = interp[idx]
                t = temper if not torch.is_tensor(temper) or temper.dim() == 0 else temper[sel]

                def sub_loglik(alpha, sub=sub, t=t):
                    return t * sub(alpha, with_grad=False)

                model, args = svo_model, (sub_loglik, sub_prior, len(sel))
            for c in range(C):
                pyro.set_rng_seed(int(seed) * 7919 + c * 104729 + int(sel[0]))
                strategy = {}
                if self.init is not None:
                    lo, hi = sub_prior.low, sub_prior.high
                    a0 = torch.as_tensor(self.init, dtype=torch.float64).reshape(-1)[sel]
                    a0 = a0 + 0.05 * (hi - lo) * (2 * torch.rand(len(sel), dtype=torch.float64) - 1)
                    a0 = torch.minimum(torch.maximum(a0, lo + 1e-3 * (hi - lo)), hi - 1e-3 * (hi - lo))
                    strategy = {"init_strategy": init_to_value(values={"alpha": a0})}
                kernel = PyroNUTS(model, target_accept_prob=self.target_accept, **strategy)
                mcmc = MCMC(kernel, num_samples=S, warmup_steps=W, num_chains=1, disable_progbar=True)
                mcmc.run(*args)
                smp = mcmc.get_samples()
                draws[c, :, sel] = smp["alpha"].numpy().T
                if rational:
                    beta[c, :, sel] = smp["beta"].numpy().T
                for j in mcmc.diagnostics().get("divergences", {}).get("chain 0", []):
                    diverging[c, int(j), sel] = True
                bar.update(1)
        bar.close()
        out = SamplerOutput(draws, {"diverging": diverging}, {}, variables={"beta": beta} if rational else {})
        return _with_beta(out, loglik, seed)


SAMPLERS: dict[str, type[Sampler]] = {"grid": Grid, "hmc": HMC, "paper-hmc": PaperHMC, "nuts": NUTS}


def as_sampler(sampler: Sampler | str | None = None, where: str = "") -> Sampler:
    """A :class:`Sampler` from an instance or a name in :data:`SAMPLERS` (None: ``Grid()``)."""
    if sampler is None:
        return Grid()
    if isinstance(sampler, Sampler):
        return sampler
    if isinstance(sampler, str) and sampler in SAMPLERS:
        return SAMPLERS[sampler]()
    pre = f"{where}: " if where else ""
    raise ValueError(f"{pre}sampler must be a Sampler (Grid(), HMC(), PaperHMC(), NUTS()) or one of "
                     f"{tuple(SAMPLERS)}, found {sampler!r}")


def make_sampler(name: str, **options) -> Sampler:
    """The sampler ``name`` (a key of :data:`SAMPLERS`) with those ``options`` it has; options
    that are None or that this sampler does not have (``num_warmup`` for ``"grid"``) are left
    at its defaults — for command lines that offer one set of options for every sampler."""
    cls = type(as_sampler(name))
    names = {f.name for f in dataclasses.fields(cls)}
    return cls(**{k: v for k, v in options.items() if k in names and v is not None})
