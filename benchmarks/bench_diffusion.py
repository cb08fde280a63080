"""Benchmark the diffusion predictor: sampling throughput and the ADE cost of fewer steps.

Prints a markdown table: trajectories per second for a batch of 64 clips × K = 20 (1,280
trajectories) per solver — DDPM at T = 200 steps, DDIM (η = 0) at T/5 and T/10, and the
few-step solvers of :data:`diffusion.experiment.FAST_SOLVERS` (respaced ancestral DDPM,
DDIM, DPM-Solver++(2M), SDE-DPM-Solver++(2M); the settings chosen on the validation split
of the "does SVO help prediction?" suite) at T/5 and T/10 — each with its minADE_20 on
held-out toy clips, that ADE relative to DDPM's and its speed relative to DDPM's; and training iterations per second (batch 64). The
model is trained briefly on toy clips (:mod:`diffusion.toy`) first so that the ADE comparison
means something. ``--quick`` uses small channels and a short training run (CI-sized); without
it the paper's channels 64-128-256-512 are used.

``--quick`` (or ``--interactions N``) also runs the "does SVO help prediction?" suite at the
small size on a
small two-interaction data set (:mod:`diffusion.experiment`; N scenes, default 60, cached under
``.cache/svo_infer``): training iterations/s per model, sampling trajectories/s per solver
(:func:`diffusion.experiment.solver_configs`) and the main table (minADE/minFDE_20, energy
score, KDE NLL, 90 % coverage) with the claim's ratios. These are smoke-sized (a few hundred
iterations, ~40 held-out clips); the converged full-data figures come from ``svo-infer predict
experiment`` and ``experiments/svo_helps_prediction/solver_choice.py``
(experiments/svo_helps_prediction/README.md). ``--suite DIR`` prints the tables a finished
suite wrote.

``--quick`` (or ``--sim``) also measures the ADE cost of fewer steps on a model trained on
simulator merge clips (:func:`diffusion.simdata.simulated_clips`, 160 scenes, true α; cached
after the first run): minADE_10 on the held-out vehicles for DDPM at T = 50 and the other
solvers at T/5 = 10 steps.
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
from diffusion.experiment import FAST_SOLVERS, solver_configs, solver_label


def _kw(c):
    return dict(
        solver=c["kind"],
        steps=c["steps"],
        variance=c.get("variance", "beta"),
        eta=c.get("eta", 0.0),
        spacing=c.get("spacing", "time"),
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
    p.add_argument(
        "--interactions",
        type=int,
        default=None,
        metavar="N",
        help="scenes of the SVO-helps-prediction suite table (default 60 with --quick)",
    )
    p.add_argument("--suite", default=None, help="print the tables of a finished suite folder")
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
    for c in solver_configs(args.steps, FAST_SOLVERS, (5, 10)):
        t0 = time.perf_counter()
        pr = predict(res.predictor, te, draws[1000:], k=args.k, seed=0, **_kw(c))
        dt = time.perf_counter() - t0
        rows.append(
            (
                solver_label(c),
                c["steps"],
                args.clips * args.k / dt,
                dt,
                min_ade(pr.trajectories, gt),
            )
        )
    ref, ref_rate = rows[0][4], rows[0][2]
    print(
        f"Diffusion predictor on {platform.processor() or platform.machine()}, "
        f"{torch.get_num_threads()} thread(s), channels {'-'.join(map(str, channels))}, "
        f"T = {args.steps}, {args.clips} clips x K = {args.k}; model trained {iters} iterations\n"
    )
    print(
        "| sampler | steps | trajectories/s | wall [s] | minADE_20 [m] | ADE vs DDPM | speed vs DDPM |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for name, steps, rate, dt, ade in rows:
        print(
            f"| {name} | {steps} | {rate:,.0f} | {dt:.2f} | {ade:.3f} | {ade / ref:.2f}x | "
            f"{rate / ref_rate:.1f}x |"
        )
    print(f"\ntraining: {train_rate:.1f} iterations/s (batch 64)")
    if (args.quick or args.sim) and not args.no_sim:
        sim_table()
    n_ix = args.interactions if args.interactions is not None else (60 if args.quick else 0)
    if n_ix:
        interaction_table(n_ix)
    if args.suite:
        import os

        for name in ("main_table.md", "samplers.md", "epistemic.md"):
            path = os.path.join(args.suite, name)
            if os.path.exists(path):
                print("\n" + open(path).read())


def interaction_table(n_scenes=60, iterations=300, steps=50, k=20):
    """The SVO-helps-prediction suite at the small size on a small two-interaction data set."""
    import os
    import tempfile

    from diffusion.experiment import claim, evaluate_suite, load_data, train_variant

    t0 = time.perf_counter()
    data, splits = load_data(n_scenes, 0, chunk_size=20)
    gen_s = time.perf_counter() - t0
    out = tempfile.mkdtemp(prefix="bench-suite-")
    rates = []
    for name in ("post", "nosvo", "true", "reg"):
        c = train_variant(
            name,
            splits,
            out,
            size="small",
            steps=steps,
            iterations=iterations,
            batch_size=256,
            val_every=100,
            patience=0,
        )
        rates.append((name, c["it_per_s"], c["it_per_s"] * 256))
    tables = evaluate_suite(out, splits, k=k, sample_steps=steps // 5, ddpm_clips=20, figures=False)
    print(
        f"\nSVO-helps-prediction suite, small size (16-32-32-64), T = {steps}, "
        f"{iterations} iterations, "
        f"batch 256, on {len(data)} two-interaction clips ({data.info['n_scenes']} scenes; "
        f"{', '.join(f'{k} {len(v)}' for k, v in splits.items())}; data "
        f"{'from cache' if data.info['cached_chunks'] == data.info['n_chunks'] else f'made in {gen_s:.0f} s'})\n"
    )
    print("| model | training it/s | clips/s |\n| --- | --- | --- |")
    for name, r, cps in rates:
        print(f"| {name} | {r:.2f} | {cps:.0f} |")
    sm = tables["samplers"]
    print(
        "\n| sampler | steps | trajectories/s | minADE_20 [m] | ADE vs DDPM | speed vs DDPM |\n"
        "| --- | --- | --- | --- | --- | --- |"
    )
    for _, r in sm.iterrows():
        print(
            f"| {r['sampler']} | {r['steps']} | {r['trajectories/s']:.0f} | {r['minADE']:.3f} | "
            f"{r['minADE vs DDPM']:.2f}x | {r['speed vs DDPM']:.1f}x |"
        )
    m = tables["main"]
    print(
        "\n| model | minADE | minFDE | ES | NLL@3s | cov90@3s | cov90@5s |\n"
        "| --- | --- | --- | --- | --- | --- | --- |"
    )
    for r in m.itertuples(index=False):
        d = r._asdict()
        print(
            f"| {d['Model']} | {d['minADE']:.3f} | {d['minFDE']:.3f} | {d['ES']:.3f} | "
            f"{m.loc[m.Model == d['Model'], 'NLL@3s'].iloc[0]:.2f} | "
            f"{m.loc[m.Model == d['Model'], 'cov90@3s'].iloc[0]:.2f} | "
            f"{m.loc[m.Model == d['Model'], 'cov90@5s'].iloc[0]:.2f} |"
        )
    c = claim(m)
    print(
        "\nclaim (smoke size): "
        + ", ".join(
            f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}"
            for k, v in c.items()
            if k != "control"
        )
    )
    del os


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
    for c in solver_configs(steps, FAST_SOLVERS, (5,)):
        t0 = time.perf_counter()
        pr = predict(pred, te.clips, te.alpha, k=k, seed=0, **_kw(c))
        rows.append(
            (solver_label(c), c["steps"], time.perf_counter() - t0, min_ade(pr.trajectories, gt))
        )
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
