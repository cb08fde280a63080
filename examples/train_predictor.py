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

``--data sim`` trains and evaluates on simulator merge clips instead
(:func:`diffusion.simdata.simulated_clips`: ``--n-scenes`` scenes, split 70/30 by vehicle
with :func:`svo_infer.data.split`); the full model is trained and evaluated with each clip's
SVO posterior draws (grid method, from :func:`svo_infer.estimate`), and a second model
conditioned on the true α adds the rows "SocialTraj (true alpha)"::

    python examples/train_predictor.py --data sim --n-scenes 400 --steps 50 \\
        --channels 16,32,32,64 --iterations 600 --k 10 --out predictor_sim

``--data interactions`` runs the "does SVO help prediction?" suite (:mod:`diffusion.experiment`,
``experiments/svo_helps_prediction/``): the
two-interaction clips of :mod:`svo_infer.sim.interactions` (the SVO posterior comes from the
target's whole track, which holds an earlier meeting), split 7:1:2 by scene (seed 7), the
model suite trained with validation loss and early stopping, and every table (minADE/minFDE,
energy score, KDE NLL, 90 % coverage, the claim, the epistemic share by posterior sd, DDPM vs
DDIM) and figure written to ``--out``::

    python examples/train_predictor.py --data interactions --n-scenes 3600 --size small \
        --iterations 20000 --k 20 --out predictor_interactions
"""

from __future__ import annotations

import argparse
import math
import os

import numpy as np
import pandas as pd
import torch

from diffusion import (
    DiffusionConfig,
    TrainConfig,
    evaluate,
    make_toy_clips,
    min_ade,
    min_fde,
    predict,
    save_checkpoint,
    toy_posterior_draws,
    train,
    trajectory_metrics,
    write_report,
)


def main(argv=None):
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument(
        "--data", choices=["toy", "sim", "interactions"], default="toy", help="clip source"
    )
    p.add_argument(
        "--size",
        choices=["paper", "small", "tiny"],
        default="small",
        help="model size of --data interactions",
    )
    p.add_argument("--variants", default=None, help="--data interactions: subset of the suite")
    p.add_argument("--n-scenes", type=int, default=400, help="simulator scenes (--data sim)")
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

    if args.data == "interactions":
        from diffusion.experiment import VARIANTS, evaluate_suite, load_data, train_variant

        _, splits = load_data(args.n_scenes, args.seed, progress=not args.quiet)
        names = args.variants.split(",") if args.variants else list(VARIANTS)
        for name in names:
            train_variant(
                name,
                splits,
                args.out,
                size=args.size,
                steps=args.steps,
                iterations=args.iterations,
                lr=args.lr,
                seed=args.seed,
                val_every=max(1, min(250, args.iterations // 4)),
                progress=not args.quiet,
            )
        tables = evaluate_suite(
            args.out,
            splits,
            k=args.k,
            sample_steps=args.sample_steps or min(20, args.steps),
            ddpm_clips=min(300, len(splits["test"])),
            seed=args.seed,
        )
        if not args.quiet:
            print(tables["main"][["Model", "minADE", "minFDE", "ES"]].to_string(index=False))
        return tables

    true_tr = true_te = None
    if args.data == "sim":
        from diffusion.simdata import simulated_clips
        from svo_infer.data import split

        sim = simulated_clips(args.n_scenes, seed=args.seed, progress=not args.quiet)
        tr_c, _, te_c = split(sim.clips, (0.7, 0.0, 0.3), seed=args.seed)
        tr, te = sim[sim.index_of(tr_c)], sim[sim.index_of(te_c)]
        train_clips, test_clips = tr.clips, te.clips
        draws_tr, draws_te = tr.draws, te.draws
        true_tr, true_te = tr.alpha, te.alpha
        if not args.quiet:
            print(
                f"simulator: {len(sim)} clips ({len(tr)} train / {len(te)} test), "
                f"simulated in {sim.info['sim_s']:.1f} s, posteriors in "
                f"{sim.info['posterior_s']:.1f} s{' (cached)' if sim.info['cached'] else ''}"
            )
    else:
        clips, alpha = make_toy_clips(args.n_train + args.n_test, seed=args.seed)
        draws = toy_posterior_draws(alpha, 100, seed=args.seed + 1)
        n = args.n_train
        train_clips, test_clips = clips[:n], clips[n:]
        draws_tr, draws_te = draws[:n], draws[n:]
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

    def fit(name, alpha=None, **flags):
        cfg = DiffusionConfig(steps=args.steps, channels=channels, **flags)
        a = (draws_tr if alpha is None else alpha) if cfg.use_svo else None
        res = train(train_clips, a, cfg, tc)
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
        draws_te,
        vanilla=vanilla,
        no_plan=no_plan,
        k=args.k,
        solver=args.sampler,
        steps=args.sample_steps,
        seed=args.seed,
        dataset=args.data,
        progress=not args.quiet,
    )
    figure_clips, figure_kw = 3, {}
    if args.data == "sim":
        # a model conditioned on the true alpha (the oracle SVO), same settings
        oracle = fit("true_alpha", alpha=true_tr)
        s = ev.settings
        pt = predict(
            oracle,
            test_clips,
            true_te,
            k=args.k,
            solver=s["sampler"],
            steps=s["steps"],
            seed=args.seed,
        )
        gt = test_clips.target_future
        row = {"Model": "SocialTraj (true alpha)"}
        row.update(trajectory_metrics(pt.trajectories, gt, test_clips.dt, s["rmse_on"]))
        ev.main = pd.concat([ev.main, pd.DataFrame([row])], ignore_index=True)
        ev.ablation = pd.concat(
            [
                ev.ablation,
                pd.DataFrame(
                    [
                        {
                            "Variant": "SocialTraj (true alpha)",
                            "ADE": min_ade(pt.trajectories, gt),
                            "FDE": min_fde(pt.trajectories, gt),
                            "Steps": s["steps"],
                        }
                    ]
                ),
            ],
            ignore_index=True,
        )
        # figure: one merged-on clip per true alpha, samples coloured over the prior support
        merges = te.merges
        figure_clips = []
        for a in np.unique(true_te):
            hit = np.flatnonzero((np.abs(true_te - a) < 1e-9) & merges)
            if len(hit):
                figure_clips.append(int(hit[0]))
        figure_kw = dict(
            lane_width=3.7,
            alpha_range=(-math.pi / 2, math.pi),
            alpha_true=true_te,
            title="SocialTraj on simulator merges: posterior-alpha model",
        )
        from diffusion import plot_predictions

        extra = plot_predictions(
            test_clips,
            pt,
            os.path.join(args.out, "predictions_true_alpha.png"),
            indices=figure_clips,
            lane_width=3.7,
            alpha_range=(0.0, 3 * math.pi / 4),
            alpha_true=true_te,
            title="SocialTraj on simulator merges: true-alpha model",
        )
    paths = write_report(
        ev, args.out, clips=test_clips, figure_clips=figure_clips, figure_kw=figure_kw
    )
    if args.data == "sim":
        paths.append(extra)
    print(ev.main.to_string(index=False, float_format=lambda v: f"{v:.3f}"))
    print(ev.ablation.to_string(index=False, float_format=lambda v: f"{v:.3f}"))
    print("wrote:", ", ".join(paths))
    return ev


if __name__ == "__main__":
    main()
