"""Train and evaluate the SVO-conditioned diffusion predictor on toy merge clips.

Reproduces, on the toy generator (:mod:`diffusion.toy`), the pipeline of Stage 2 of
SocialTraj — Zhou, Peng, Ma, *SocialTraj: two-stage socially-aware trajectory prediction
for autonomous driving via conditional diffusion model* (``paper/socialtraj.tex``, Sec.
III-D, Table I, Sec. IV-E/F): a conditional DDPM over the target's 25-step future,
conditioned on posterior SVO draws, the history and the ego's plan; the main table
(against constant-velocity and constant-acceleration baselines), the RMSE table, the
ablation table (vanilla DDPM, fixed α ∈ {0°, 45°, 90°}, no EV plan, fewer steps) and a
figure of predicted trajectories over the road.

The paper's settings are the defaults of :class:`diffusion.DiffusionConfig` (T = 200,
channels 64-128-256-512); on a laptop CPU use small ones, e.g.::

    python examples/train_predictor.py --steps 50 --channels 16,32,32,64 \\
        --iterations 400 --n-train 500 --n-test 100 --k 10 --out predictor_out
"""

from __future__ import annotations

import argparse
import os

import numpy as np
import torch

from diffusion import (
    DiffusionConfig,
    TrainConfig,
    evaluate,
    make_toy_clips,
    save_checkpoint,
    toy_posterior_draws,
    train,
    write_report,
)


def main(argv=None):
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--n-train", type=int, default=2000, help="training clips")
    p.add_argument("--n-test", type=int, default=400, help="held-out clips")
    p.add_argument("--iterations", type=int, default=3000, help="optimiser steps per model")
    p.add_argument("--steps", type=int, default=200, help="diffusion steps T")
    p.add_argument("--channels", default="64,128,256,512", help="U-Net channel widths")
    p.add_argument("--k", type=int, default=20, help="samples per clip")
    p.add_argument("--sampler", choices=["ddpm", "ddim"], default="ddim")
    p.add_argument("--sample-steps", type=int, default=None)
    p.add_argument("--lr", type=float, default=2e-4)
    p.add_argument("--no-ablations", action="store_true", help="train only the full model")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=0, help="torch threads (0: leave as is)")
    p.add_argument("--out", default="predictor_out", help="output folder")
    p.add_argument("--quiet", action="store_true")
    args = p.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)

    clips, alpha = make_toy_clips(args.n_train + args.n_test, seed=args.seed)
    draws = toy_posterior_draws(alpha, 100, seed=args.seed + 1)
    n = args.n_train
    train_clips, test_clips = clips[:n], clips[n:]
    channels = tuple(int(c) for c in args.channels.split(","))
    curriculum = (max(1, args.steps // 2), args.steps)
    tc = TrainConfig(
        iterations=args.iterations,
        lr=args.lr,
        curriculum=curriculum,
        seed=args.seed,
        progress=not args.quiet,
    )
    os.makedirs(args.out, exist_ok=True)

    def fit(name, **flags):
        cfg = DiffusionConfig(steps=args.steps, channels=channels, **flags)
        res = train(train_clips, draws[:n] if cfg.use_svo else None, cfg, tc)
        save_checkpoint(os.path.join(args.out, f"{name}.pt"), res)
        if not args.quiet:
            print(f"{name}: final loss {np.mean(res.losses[-50:]):.4f}")
        return res.predictor

    full = fit("full")
    vanilla = None if args.no_ablations else fit("vanilla", use_svo=False, use_plan=False)
    no_plan = None if args.no_ablations else fit("no_plan", use_plan=False)
    ev = evaluate(
        full,
        test_clips,
        draws[n:],
        vanilla=vanilla,
        no_plan=no_plan,
        k=args.k,
        sampler=args.sampler,
        steps=args.sample_steps,
        seed=args.seed,
        progress=not args.quiet,
    )
    paths = write_report(ev, args.out, clips=test_clips)
    print(ev.main.to_string(index=False, float_format=lambda v: f"{v:.3f}"))
    print(ev.ablation.to_string(index=False, float_format=lambda v: f"{v:.3f}"))
    print("wrote:", ", ".join(paths))
    return ev


if __name__ == "__main__":
    main()
