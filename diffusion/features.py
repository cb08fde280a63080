"""Agent-centric features and their normalisation.

Frame: the road frame translated so that the origin is the target's last history position
(x along travel, y positive left; no rotation — every track already drives toward +x).

* **Diffusion variable x_0** (Tf, 2): the target's future relative to a *constant-velocity*
  extrapolation of its last history state, ``future - origin - v_last · t``, standardised per
  (timestep, coordinate) with the training split's mean and sd. The denoiser thus models the
  deviation from "keep going", whose scale is comparable at every step.
* **History** (15 × 4 per agent, the paper's ``[x, y, v, a]``): position relative to the
  origin, speed ``v = |(vx, vy)|`` and tangential acceleration ``a = (v · acc) / |v|``,
  for the target and for every other agent — the ego first, then the clip's neighbours,
  with a per-frame mask (the ego is always observed). Standardised per feature.
* **Plan** (Tf, 2): the ego's future relative to the origin, standardised per
  (timestep, coordinate).

:func:`fit_stats` computes the statistics on a training split; they are a plain dict of
float64 tensors saved with the checkpoint (:mod:`diffusion.train`).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

__all__ = [
    "Features",
    "fit_stats",
    "encode",
    "decode_future",
    "cv_extrapolation",
    "history_features",
    "as_alpha_draws",
]

_EPS = 1e-3


@dataclass
class Features:
    """Model inputs for N clips (float32).

    Attributes
    ----------
    target : (N, Th, 4)  standardised target history [x, y, v, a]
    others : (N, 1 + K, Th, 4)  ego then neighbours, standardised, zero where unobserved
    others_mask : (N, 1 + K, Th) bool
    plan : (N, Tf, 2)  standardised ego plan
    x0 : (N, Tf, 2) or None  standardised future (training target), when the future is known
    """

    target: torch.Tensor
    others: torch.Tensor
    others_mask: torch.Tensor
    plan: torch.Tensor
    x0: torch.Tensor | None = None

    def __len__(self):
        return self.target.shape[0]

    def index(self, idx) -> Features:
        return Features(
            self.target[idx],
            self.others[idx],
            self.others_mask[idx],
            self.plan[idx],
            None if self.x0 is None else self.x0[idx],
        )

    def repeat_interleave(self, r: int) -> Features:
        """Each clip repeated r times consecutively (for K × M samples per clip)."""
        f = lambda t: None if t is None else t.repeat_interleave(r, dim=0)  # noqa: E731
        return Features(
            f(self.target), f(self.others), f(self.others_mask), f(self.plan), f(self.x0)
        )


def history_features(states: torch.Tensor, origin: torch.Tensor) -> torch.Tensor:
    """[x, y, v, a] from states (..., Th, 6) = [x, y, vx, vy, ax, ay]; origin (N, 2) broadcast
    over the leading dims after N."""
    shape = (origin.shape[0],) + (1,) * (states.dim() - 2) + (2,)
    pos = states[..., :2] - origin.reshape(shape)
    vel = states[..., 2:4]
    acc = states[..., 4:6]
    speed = vel.norm(dim=-1)
    tang = (vel * acc).sum(-1) / speed.clamp(min=1e-6)
    return torch.cat([pos, speed[..., None], tang[..., None]], dim=-1)


def cv_extrapolation(clips) -> torch.Tensor:
    """Constant-velocity extrapolation of the target, relative to the origin: (N, Tf, 2) [m]."""
    v = clips.target_history[:, -1, 2:4]
    t = torch.arange(1, clips.future_len + 1, dtype=v.dtype) * clips.dt
    return v[:, None, :] * t[None, :, None]


def _raw(clips):
    origin = clips.target_history[:, -1, :2]
    target = history_features(clips.target_history, origin)
    ego = history_features(clips.ego_history[:, None], origin)
    nb = history_features(clips.neighbour_history, origin)
    others = torch.cat([ego, nb], dim=1)
    mask = torch.cat(
        [torch.ones(ego.shape[:3], dtype=torch.bool), clips.neighbour_mask.bool()], dim=1
    )
    plan = clips.ego_future - origin[:, None, :]
    resid = clips.target_future - origin[:, None, :] - cv_extrapolation(clips)
    return origin, target, others, mask, plan, resid


def fit_stats(clips) -> dict:
    """Normalisation statistics from a training split: a dict of float64 tensors.

    Keys: ``hist_mean``/``hist_std`` (4,), ``plan_mean``/``plan_std`` (Tf, 2),
    ``future_mean``/``future_std`` (Tf, 2) (of the constant-velocity residual).
    """
    if len(clips) < 2:
        raise ValueError(f"fit_stats needs at least 2 clips, found {len(clips)}")
    _, target, others, mask, plan, resid = _raw(clips)
    hist = torch.cat([target.reshape(-1, 4), others[mask].reshape(-1, 4)], 0)
    return {
        "hist_mean": hist.mean(0),
        "hist_std": hist.std(0).clamp(min=_EPS),
        "plan_mean": plan.mean(0),
        "plan_std": plan.std(0).clamp(min=_EPS),
        "future_mean": resid.mean(0),
        "future_std": resid.std(0).clamp(min=_EPS),
    }


def encode(clips, stats: dict, with_future: bool = True) -> Features:
    """Standardised model inputs for ``clips`` with the statistics of :func:`fit_stats`."""
    tf = clips.future_len
    if stats["plan_mean"].shape[0] != tf:
        raise ValueError(
            f"clips have {tf} future frames but the statistics were fitted on "
            f"{stats['plan_mean'].shape[0]}"
        )
    _, target, others, mask, plan, resid = _raw(clips)
    hm, hs = stats["hist_mean"], stats["hist_std"]
    target = (target - hm) / hs
    others = torch.where(mask[..., None], (others - hm) / hs, torch.zeros_like(others))
    plan = (plan - stats["plan_mean"]) / stats["plan_std"]
    x0 = (resid - stats["future_mean"]) / stats["future_std"] if with_future else None
    f32 = lambda t: None if t is None else t.float()  # noqa: E731
    return Features(f32(target), f32(others), mask, f32(plan), f32(x0))


def decode_future(x0: torch.Tensor, clips, stats: dict) -> torch.Tensor:
    """Road-frame positions (N, ..., Tf, 2) float64 from standardised samples (N, ..., Tf, 2)."""
    x0 = x0.to(torch.float64)
    n = x0.shape[0]
    extra = x0.dim() - 3
    resid = x0 * stats["future_std"] + stats["future_mean"]
    base = (clips.target_history[:, -1, :2][:, None, :] + cv_extrapolation(clips)).reshape(
        (n,) + (1,) * extra + (clips.future_len, 2)
    )
    return resid + base


def as_alpha_draws(alpha, n: int) -> torch.Tensor:
    """Posterior α draws as an (N, S) float64 tensor [rad], one row per clip.

    Accepts what ``svo_infer`` hands over: an array/tensor (N, S) (or (N,) for one draw per
    clip), an object with ``.draws`` shaped (chains, draws, N), or a scalar (the same fixed α
    for every clip — the fixed-SVO ablation).
    """
    if hasattr(alpha, "draws"):
        d = torch.as_tensor(np_asarray(alpha.draws), dtype=torch.float64)
        if d.dim() != 3:
            raise ValueError(f"posterior .draws must be (chains, draws, N), found {tuple(d.shape)}")
        d = d.reshape(-1, d.shape[-1]).T.contiguous()
    else:
        d = torch.as_tensor(np_asarray(alpha), dtype=torch.float64)
        if d.dim() == 0:
            d = d.expand(n, 1).clone()
        elif d.dim() == 1:
            d = d[:, None]
        elif d.dim() != 2:
            raise ValueError(f"α draws must be (N, S), found shape {tuple(d.shape)}")
    if d.shape[0] != n:
        raise ValueError(f"α draws have {d.shape[0]} rows but there are {n} clips")
    if not torch.isfinite(d).all():
        raise ValueError("α draws contain NaN or inf")
    return d


def np_asarray(x):
    import numpy as np

    if isinstance(x, torch.Tensor):
        return x.detach().cpu().numpy()
    return np.asarray(x)
