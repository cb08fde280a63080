"""Paired bootstrap over test scenes of the claim "SVO helps prediction" (README.md here, "Main
table with the validated solver"): minADE₂₀ and energy-score gains of the posterior-draw model
over the no-SVO control, the share of the gap to the oracle it closes, and its margin over
fixed α = 45°, with 90 % intervals from 4,000 scene resamples. Needs the trained suite in
``SUITE`` (default ``out/svo_helps_prediction``) and the cached interaction data
(``scripts/make_interaction_data.py``); one torch thread, ~6 min.

    python experiments/svo_helps_prediction/bootstrap_intervals.py [SUITE]
"""

import math
import sys
import time

import numpy as np
import torch

torch.set_num_threads(1)
sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parents[2]))
from diffusion.experiment import load_data, scene_subset  # noqa: E402
from diffusion.predict import predict  # noqa: E402
from diffusion.train import load_checkpoint  # noqa: E402

SUITE = sys.argv[1] if len(sys.argv) > 1 else "out/svo_helps_prediction"
_, sp = load_data(3600, 0)
te = scene_subset(sp["test"], 400)
gt = te.clips.target_future.to(torch.float64)
kw = dict(k=20, m=1, solver="ddim", steps=40, seed=0, eta=0.5, spacing="logsnr")


def per_clip(model, alpha):
    p = predict(
        load_checkpoint(f"{SUITE}/{model}.pt"), te.clips, alpha, **kw
    ).trajectories
    p = p.to(torch.float64)
    ade = (p - gt[:, None]).norm(dim=-1).mean(-1).min(1).values.numpy()
    n, k = p.shape[:2]
    x = p.reshape(n, k, -1)
    y = gt.reshape(n, 1, -1)
    es = (
        (x - y).norm(dim=-1).mean(1) - 0.5 * torch.cdist(x, x).sum((1, 2)) / (k * (k - 1))
    ).numpy()
    return ade, es


R = {}
for name, model, alpha in [
    ("nosvo", "nosvo", None),
    ("post", "post", te.draws),
    ("oracle", "true", te.alpha),
    ("fix45", "post", math.radians(45)),
]:
    t0 = time.time()
    R[name] = per_clip(model, alpha)
    print(
        name,
        f"minADE {R[name][0].mean():.4f} ES {R[name][1].mean():.4f} ({time.time() - t0:.0f} s)",
        flush=True,
    )
scenes = np.asarray(te.scene)
us = np.unique(scenes)
idx = [np.flatnonzero(scenes == s) for s in us]
rng = np.random.default_rng(0)
B = 4000


def stat(sel):
    out = []
    for j in (0, 1):
        c, p, o, f = (R[n][j][sel].mean() for n in ("nosvo", "post", "oracle", "fix45"))
        out += [100 * (1 - p / c), (c - p) / (c - o), 100 * (1 - p / f)]
    return out


pt = stat(np.arange(len(te)))
bs = np.array(
    [stat(np.concatenate([idx[i] for i in rng.integers(0, len(us), len(us))])) for _ in range(B)]
)
lab = [
    "minADE gain vs nosvo %",
    "gap closed minADE",
    "minADE gain vs fixed45 %",
    "ES gain vs nosvo %",
    "gap closed ES",
    "ES gain vs fixed45 %",
]
for name, v, b in zip(lab, pt, bs.T, strict=False):
    lo, hi = np.percentile(b, [5, 95])
    print(f"{name:<26s} {v:.3f}  90% CI (scene bootstrap) {lo:.3f} .. {hi:.3f}")
