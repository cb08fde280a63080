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
import time
from dataclasses import asdict, dataclass, field

import torch

from svo_infer import atomic_write

from .features import Features, as_alpha_draws, encode, fit_stats
from .model import DiffusionConfig, TemporalUNet
from .predict import Predictor
from .schedule import NoiseSchedule

__all__ = [
    "TrainConfig",
    "TrainResult",
    "train",
    "curriculum_steps",
    "validation_loss",
    "plot_training",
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
    val_every : int, default 250
        Iterations between validation-loss evaluations (when validation clips are given).
    patience : int, default 10
        Early stopping: stop after this many evaluations without a validation loss below the
        best by more than ``min_delta``; the EMA weights of the best evaluation are kept.
        0 disables early stopping (the loss is still tracked).
    min_delta : float, default 0.0
    val_repeats : int, default 4
        Noise draws per validation clip (fixed across evaluations: the validation loss is a
        deterministic function of the weights).
    device : str, default "cpu"
        Torch device for training (``"cuda"`` when available; same code path).
    max_seconds : float, optional
        Wall-time budget [s]: training stops (after a final validation) once it is spent,
        as it does at ``iterations``; the result says so (``stopped_early`` stays False).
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
    val_every: int = 250
    patience: int = 10
    min_delta: float = 0.0
    val_repeats: int = 4
    device: str = "cpu"
    max_seconds: float | None = None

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
    val_losses : list of (int, float)
        (iteration, validation loss of the EMA weights), one per evaluation.
    best_iteration : int or None
        Iteration of the kept EMA weights (the best validation loss), None without validation.
    stopped_early : bool
    seconds : float
        Wall time of the training loop [s].
    """

    predictor: Predictor
    model: TemporalUNet
    losses: list
    steps_schedule: list
    train_config: TrainConfig
    val_losses: list = field(default_factory=list)
    best_iteration: int | None = None
    stopped_early: bool = False
    seconds: float = 0.0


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


def validation_loss(model, feats, alpha, schedule, t, eps, batch_size=2048) -> float:
    """Mean ε-MSE of ``model`` on fixed (features, α, t, ε) — a deterministic validation loss."""
    cfg = model.config
    dev = next(model.parameters()).device
    tot, n = 0.0, len(feats)
    with torch.no_grad():
        for s in range(0, n, batch_size):
            sl = slice(s, min(s + batch_size, n))
            f = feats.index(sl)
            e = eps[sl].to(dev)
            xt = schedule.q_sample(f.x0.double().cpu(), t[sl], eps[sl].double()).float().to(dev)
            pred = model(
                xt,
                schedule.fraction(t[sl]).to(dev),
                alpha[sl].float().to(dev) if cfg.use_svo else None,
                f.target.to(dev),
                f.others.to(dev),
                f.others_mask.to(dev),
                f.plan.to(dev),
            )
            tot += float(((pred - e) ** 2).mean(dim=(1, 2)).sum())
    return tot / n


def _val_set(val_clips, val_alpha, stats, cfg, tc):
    """Fixed validation draws: each clip ``val_repeats`` times with its own α draw, t, ε."""
    r = max(int(tc.val_repeats), 1)
    feats = encode(val_clips, stats).repeat_interleave(r)
    n = len(feats)
    g = torch.Generator().manual_seed(tc.seed + 7919)
    if cfg.use_svo:
        d = as_alpha_draws(val_alpha, len(val_clips)).repeat_interleave(r, dim=0)
        a = d[torch.arange(n), torch.randint(0, d.shape[1], (n,), generator=g)]
    else:
        a = torch.zeros(n, dtype=torch.float64)
    t = torch.randint(1, cfg.steps + 1, (n,), generator=g)
    eps = torch.randn(feats.x0.shape, generator=g)
    return feats, a, t, eps


def train(
    clips,
    alpha=None,
    config: DiffusionConfig | None = None,
    train_config: TrainConfig | None = None,
    stats: dict | None = None,
    val_clips=None,
    val_alpha=None,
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
    val_clips : Clips, optional
        Validation split: its loss (EMA weights, fixed noise, the full T-step grid) is
        evaluated every ``val_every`` iterations, drives early stopping and the kept weights.
    val_alpha : α draws of the validation clips (required when ``config.use_svo``).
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
    if val_clips is not None and cfg.use_svo and val_alpha is None:
        raise ValueError("use_svo=True needs posterior α draws for the validation clips")
    dev = torch.device(tc.device)
    torch.manual_seed(tc.seed)
    gen = torch.Generator().manual_seed(tc.seed)
    stats = stats or fit_stats(clips)
    feats = encode(clips, stats)
    if dev.type != "cpu":
        feats = Features(
            *(
                x.to(dev)
                for x in (feats.target, feats.others, feats.others_mask, feats.plan, feats.x0)
            )
        )
    model = TemporalUNet(cfg).to(dev)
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
    val = None
    if val_clips is not None:
        val = _val_set(val_clips, val_alpha, stats, cfg, tc)
        val_sched = NoiseSchedule(cfg.steps, cfg.schedule_offset)
    val_losses, best, best_it, best_state, bad, stopped = [], math.inf, None, None, 0, False
    t_start = time.perf_counter()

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
        f = feats.index(idx.to(dev))
        draws = stages[stage][idx]
        a = draws[torch.arange(bs), torch.randint(0, draws.shape[1], (bs,), generator=gen)]
        t = torch.randint(1, T + 1, (bs,), generator=gen)
        eps = torch.randn(f.x0.shape, generator=gen).to(dev)
        ab = sched.alpha_bar[t - 1].float().to(dev)[:, None, None]
        xt = ab.sqrt() * f.x0 + (1 - ab).sqrt() * eps
        pred = model(
            xt,
            sched.fraction(t).to(dev),
            a.float().to(dev) if cfg.use_svo else None,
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
        out_of_time = tc.max_seconds is not None and time.perf_counter() - t_start > tc.max_seconds
        if val is not None and (
            (it + 1) % max(int(tc.val_every), 1) == 0 or it + 1 == tc.iterations or out_of_time
        ):
            vl = validation_loss(ema, val[0], val[1], val_sched, val[2], val[3])
            val_losses.append((it + 1, vl))
            if vl < best - tc.min_delta:
                best, best_it, bad = vl, it + 1, 0
                best_state = {k: v.detach().clone() for k, v in ema.state_dict().items()}
            else:
                bad += 1
            if tc.patience and bad >= tc.patience:
                stopped = True
                break
        if out_of_time:
            break
        if tc.progress and it % 50 == 0:
            post = {"loss": f"{lv:.3f}", "T": T}
            if val_losses:
                post["val"] = f"{val_losses[-1][1]:.3f}"
            iters.set_postfix(**post)
    seconds = time.perf_counter() - t_start
    if best_state is not None:
        ema.load_state_dict(best_state)
    model.eval()
    ema, model = ema.cpu(), model.cpu()
    return TrainResult(
        Predictor(ema, stats, cfg), model, losses, t_log, tc, val_losses, best_it, stopped, seconds
    )


def plot_training(results: dict, path, title: str | None = None):
    """Training curves (PNG): per model, the training loss (moving average over 100
    iterations, thin) and the validation loss (markers; the kept weights circled).
    ``results``: name → :class:`TrainResult` (or a dict with ``losses``, ``val_losses``,
    ``best_iteration``). Returns ``path``."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    import numpy as np

    fig, ax = plt.subplots(figsize=(8, 4.5))
    for i, (name, r) in enumerate(results.items()):
        get = (lambda k, r=r: r[k]) if isinstance(r, dict) else (lambda k, r=r: getattr(r, k))
        c = f"C{i % 10}"
        lo = np.asarray(get("losses"), dtype=float)
        if len(lo):
            w = min(100, len(lo))
            ma = np.convolve(lo, np.ones(w) / w, mode="valid")
            ax.plot(np.arange(w, len(lo) + 1), ma, color=c, lw=0.7, alpha=0.6)
        vl = list(get("val_losses") or [])
        if vl:
            it, v = zip(*vl, strict=True)
            ax.plot(it, v, "o-", color=c, ms=3, lw=1.2, label=f"{name} (validation)")
            b = get("best_iteration")
            if b is not None and b in it:
                ax.plot([b], [v[it.index(b)]], "o", ms=9, mfc="none", color=c)
    ax.set_xlabel("iteration")
    ax.set_ylabel("ε-MSE")
    ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title or "training (thin: train loss, moving average) and validation loss")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def save_checkpoint(path, result: TrainResult | Predictor, train_config: TrainConfig | None = None):
    """Write a checkpoint readable with ``torch.load(path, weights_only=True)``.

    Contents (plain dicts, lists, numbers and tensors only): ``format``, ``config``
    (DiffusionConfig as a dict), ``state_dict`` (the EMA weights), ``raw_state_dict`` (when
    a TrainResult is given), ``stats`` (normalisation tensors), ``train_config``,
    ``losses``. The file is written atomically (:func:`svo_infer.atomic_write`).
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
        ckpt["val_losses"] = torch.tensor(result.val_losses, dtype=torch.float64).reshape(-1, 2)
        ckpt["best_iteration"] = -1 if result.best_iteration is None else int(result.best_iteration)
    elif train_config is not None:
        ckpt["train_config"] = train_config.to_dict()
    path = os.fspath(path)
    atomic_write(path, lambda tmp: torch.save(ckpt, tmp))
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
