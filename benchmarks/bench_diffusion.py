"""Benchmark the diffusion predictor: sampling throughput and the ADE cost of fewer steps.

Prints a markdown table: trajectories per second for a batch of 64 clips × K = 20 (1,280
trajectories) with DDPM at T = 200 steps against DDIM at 20 and 50 steps, each with its
minADE_20 on held-out toy clips and that ADE relative to DDPM's; and training iterations per
second (batch 64). The model is trained briefly on toy clips (:mod:`diffusion.toy`) first so
that the ADE comparison means something. ``--quick`` uses small channels and a short
training run (CI-sized); without it the paper's channels 64-128-256-512 are used.

``--quick`` (or ``--sim``) also measures the ADE cost of fewer steps on a model trained on
simulator merge clips (:func:`diffusion.simdata.simulated_clips`, 160 scenes, true α; cached
after the first run): minADE_10 on the held-out vehicles for DDPM at T = 50 and DDIM at 20
and 10 steps.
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
    p.add_argument("--sim", action="store_true", help="the simulator ADE table (on in --quick)")
    p.add_argument("--no-sim", action="store_true", help="skip the simulator table")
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
    if (args.quick or args.sim) and not args.no_sim:
        sim_table()


def sim_table(n_scenes=160, iterations=300, steps=50, k=10):
    """ADE cost of fewer steps on a model trained on simulator clips (true α)."""
    from diffusion.simdata import simulated_clips
    from svo_infer.data import split

    t0 = time.perf_counter()
    sim = simulated_clips(n_scenes, seed=0)
    gen_s = time.perf_counter() - t0
    tr_c, _, te_c = split(sim.clips, (0.7, 0.0, 0.3), seed=0)
    tr, te = sim[sim.index_of(tr_c)], sim[sim.index_of(te_c)]
    cfg = DiffusionConfig(steps=steps, channels=(16, 32, 32, 64), hidden_dim=32)
    tc = TrainConfig(iterations=iterations, lr=2e-3, curriculum=(steps // 2, steps), progress=False)
    t0 = time.perf_counter()
    pred = train(tr.clips, tr.alpha, cfg, tc).predictor
    train_s = time.perf_counter() - t0
    gt = te.clips.target_future
    rows = []
    for name, kind, n in (("DDPM", "ddpm", steps), ("DDIM", "ddim", 20), ("DDIM", "ddim", 10)):
        t0 = time.perf_counter()
        pr = predict(pred, te.clips, te.alpha, k=k, sampler=kind, steps=n, seed=0)
        rows.append((name, n, time.perf_counter() - t0, min_ade(pr.trajectories, gt)))
    from diffusion import constant_velocity

    cv = min_ade(constant_velocity(te.clips), gt)
    print(
        f"\nSimulator merge clips ({len(tr)} train / {len(te)} held-out, data "
        f"{'from cache' if sim.info['cached'] else f'generated in {gen_s:.1f} s'}); "
        f"true-alpha model 16-32-32-64, T = {steps}, {iterations} iterations "
        f"({train_s:.1f} s); constant velocity minADE {cv:.3f} m\n"
    )
    print(f"| sampler | steps | wall [s] | minADE_{k} [m] | ADE vs DDPM |")
    print("| --- | --- | --- | --- | --- |")
    ref = rows[0][3]
    for name, n, dt, ade in rows:
        print(f"| {name} | {n} | {dt:.2f} | {ade:.3f} | {ade / ref:.2f}x |")


if __name__ == "__main__":
    main()
