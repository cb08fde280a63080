"""Benchmark the diffusion predictor: sampling throughput and the ADE cost of fewer steps.

Prints a markdown table: trajectories per second for a batch of 64 clips × K = 20 (1,280
trajectories) with DDPM at T = 200 steps against DDIM at 20 and 50 steps, each with its
minADE_20 on held-out toy clips and that ADE relative to DDPM's; and training iterations per
second (batch 64). The model is trained briefly on toy clips (:mod:`diffusion.toy`) first so
that the ADE comparison means something. ``--quick`` uses small channels and a short
training run (CI-sized); without it the paper's channels 64-128-256-512 are used.
"""

from __future__ import annotations

import argparse
import platform
import time

import torch

from diffusion import (
    DiffusionConfig,
    TrainConfig,
    make_toy_clips,
    min_ade,
    predict,
    toy_posterior_draws,
    train,
)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="small model, short training")
    p.add_argument("--clips", type=int, default=64)
    p.add_argument("--k", type=int, default=20)
    p.add_argument("--steps", type=int, default=200, help="T (DDPM steps)")
    p.add_argument("--channels", default=None, help="default 64,128,256,512 (16,32,32,64 quick)")
    p.add_argument("--iterations", type=int, default=None, help="training iterations")
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    channels = args.channels or ("16,32,32,64" if args.quick else "64,128,256,512")
    channels = tuple(int(c) for c in channels.split(","))
    iters = args.iterations or (300 if args.quick else 2000)

    clips, alpha = make_toy_clips(1000 + args.clips, seed=11)
    draws = toy_posterior_draws(alpha, 100, seed=12)
    tr, te = clips[:1000], clips[1000:]
    cfg = DiffusionConfig(steps=args.steps, channels=channels, hidden_dim=32 if args.quick else 64)
    tc = TrainConfig(
        iterations=iters,
        lr=2e-3 if args.quick else 5e-4,
        progress=False,
        curriculum=(args.steps // 2, args.steps),
    )
    t0 = time.perf_counter()
    res = train(tr, draws[:1000], cfg, tc)
    train_rate = iters / (time.perf_counter() - t0)

    rows = []
    gt = te.target_future
    for name, kind, steps in (
        ("DDPM", "ddpm", args.steps),
        ("DDIM", "ddim", 50),
        ("DDIM", "ddim", 20),
    ):
        t0 = time.perf_counter()
        pr = predict(res.predictor, te, draws[1000:], k=args.k, sampler=kind, steps=steps, seed=0)
        dt = time.perf_counter() - t0
        rows.append((name, steps, args.clips * args.k / dt, dt, min_ade(pr.trajectories, gt)))
    ref = rows[0][4]
    print(
        f"Diffusion predictor on {platform.processor() or platform.machine()}, "
        f"{torch.get_num_threads()} thread(s), channels {'-'.join(map(str, channels))}, "
        f"T = {args.steps}, {args.clips} clips x K = {args.k}; model trained {iters} iterations\n"
    )
    print("| sampler | steps | trajectories/s | wall [s] | minADE_20 [m] | ADE vs DDPM |")
    print("| --- | --- | --- | --- | --- | --- |")
    for name, steps, rate, dt, ade in rows:
        print(f"| {name} | {steps} | {rate:,.0f} | {dt:.2f} | {ade:.3f} | {ade / ref:.2f}x |")
    print(f"\ntraining: {train_rate:.1f} iterations/s (batch 64)")


if __name__ == "__main__":
    main()
