"""The suite of "does SVO help prediction?": its data, its split and its members' training.

Data: :func:`svo_infer.sim.interaction_dataset` (the target's SVO posterior from its whole
track up to the origin, which contains an earlier meeting; known α and β), split 7:1:2 by
scene and target with :func:`svo_infer.split` (seed :data:`SPLIT_SEED` = 7; never tuned).
Each member is one :func:`diffusion.train.train` (or :func:`diffusion.regressor.train_regressor`)
with validation loss on the validation split, early stopping and the best EMA weights kept.
"""

from __future__ import annotations

import json
import os

import numpy as np
import torch

from ..model import DiffusionConfig
from ..regressor import Regressor, RegressorResult, train_regressor
from ..train import TrainConfig, save_checkpoint, train

__all__ = ["SIZES", "VARIANTS", "SPLIT_SEED", "load_data", "train_variant", "scene_subset"]

SIZES = {
    "paper": {},  # channels 64-128-256-512, hidden 64 (Table I)
    "small": {"channels": (16, 32, 32, 64), "hidden_dim": 32},
    "tiny": {"channels": (8, 16, 16, 32), "hidden_dim": 16, "cond_dim": 32, "svo_dim": 8},
}
VARIANTS = {
    "post": {"use_svo": True, "use_plan": True, "alpha": "draws"},
    "true": {"use_svo": True, "use_plan": True, "alpha": "true"},
    "nosvo": {"use_svo": False, "use_plan": True},
    "vanilla": {"use_svo": False, "use_plan": False},
    "noplan": {"use_svo": True, "use_plan": False, "alpha": "draws"},
    "reg": {"use_svo": True, "use_plan": True, "alpha": "draws", "regressor": True},
}
SPLIT_SEED = 7


def scene_subset(part, n: int | None, seed: int = SPLIT_SEED):
    """A fixed random subset of whole scenes of ``part`` (an InteractionData) with about ``n``
    clips: scenes in a seeded random order, kept until the count first reaches ``n``
    (``n`` None or ≥ len: the whole part). This is ``--eval-clips``' rule."""
    if n is None or n >= len(part):
        return part
    scenes = np.unique(part.scene)
    order = np.random.default_rng(seed).permutation(scenes)
    counts = np.array([(part.scene == s).sum() for s in order])
    keep = set(order[: int(np.searchsorted(np.cumsum(counts), n) + 1)].tolist())
    return part[np.flatnonzero([s in keep for s in part.scene])]



def load_data(
    n_scenes: int = 3800,
    seed: int = 0,
    *,
    cache_dir=None,
    client=None,
    progress: bool = False,
    **kw,
):
    """The data set and its 7:1:2 split by scene/target (seed :data:`SPLIT_SEED`):
    ``(data, {"train": ..., "val": ..., "test": ...})`` (InteractionData each)."""
    from svo_infer import split
    from svo_infer.sim import interaction_dataset

    data = interaction_dataset(
        n_scenes, seed, cache_dir=cache_dir, client=client, progress=progress, **kw
    )
    parts = split(data.clips, (0.7, 0.1, 0.2), seed=SPLIT_SEED)
    return data, {
        k: data[data.index_of(p)] for k, p in zip(("train", "val", "test"), parts, strict=True)
    }


def _alpha(part, how):
    return {"draws": part.draws, "true": part.alpha, "mean": part.post_mean}[how]


def train_variant(
    name: str,
    splits: dict,
    out: str,
    *,
    size: str = "small",
    steps: int = 200,
    iterations: int = 20000,
    batch_size: int = 256,
    lr: float = 1e-3,
    ema: float = 0.999,
    val_every: int = 250,
    patience: int = 8,
    device: str = "cpu",
    seed: int = 0,
    progress: bool = False,
    max_seconds: float | None = None,
) -> dict:
    """Train one suite member and write ``out/NAME.pt`` and ``out/NAME-curve.json``
    (losses, validation losses, kept iteration, wall time, iterations/s). Returns the curve
    dict."""
    v = VARIANTS[name]
    os.makedirs(out, exist_ok=True)
    cfg = DiffusionConfig(steps=steps, use_svo=v["use_svo"], use_plan=v["use_plan"], **SIZES[size])
    tr, va = splits["train"], splits["val"]
    a_tr = _alpha(tr, v["alpha"]) if v["use_svo"] else None
    a_va = _alpha(va, v["alpha"]) if v["use_svo"] else None
    if v.get("regressor"):
        res = train_regressor(
            tr.clips,
            a_tr,
            cfg,
            val_clips=va.clips,
            val_alpha=a_va,
            iterations=iterations,
            batch_size=batch_size,
            lr=lr,
            val_every=val_every,
            patience=patience,
            seed=seed,
            device=device,
            progress=progress,
            max_seconds=max_seconds,
        )
        torch.save(
            {"config": cfg.to_dict(), "state_dict": res.model.state_dict(), "stats": res.stats},
            os.path.join(out, f"{name}.pt"),
        )
    else:
        tc = TrainConfig(
            iterations=iterations,
            batch_size=batch_size,
            lr=lr,
            ema_decay=ema,
            curriculum=(max(1, steps // 2), steps),
            seed=seed,
            progress=progress,
            val_every=val_every,
            patience=patience,
            device=device,
            max_seconds=max_seconds,
        )
        res = train(tr.clips, a_tr, cfg, tc, val_clips=va.clips, val_alpha=a_va)
        save_checkpoint(os.path.join(out, f"{name}.pt"), res)
    curve = {
        "name": name,
        "size": size,
        "losses": [float(x) for x in res.losses],
        "val_losses": [[int(i), float(x)] for i, x in res.val_losses],
        "best_iteration": res.best_iteration,
        "iterations_run": len(res.losses),
        "stopped_early": bool(
            getattr(
                res,
                "stopped_early",
                len(res.losses) < iterations and (max_seconds is None or res.seconds < max_seconds),
            )
        ),
        "max_seconds": max_seconds,
        "seconds": res.seconds,
        "it_per_s": len(res.losses) / max(res.seconds, 1e-9),
        "batch_size": batch_size,
        "train_clips": len(tr),
        "val_clips": len(va),
    }
    with open(os.path.join(out, f"{name}-curve.json"), "w") as f:
        json.dump(curve, f)
    return curve


def _load_reg(path):
    ck = torch.load(path, weights_only=True)
    m = Regressor(DiffusionConfig.from_dict(ck["config"]))
    m.load_state_dict(ck["state_dict"])
    return RegressorResult(m.eval(), dict(ck["stats"]), [])


