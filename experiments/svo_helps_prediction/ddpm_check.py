"""The claim's three models (no SVO, posterior draws, true α) with the DDPM solver (T = 200
steps) on the first ``--clips`` clips of the evaluation subset of the test split (the same
subset rule as ``svo-infer predict evaluate --suite ... --eval-clips 400``:
:func:`diffusion.experiment.scene_subset`). Prints a markdown table (metres, NLL in nats).

    python experiments/svo_helps_prediction/ddpm_check.py --suite out/svo_helps_prediction \
        --clips 160
"""

from __future__ import annotations

import argparse
import os

import numpy as np
import torch

from diffusion import full_metrics, load_checkpoint, predict
from diffusion.experiment import load_data, scene_subset


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--suite", required=True)
    p.add_argument("--scenes", type=int, default=3600)
    p.add_argument("--eval-clips", type=int, default=400)
    p.add_argument("--clips", type=int, default=160)
    p.add_argument("--k", type=int, default=20)
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    _, sp = load_data(a.scenes, 0)
    te = scene_subset(sp["test"], a.eval_clips)
    te = te[np.arange(min(a.clips, len(te)))]
    gt = te.clips.target_future
    print(f"DDPM-200, K = {a.k}, {len(te)} test clips")
    print(
        "| model | minADE | minFDE | ES | NLL@5s | cov90@5s |\n| --- | --- | --- | --- | --- | --- |"
    )
    for name, alpha in (("nosvo", None), ("post", te.draws), ("true", te.alpha)):
        m = load_checkpoint(os.path.join(a.suite, f"{name}.pt"))
        pr = predict(m, te.clips, alpha, k=a.k, solver="ddpm", seed=0)
        r = full_metrics(pr.trajectories, gt)
        print(
            f"| {name} | {r['minADE']:.3f} | {r['minFDE']:.3f} | {r['ES']:.3f} | "
            f"{r['NLL@5s']:.3f} | {r['cov90@5s']:.3f} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
