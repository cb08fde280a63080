"""A deterministic regressor on the diffusion model's inputs: the baseline a user would pick
instead of a diffusion model.

Same features as the denoiser (:mod:`diffusion.features`: the target's and the other agents'
15 × 4 histories, the ego plan, the SVO embedding of α), the same encoders (an MLP per input,
masked mean pooling of the other agents), then an MLP to the standardised future (Tf × 2,
the constant-velocity residual), trained by mean squared error with AdamW, validation loss
and early stopping as :func:`diffusion.train.train`. At prediction it takes one α per clip
(the posterior mean by default: a point predictor has no use for draws) and returns one
trajectory per clip.
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import dataclass, field

import torch
from torch import nn

from .features import as_alpha_draws, decode_future, encode, fit_stats
from .model import DiffusionConfig, silu_mlp

__all__ = ["Regressor", "RegressorResult", "train_regressor", "regress"]


class Regressor(nn.Module):
    """x̂_0 = f(history, others, plan, α) (B, Tf, 2), standardised units."""

    def __init__(self, config: DiffusionConfig | None = None, width: int = 256):
        super().__init__()
        cfg = self.config = config or DiffusionConfig()
        h = cfg.hidden_dim
        flat = cfg.history_len * cfg.in_features
        self.target_enc = silu_mlp(flat, h, h)
        self.other_enc = silu_mlp(flat + cfg.history_len, h, h)
        d = 2 * h
        if cfg.use_plan:
            self.plan_enc = silu_mlp(cfg.future_len * cfg.out_dim, h, h)
            d += h
        if cfg.use_svo:
            self.svo_embed = silu_mlp(2, cfg.svo_dim, cfg.svo_dim)
            d += cfg.svo_dim
        self.head = nn.Sequential(
            nn.Linear(d, width),
            nn.SiLU(),
            nn.Linear(width, width),
            nn.SiLU(),
            nn.Linear(width, cfg.future_len * cfg.out_dim),
        )

    def forward(self, alpha, target, others, others_mask, plan):
        cfg = self.config
        b = target.shape[0]
        m = others_mask.float()
        ho = self.other_enc(torch.cat([others.reshape(b, others.shape[1], -1), m], -1))
        present = (m.sum(-1) > 0).float()[..., None]
        parts = [
            self.target_enc(target.reshape(b, -1)),
            (ho * present).sum(1) / present.sum(1).clamp(min=1.0),
        ]
        if cfg.use_plan:
            parts.append(self.plan_enc(plan.reshape(b, -1)))
        if cfg.use_svo:
            a = alpha.float()
            parts.append(self.svo_embed(torch.stack([a.cos(), a.sin()], -1)))
        return self.head(torch.cat(parts, -1)).reshape(b, cfg.future_len, cfg.out_dim)


@dataclass
class RegressorResult:
    """What :func:`train_regressor` returns: the (best-validation) model, its statistics,
    per-iteration training losses, (iteration, validation loss) pairs, the kept iteration."""

    model: Regressor
    stats: dict
    losses: list
    val_losses: list = field(default_factory=list)
    best_iteration: int | None = None
    seconds: float = 0.0


def _alpha_point(alpha, n):
    return as_alpha_draws(alpha, n).mean(1)


def train_regressor(
    clips,
    alpha=None,
    config: DiffusionConfig | None = None,
    *,
    val_clips=None,
    val_alpha=None,
    iterations: int = 20000,
    batch_size: int = 64,
    lr: float = 1e-3,
    weight_decay: float = 0.01,
    val_every: int = 250,
    patience: int = 10,
    seed: int = 0,
    device: str = "cpu",
    progress: bool = False,
    stats=None,
    max_seconds: float | None = None,
) -> RegressorResult:
    """Train :class:`Regressor` by MSE on the standardised future; ``alpha`` are the training
    clips' α draws (N, S) (each iteration uses a fresh draw, as the diffusion model does) or
    one α per clip; validation uses one α per clip (the mean of ``val_alpha``)."""
    cfg = config or DiffusionConfig()
    n = len(clips)
    if cfg.use_svo and alpha is None:
        raise ValueError("train_regressor: use_svo=True needs α for the training clips")
    dev = torch.device(device)
    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    stats = stats or fit_stats(clips)
    f_all = encode(clips, stats)
    draws = as_alpha_draws(alpha, n) if cfg.use_svo else torch.zeros(n, 1, dtype=torch.float64)
    model = Regressor(cfg).to(dev)
    opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=weight_decay)
    if val_clips is not None:
        fv = encode(val_clips, stats)
        av = _alpha_point(val_alpha, len(val_clips)) if cfg.use_svo else torch.zeros(len(val_clips))
    losses, val_losses, best, best_it, best_state, bad = [], [], math.inf, None, None, 0
    perm, pos, bs = torch.randperm(n, generator=gen), 0, min(batch_size, n)
    it_range = range(iterations)
    if progress:
        from tqdm.auto import tqdm

        it_range = tqdm(it_range, desc="regressor", unit="it")
    t0 = time.perf_counter()
    for it in it_range:
        if pos + bs > n:
            perm, pos = torch.randperm(n, generator=gen), 0
        idx = perm[pos : pos + bs]
        pos += bs
        f = f_all.index(idx)
        d = draws[idx]
        a = d[torch.arange(bs), torch.randint(0, d.shape[1], (bs,), generator=gen)]
        model.train()
        pred = model(
            a.float().to(dev),
            f.target.to(dev),
            f.others.to(dev),
            f.others_mask.to(dev),
            f.plan.to(dev),
        )
        loss = ((pred - f.x0.to(dev)) ** 2).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        losses.append(float(loss.detach()))
        late = max_seconds is not None and time.perf_counter() - t0 > max_seconds
        if val_clips is not None and ((it + 1) % val_every == 0 or it + 1 == iterations or late):
            model.eval()
            with torch.no_grad():
                pv = model(
                    av.float().to(dev),
                    fv.target.to(dev),
                    fv.others.to(dev),
                    fv.others_mask.to(dev),
                    fv.plan.to(dev),
                )
                vl = float(((pv - fv.x0.to(dev)) ** 2).mean())
            val_losses.append((it + 1, vl))
            if vl < best:
                best, best_it, bad = vl, it + 1, 0
                best_state = copy.deepcopy(model.state_dict())
            else:
                bad += 1
            if patience and bad >= patience:
                break
        if late:
            break
    if best_state is not None:
        model.load_state_dict(best_state)
    model.eval().cpu()
    return RegressorResult(model, stats, losses, val_losses, best_it, time.perf_counter() - t0)


def regress(result: RegressorResult, clips, alpha=None) -> torch.Tensor:
    """Road-frame predictions (N, Tf, 2) float64 [m]; ``alpha``: per-clip draws (their mean
    is used), one α per clip, a scalar, or None for a model without SVO input."""
    n = len(clips)
    cfg = result.model.config
    f = encode(clips, result.stats, with_future=False)
    a = _alpha_point(alpha, n) if cfg.use_svo else torch.zeros(n)
    with torch.no_grad():
        x0 = result.model(a.float(), f.target, f.others, f.others_mask, f.plan)
    return decode_future(x0, clips, result.stats)
