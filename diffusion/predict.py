"""Prediction: K α draws from the SVO posterior × M trajectories per α, with the uncertainty split.

For clip i, K values α^(k) are drawn (with replacement, seeded) from its posterior draws and M
reverse-diffusion samples are generated for each. Per future step, with population (biased,
1/M and 1/K) estimators,

    aleatoric  = E_α[Cov(x | α)]  = 1/K Σ_k  1/M Σ_m (x_km − μ_k)(x_km − μ_k)ᵀ
    epistemic  = Cov_α[E(x | α)]  = 1/K Σ_k (μ_k − μ)(μ_k − μ)ᵀ

whose sum is exactly the population covariance of all K·M samples (law of total covariance).
With M = 1 the aleatoric part is zero by construction: use M ≥ 2 for the split.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import torch

from ._deprecated import module_getattr, renamed_keyword
from .features import as_alpha_draws, decode_future, encode
from .model import DiffusionConfig, TemporalUNet
from .schedule import DDIMSolver, DDPMSolver, DPMSolver, NoiseSchedule

__all__ = ["Predictor", "Prediction", "predict", "uncertainty_split", "SOLVERS"]

SOLVERS = ("ddpm", "ddim", "dpmpp2m", "dpmpp2m-sde")
"""Reverse-diffusion solver names of :meth:`Predictor.solver` (and ``--sampler``):

* ``"ddpm"`` — ancestral DDPM, stochastic; respaced (Nichol & Dhariwal) when steps < T.
* ``"ddim"`` — DDIM; deterministic given x_T with η = 0, stochastic with η > 0.
* ``"dpmpp2m"`` — DPM-Solver++(2M), deterministic given x_T.
* ``"dpmpp2m-sde"`` — SDE-DPM-Solver++(2M), stochastic.
"""


@dataclass
class Predictor:
    """A trained denoiser with what it needs at inference.

    Attributes
    ----------
    model : TemporalUNet
        The (EMA) denoiser, in eval mode.
    stats : dict
        Normalisation statistics (:func:`diffusion.features.fit_stats`).
    config : DiffusionConfig
    """

    model: TemporalUNet
    stats: dict
    config: DiffusionConfig

    def __post_init__(self):
        self.model.eval()
        self.schedule = NoiseSchedule(self.config.steps, self.config.schedule_offset)

    def solver(
        self,
        kind: str = "ddim",
        steps: int | None = None,
        variance: str = "beta",
        *,
        eta: float = 0.0,
        spacing: str = "time",
    ):
        """The solver ``kind`` (one of :data:`SOLVERS`) on ``steps`` kept timesteps.

        Default steps: T for ``"ddpm"``, min(50, T) otherwise. ``variance`` is DDPM's
        (:class:`~diffusion.schedule.DDPMSolver`), ``eta`` DDIM's, ``spacing`` ("time" or
        "logsnr", :func:`~diffusion.schedule.timestep_grid`) any solver's.
        """
        if kind == "ddpm":
            return DDPMSolver(self.schedule, steps, variance=variance, spacing=spacing)
        n = steps or min(50, self.config.steps)
        if kind == "ddim":
            return DDIMSolver(self.schedule, n, eta=eta, spacing=spacing)
        if kind in ("dpmpp2m", "dpmpp2m-sde"):
            return DPMSolver(
                self.schedule, n, order=2, spacing=spacing, stochastic=kind == "dpmpp2m-sde"
            )
        raise ValueError(f"solver must be one of {', '.join(SOLVERS)}, found {kind!r}")

    def sampler(self, *args, **kwargs):
        """Deprecated name of :meth:`solver`."""
        msg = "Predictor.sampler is deprecated; use Predictor.solver"
        warnings.warn(msg, DeprecationWarning, stacklevel=2)
        return self.solver(*args, **kwargs)


@dataclass
class Prediction:
    """Predicted futures for N clips.

    Attributes
    ----------
    samples : (N, K, M, Tf, 2) float64
        Road-frame positions [m].
    alpha : (N, K) float64
        The α draw [rad] behind each group of M samples (NaN for a model without SVO input).
    mean : (N, Tf, 2)
        Mean over all K·M samples.
    aleatoric, epistemic : (N, Tf, 2, 2)
        E_α[Cov(x|α)] and Cov_α[E(x|α)] [m²]; they sum to :attr:`total`.
    """

    samples: torch.Tensor
    alpha: torch.Tensor
    mean: torch.Tensor
    aleatoric: torch.Tensor
    epistemic: torch.Tensor

    @property
    def total(self) -> torch.Tensor:
        """Population covariance of all K·M samples per step, (N, Tf, 2, 2)."""
        return self.aleatoric + self.epistemic

    @property
    def trajectories(self) -> torch.Tensor:
        """All samples of a clip in one axis: (N, K·M, Tf, 2)."""
        n, k, m = self.samples.shape[:3]
        return self.samples.reshape(n, k * m, *self.samples.shape[3:])


def _pop_cov(x: torch.Tensor, dim: int) -> torch.Tensor:
    """Population covariance over ``dim`` of (..., 2) vectors → (..., 2, 2)."""
    d = x - x.mean(dim, keepdim=True)
    return (d[..., :, None] * d[..., None, :]).mean(dim)


def uncertainty_split(samples: torch.Tensor):
    """(mean, aleatoric, epistemic) from samples (N, K, M, Tf, 2); see the module docstring."""
    mu_k = samples.mean(2)  # (N, K, Tf, 2)
    aleatoric = _pop_cov(samples, 2).mean(1)
    epistemic = _pop_cov(mu_k, 1)
    return mu_k.mean(1), aleatoric, epistemic


def predict(
    predictor: Predictor,
    clips,
    alpha=None,
    *,
    k: int = 20,
    m: int = 1,
    solver: str | None = None,
    steps: int | None = None,
    variance: str = "beta",
    eta: float = 0.0,
    spacing: str = "time",
    seed: int = 0,
    batch_size: int = 4096,
    progress: bool = False,
    device: str | None = None,
    sampler: str | None = None,
) -> Prediction:
    """Sample K × M futures per clip.

    Parameters
    ----------
    predictor : Predictor
        From :func:`diffusion.train.train` or :func:`diffusion.train.load_checkpoint`.
    clips : svo_infer.data.containers.Clips
    alpha : array (N, S), object with ``.draws`` (chains, draws, N), scalar, or None
        Posterior α draws [rad] per clip; a scalar fixes α for every clip. Ignored (may be
        None) for a model trained with ``use_svo=False``.
    k : int, default 20
        α draws per clip (each with replacement from the clip's draws).
    m : int, default 1
        Trajectories per α draw (M ≥ 2 for a non-zero aleatoric part).
    solver : {"ddim", "ddpm", "dpmpp2m", "dpmpp2m-sde"}, default "ddim"
        The reverse-diffusion solver; see :data:`SOLVERS`.
    steps : int, optional
        Reverse steps = model evaluations (DDPM: default T, respaced below T; the others:
        default min(50, T)).
    variance : {"beta", "posterior"}
        DDPM only; see :class:`diffusion.schedule.DDPMSolver`.
    eta : float, default 0
        DDIM only (:class:`diffusion.schedule.DDIMSolver`).
    spacing : {"time", "logsnr"}, default "time"
        Kept timesteps (:func:`diffusion.schedule.timestep_grid`).
    seed : int, default 0
        Seeds the α draws and the diffusion noise: same seed (and batch_size), same
        prediction.
    batch_size : int, default 4096
        Trajectories denoised at once.
    progress : bool
        Show a tqdm bar over batches.
    device : str, optional
        Torch device of the denoiser during sampling (default: CPU); the noise is drawn on
        the CPU from the seeded generator, so results do not depend on the device beyond
        floating-point rounding.
    sampler : str, optional
        Deprecated name of ``solver``.
    """
    solver = renamed_keyword("predict", "sampler", "solver", sampler, solver, "ddim")
    n, cfg = len(clips), predictor.config
    if k < 1 or m < 1:
        raise ValueError(f"k and m must be >= 1, found k={k}, m={m}")
    gen = torch.Generator().manual_seed(int(seed))
    if cfg.use_svo:
        if alpha is None:
            raise ValueError("this model conditions on SVO: pass posterior α draws (or a fixed α)")
        draws = as_alpha_draws(alpha, n)
        idx = torch.randint(0, draws.shape[1], (n, k), generator=gen)
        alpha_k = torch.gather(draws, 1, idx)
    else:
        alpha_k = torch.full((n, k), float("nan"), dtype=torch.float64)
    feats = encode(clips, predictor.stats, with_future=False).repeat_interleave(k * m)
    alpha_flat = alpha_k.repeat_interleave(m, dim=1).reshape(-1)
    smp = predictor.solver(solver, steps, variance, eta=eta, spacing=spacing)
    model = predictor.model
    dev = torch.device(device or "cpu")
    model.to(dev)
    total = n * k * m
    out = []
    starts = range(0, total, batch_size)
    if progress:
        from tqdm.auto import tqdm

        starts = tqdm(starts, desc=f"sampling ({solver}, {smp.steps} steps)", unit="batch")
    with torch.no_grad():
        for s in starts:
            sl = slice(s, min(s + batch_size, total))
            f = feats.index(sl)
            ctx = model.context(
                alpha_flat[sl].float().to(dev) if cfg.use_svo else None,
                f.target.to(dev),
                f.others.to(dev),
                f.others_mask.to(dev),
                f.plan.to(dev),
            )

            def eps_fn(x, u, ctx=ctx):
                return model(x.to(dev), u.to(dev), context=ctx).cpu()

            out.append(
                smp.sample(eps_fn, (sl.stop - sl.start, cfg.future_len, cfg.out_dim), generator=gen)
            )
    model.cpu()
    x0 = torch.cat(out).reshape(n, k, m, cfg.future_len, cfg.out_dim)
    samples = decode_future(x0, clips, predictor.stats)
    mean, alea, epi = uncertainty_split(samples)
    return Prediction(samples, alpha_k, mean, alea, epi)


__getattr__ = module_getattr("diffusion.predict", {"SAMPLERS": ("SOLVERS", lambda: SOLVERS)})
