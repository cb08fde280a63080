"""Training the denoiser (paper Sec. III-D "Joint training", Table I) and checkpoints.

Each iteration draws a batch of clips (an epoch-wise shuffled pass, seeded), a fresh α for
every clip from *its* posterior draws (never a fixed label), a step t uniform on 1..T_cur and
noise ε, and minimises ‖ε − ε_φ(x_t, t/T_cur, ψ)‖² with AdamW; an EMA copy of the weights
is kept and is what prediction uses.

Step curriculum (paper: "T increases from 100 to 200 as the posterior variance of the SVO
estimate decreases"). Our rule: with σ̄ the mean over clips of the posterior sd of α,

    T_cur = round(T_min + (T_max − T_min) · clip((σ_hi − σ̄) / (σ_hi − σ_lo), 0, 1))

(defaults T_min = 100, T_max = config.steps = 200, σ_hi = 0.5 rad, σ_lo = 0.05 rad): vague
posteriors train on the coarse 100-step grid, sharp ones on the full grid. σ̄ shrinks as the
SVO posteriors are updated; pass ``alpha`` as a *list* of posterior stages (e.g. the
sequential posteriors after 1, 2, … windows), and the iterations are split evenly over the
stages in order, each with its own T_cur. The denoiser's time input is the fraction t/T
(:mod:`diffusion.schedule`), so the noise levels mean the same at every T and the model is
valid on the final 200-step grid.

EMA: ``decay_eff = min(decay, (1 + n) / (10 + n))`` after n updates (the usual warm-up), so
short runs still get a useful average; the paper's 0.9999 is the default ceiling.
"""

from __future__ import annotations

import copy
import math
import os
from dataclasses import asdict, dataclass, field

import torch

from .features import as_alpha_draws, encode, fit_stats
from .model import DiffusionConfig, TemporalUNet
from .predict import Predictor
from .schedule import NoiseSchedule

__all__ = [
    "TrainConfig",
    "TrainResult",
    "train",
    "curriculum_steps",
    "save_checkpoint",
    "load_checkpoint",
]

CHECKPOINT_FORMAT = "svo-infer-diffusion-v1"


@dataclass
class TrainConfig:
    """Optimisation settings (defaults: the paper's Table I where it gives them).

    Parameters
    ----------
    iterations : int, default 20000
        Optimiser steps.
    batch_size : int, default 64
    lr : float, default 2e-4
        AdamW learning rate.
    weight_decay : float, default 0.01
        AdamW weight decay (PyTorch's default).
    ema_decay : float, default 0.9999
        Ceiling of the EMA decay (see the module docstring for the warm-up).
    curriculum : (int, int) or None, default (100, 200)
        (T_min, T_max) of the step curriculum; T_max is capped at the model's steps. None
        trains on the model's T throughout.
    sd_hi, sd_lo : float, default 0.5, 0.05
        Posterior sd [rad] at which T_cur = T_min and T_max.
    grad_clip : float or None, default 1.0
        Gradient-norm clip.
    seed : int, default 0
    progress : bool, default True
        tqdm progress bar.
    """

    iterations: int = 20000
    batch_size: int = 64
    lr: float = 2e-4
    weight_decay: float = 0.01
    ema_decay: float = 0.9999
    curriculum: tuple | None = field(default_factory=lambda: (100, 200))
    sd_hi: float = 0.5
    sd_lo: float = 0.05
    grad_clip: float | None = 1.0
    seed: int = 0
    progress: bool = True

    def to_dict(self) -> dict:
        d = asdict(self)
        d["curriculum"] = None if self.curriculum is None else list(self.curriculum)
        return d


@dataclass
class TrainResult:
    """What :func:`train` returns.

    Attributes
    ----------
    predictor : Predictor
        The EMA model with its statistics and config (use this for prediction).
    model : TemporalUNet
        The raw (non-EMA) weights.
    losses : list of float
        Loss per iteration.
    steps_schedule : list of int
        T_cur per iteration (the curriculum).
    train_config : TrainConfig
    """

    predictor: Predictor
    model: TemporalUNet
    losses: list
    steps_schedule: list
    train_config: TrainConfig


def curriculum_steps(
    mean_sd: float, t_min: int = 100, t_max: int = 200, sd_hi: float = 0.5, sd_lo: float = 0.05
) -> int:
    """T_cur for a mean posterior sd of α [rad]; see the module docstring."""
    if t_min > t_max:
        raise ValueError(f"curriculum: T_min {t_min} > T_max {t_max}")
    if not sd_hi > sd_lo:
        raise ValueError(f"curriculum: need sd_hi > sd_lo, found {sd_hi} <= {sd_lo}")
    w = min(max((sd_hi - float(mean_sd)) / (sd_hi - sd_lo), 0.0), 1.0)
    return int(round(t_min + (t_max - t_min) * w))


def _stages(alpha, n):
    if (
        isinstance(alpha, (list, tuple))
        and len(alpha) > 0
        and not isinstance(alpha[0], (int, float))
    ):
        return [as_alpha_draws(a, n) for a in alpha]
    return [as_alpha_draws(alpha, n)]


def train(
    clips,
    alpha=None,
    config: DiffusionConfig | None = None,
    train_config: TrainConfig | None = None,
    stats: dict | None = None,
) -> TrainResult:
    """Train a denoiser on ``clips``.

    Parameters
    ----------
    clips : Clips
        The training split (its futures are the targets; normalisation is fitted on it
        unless ``stats`` is given).
    alpha : α draws, or a list of them (posterior stages), or None
        Per-clip posterior draws [rad] in any form :func:`diffusion.features.as_alpha_draws`
        accepts. Required when ``config.use_svo``.
    config : DiffusionConfig, optional
        Model configuration (default: the paper's).
    train_config : TrainConfig, optional
    stats : dict, optional
        Normalisation statistics to reuse.
    """
    cfg = config or DiffusionConfig()
    tc = train_config or TrainConfig()
    n = len(clips)
    if clips.future_len != cfg.future_len or clips.history_len != cfg.history_len:
        raise ValueError(
            f"clips are {clips.history_len}+{clips.future_len} frames but the model expects "
            f"{cfg.history_len}+{cfg.future_len}"
        )
    if cfg.use_svo and alpha is None:
        raise ValueError("use_svo=True needs posterior α draws for the training clips")
    stages = _stages(alpha, n) if alpha is not None else [torch.zeros(n, 1, dtype=torch.float64)]
    torch.manual_seed(tc.seed)
    gen = torch.Generator().manual_seed(tc.seed)
    stats = stats or fit_stats(clips)
    feats = encode(clips, stats)
    model = TemporalUNet(cfg)
    ema = copy.deepcopy(model).eval()
    for p in ema.parameters():
        p.requires_grad_(False)
    opt = torch.optim.AdamW(model.parameters(), lr=tc.lr, weight_decay=tc.weight_decay)

    # T_cur per stage
    if tc.curriculum is None:
        stage_T = [cfg.steps] * len(stages)
    else:
        t_min, t_max = int(tc.curriculum[0]), min(int(tc.curriculum[1]), cfg.steps)
        t_min = min(t_min, t_max)
        stage_T = []
        for d in stages:
            sd = d.std(1, unbiased=False).mean().item() if d.shape[1] > 1 else 0.0
            stage_T.append(curriculum_steps(sd, t_min, t_max, tc.sd_hi, tc.sd_lo))
    schedules = {T: NoiseSchedule(T, cfg.schedule_offset) for T in set(stage_T)}

    iters = range(tc.iterations)
    if tc.progress:
        from tqdm.auto import tqdm

        iters = tqdm(iters, desc="training", unit="it")
    losses, t_log = [], []
    perm, pos = torch.randperm(n, generator=gen), 0
    bs = min(tc.batch_size, n)
    model.train()
    for it in iters:
        stage = min(it * len(stages) // max(tc.iterations, 1), len(stages) - 1)
        T = stage_T[stage]
        sched = schedules[T]
        if pos + bs > n:
            perm, pos = torch.randperm(n, generator=gen), 0
        idx = perm[pos : pos + bs]
        pos += bs
        f = feats.index(idx)
        draws = stages[stage][idx]
        a = draws[torch.arange(bs), torch.randint(0, draws.shape[1], (bs,), generator=gen)]
        t = torch.randint(1, T + 1, (bs,), generator=gen)
        eps = torch.randn(f.x0.shape, generator=gen)
        xt = sched.q_sample(f.x0, t, eps)
        pred = model(
            xt,
            sched.fraction(t),
            a.float() if cfg.use_svo else None,
            f.target,
            f.others,
            f.others_mask,
            f.plan,
        )
        loss = torch.mean((pred - eps) ** 2)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        if tc.grad_clip:
            torch.nn.utils.clip_grad_norm_(model.parameters(), tc.grad_clip)
        opt.step()
        decay = min(tc.ema_decay, (1 + it) / (10 + it))
        with torch.no_grad():
            for pe, pm in zip(ema.parameters(), model.parameters(), strict=True):
                pe.lerp_(pm, 1 - decay)
        lv = float(loss.detach())
        if not math.isfinite(lv):
            raise FloatingPointError(f"training loss is {lv} at iteration {it}")
        losses.append(lv)
        t_log.append(T)
        if tc.progress and it % 50 == 0:
            iters.set_postfix(loss=f"{lv:.3f}", T=T)
    model.eval()
    return TrainResult(Predictor(ema, stats, cfg), model, losses, t_log, tc)


def save_checkpoint(path, result: TrainResult | Predictor, train_config: TrainConfig | None = None):
    """Write a checkpoint readable with ``torch.load(path, weights_only=True)``.

    Contents (plain dicts, lists, numbers and tensors only): ``format``, ``config``
    (DiffusionConfig as a dict), ``state_dict`` (the EMA weights), ``raw_state_dict`` (when
    a TrainResult is given), ``stats`` (normalisation tensors), ``train_config``,
    ``losses``. The file is written atomically (temporary file, then rename).
    """
    pred = result.predictor if isinstance(result, TrainResult) else result
    ckpt = {
        "format": CHECKPOINT_FORMAT,
        "config": pred.config.to_dict(),
        "state_dict": {k: v.detach().clone() for k, v in pred.model.state_dict().items()},
        "stats": {k: v.detach().clone() for k, v in pred.stats.items()},
    }
    if isinstance(result, TrainResult):
        ckpt["raw_state_dict"] = {
            k: v.detach().clone() for k, v in result.model.state_dict().items()
        }
        ckpt["train_config"] = result.train_config.to_dict()
        ckpt["losses"] = torch.tensor(result.losses, dtype=torch.float64)
    elif train_config is not None:
        ckpt["train_config"] = train_config.to_dict()
    path = os.fspath(path)
    tmp = path + ".tmp"
    torch.save(ckpt, tmp)
    os.replace(tmp, path)
    return path


def load_checkpoint(path, raw: bool = False) -> Predictor:
    """Load a :class:`Predictor` from :func:`save_checkpoint`'s file (``weights_only=True``).

    ``raw=True`` loads the non-EMA weights instead of the EMA ones.
    """
    ckpt = torch.load(os.fspath(path), weights_only=True, map_location="cpu")
    if not isinstance(ckpt, dict) or ckpt.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(
            f"{path}: not a diffusion checkpoint (expected format {CHECKPOINT_FORMAT})"
        )
    cfg = DiffusionConfig.from_dict(ckpt["config"])
    model = TemporalUNet(cfg)
    key = "raw_state_dict" if raw else "state_dict"
    if key not in ckpt:
        raise ValueError(f"{path}: checkpoint has no {key!r}")
    model.load_state_dict(ckpt[key])
    return Predictor(model, dict(ckpt["stats"]), cfg)
