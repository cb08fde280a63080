"""``svo-infer predict train|sample|evaluate``: the diffusion predictor's command line.

Wire it into a parent parser with :func:`register`::

    parser = argparse.ArgumentParser(prog="svo-infer")
    sub = parser.add_subparsers(dest="command")
    diffusion.cli.register(sub)
    args = parser.parse_args()
    args.func(args)

Clips come either from the toy generator (``--toy N --data-seed S``; α draws are then
synthesised around the true α) or from an ``.npz`` file written by
:meth:`Clips.save <svo_infer.data.containers.Clips.save>` (``--clips``; read with
:meth:`Clips.load <svo_infer.data.containers.Clips.load>`), with posterior α draws from ``--alpha`` (``.npy`` (N, S), or ``.npz`` with ``draws`` shaped
(N, S) or (chains, draws, N)).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import sys

import numpy as np

__all__ = ["register", "main"]


def _load_alpha(path):
    if path.endswith(".npz"):
        with np.load(path, allow_pickle=False) as z:
            if "draws" not in z:
                raise ValueError(f"{path}: expected an array named 'draws'")
            d = z["draws"]
        if d.ndim == 3:
            return type("Posterior", (), {"draws": d})()
        return d
    return np.load(path, allow_pickle=False)


def _data(args):
    from .toy import make_toy_clips, toy_posterior_draws

    if getattr(args, "data", None):
        from .recordings import clips_from_recordings

        reward = None
        if getattr(args, "reward", None):
            from svo_infer import RewardModel

            reward = RewardModel.load(args.reward)
        rc = clips_from_recordings(
            args.data, reward=reward, seed=args.seed, progress=not args.quiet
        )
        return rc.clips, rc.draws
    if args.clips:
        from svo_infer import Clips

        clips = Clips.load(args.clips)
        alpha = _load_alpha(args.alpha) if args.alpha else None
        return clips, alpha
    if not args.toy:
        raise SystemExit(
            "svo-infer predict: give --data FILE..., --clips FILE (with --alpha FILE) or --toy N"
        )
    clips, true_alpha = make_toy_clips(args.toy, seed=args.data_seed)
    return clips, toy_posterior_draws(true_alpha, 100, seed=args.data_seed + 1)


def _add_data_args(p):
    g = p.add_argument_group("data")
    g.add_argument(
        "--data",
        nargs="+",
        metavar="FILE",
        help="recordings any svo_infer loader reads (NGSIM, HighD, INTERACTION, CommonRoad): "
        "clips are cut and each target's SVO posterior is estimated from its track up to the "
        "clip's origin",
    )
    g.add_argument("--reward", help="reward JSON for the posteriors of --data (default weights)")
    g.add_argument("--clips", help="clips .npz (written by svo_infer Clips.save)")
    g.add_argument("--alpha", help="posterior α draws [rad]: .npy (N, S) or .npz 'draws'")
    g.add_argument("--toy", type=int, default=0, metavar="N", help="use N toy merge clips")
    g.add_argument("--data-seed", type=int, default=0, help="toy generator seed (default 0)")
    p.add_argument("--seed", type=int, default=0, help="training / sampling seed (default 0)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")


_SAMPLER_CHOICES = ["ddim", "ddpm", "dpmpp2m", "dpmpp2m-sde"]
_SAMPLER_HELP = (
    "ddpm: ancestral (stochastic; respaced below T steps), ddim: DDIM (deterministic at "
    "--eta 0), dpmpp2m: DPM-Solver++(2M) (deterministic), dpmpp2m-sde: its SDE variant "
    "(stochastic)"
)


def _add_sampler_options(p):
    """--eta, --spacing, --ddpm-variance (shared by every command that samples)."""
    p.add_argument("--eta", type=float, default=0.0, help="DDIM's eta (0: deterministic)")
    p.add_argument(
        "--spacing",
        choices=["time", "logsnr"],
        default="time",
        help="kept timesteps below T: uniform in time (default) or in log-SNR",
    )
    p.add_argument(
        "--ddpm-variance",
        choices=["beta", "posterior"],
        default="beta",
        help="DDPM's step variance: beta_t (default) or the posterior variance",
    )


def _sampler_kw(args) -> dict:
    return dict(
        eta=getattr(args, "eta", 0.0),
        spacing=getattr(args, "spacing", "time"),
        variance=getattr(args, "ddpm_variance", "beta"),
    )


def _add_sampler_args(p, default="ddim"):
    p.add_argument("--k", type=int, default=20, help="α draws (samples) per clip (default 20)")
    p.add_argument("--sampler", choices=_SAMPLER_CHOICES, default=default, help=_SAMPLER_HELP)
    p.add_argument(
        "--sample-steps",
        type=int,
        default=None,
        help="reverse steps (default: T for DDPM, min(50, T) for the others)",
    )
    _add_sampler_options(p)


def _cmd_train(args):
    import os

    from .features import as_alpha_draws
    from .model import DiffusionConfig
    from .train import TrainConfig, plot_training, save_checkpoint, train

    clips, alpha = _data(args)
    size = {}
    if args.size:
        from .experiment import SIZES

        size = dict(SIZES[args.size])
    if args.channels:
        size["channels"] = tuple(int(c) for c in args.channels.split(","))
    if args.dilations:
        size["dilations"] = tuple(int(d) for d in args.dilations.split(","))
    cfg = DiffusionConfig(
        steps=args.steps,
        **size,
        use_svo=not args.no_svo,
        use_plan=not args.no_plan,
        use_history=not args.no_history,
    )
    cur = None if args.no_curriculum else (min(args.curriculum_min, args.steps), args.steps)
    tc = TrainConfig(
        iterations=args.iterations,
        batch_size=args.batch_size,
        lr=args.lr,
        ema_decay=args.ema,
        curriculum=cur,
        seed=args.seed,
        progress=not args.quiet,
        val_every=args.val_every,
        patience=args.patience,
        device=_device(args.device),
    )
    val_clips = val_alpha = None
    if args.val_fraction > 0 and len(clips) >= 10:
        from svo_infer import split

        tr, va, _ = split(clips, (1 - args.val_fraction, args.val_fraction, 0.0), seed=7)
        pos = {
            k: i
            for i, k in enumerate(
                zip(
                    map(str, clips.recording),
                    clips.target_id.tolist(),
                    clips.start_frame.tolist(),
                    strict=True,
                )
            )
        }

        def rows(c):
            keys = zip(
                map(str, c.recording), c.target_id.tolist(), c.start_frame.tolist(), strict=True
            )
            return np.array([pos[k] for k in keys])

        a_all = None if alpha is None else as_alpha_draws(alpha, len(clips)).numpy()
        if len(va) and len(tr) >= 2:
            val_clips, val_alpha = va, None if a_all is None else a_all[rows(va)]
            clips, alpha = tr, None if a_all is None else a_all[rows(tr)]
    res = train(
        clips,
        alpha if cfg.use_svo else None,
        cfg,
        tc,
        val_clips=val_clips,
        val_alpha=val_alpha if cfg.use_svo else None,
    )
    save_checkpoint(args.out, res)
    curve = None
    if res.val_losses:
        curve = os.path.splitext(args.out)[0] + "-curve.png"
        plot_training({os.path.basename(args.out): res}, curve)
    if not args.quiet:
        extra = ""
        if res.val_losses:
            extra = (
                f", best validation loss {min(v for _, v in res.val_losses):.4f} at "
                f"iteration {res.best_iteration}{' (stopped early)' if res.stopped_early else ''}"
                f"; curve {curve}"
            )
        print(f"wrote {args.out} (final loss {np.mean(res.losses[-50:]):.4f}{extra})")
    return 0


def _device(name):
    if name == "auto":
        import torch

        return "cuda" if torch.cuda.is_available() else "cpu"
    return name


def _cmd_sample(args):
    from .predict import predict
    from .train import load_checkpoint

    pred = load_checkpoint(args.checkpoint)
    clips, alpha = _data(args)
    p = predict(
        pred,
        clips,
        alpha,
        k=args.k,
        m=args.m,
        solver=args.sampler,
        steps=args.sample_steps,
        seed=args.seed,
        progress=not args.quiet,
        **_sampler_kw(args),
    )
    np.savez(
        args.out,
        samples=p.samples.numpy(),
        alpha=p.alpha.numpy(),
        mean=p.mean.numpy(),
        aleatoric=p.aleatoric.numpy(),
        epistemic=p.epistemic.numpy(),
    )
    if not args.quiet:
        print(f"wrote {args.out}: samples {tuple(p.samples.shape)} (N, K, M, Tf, 2)")
    return 0


def _cmd_evaluate(args):
    from .evaluate import evaluate, write_report
    from .train import load_checkpoint

    if args.suite:  # the suite of `predict experiment`: every table
        args.out, args.evaluate_only, args.train_only = args.suite, True, False
        for k, v in dict(
            data_seed=0,
            cache=None,
            workers=0,
            variants=None,
            threads=1,
            ddpm_clips=300,
            eval_clips=None,
            chunk_size=200,
        ).items():
            if not hasattr(args, k):
                setattr(args, k, v)
        if args.sample_steps is None:
            args.sample_steps = 20
        return _cmd_experiment(args)
    if not args.checkpoint or not args.out:
        raise SystemExit("svo-infer predict evaluate: give --checkpoint and --out (or --suite DIR)")

    model = load_checkpoint(args.checkpoint)
    vanilla = load_checkpoint(args.vanilla) if args.vanilla else None
    no_plan = load_checkpoint(args.no_plan_model) if args.no_plan_model else None
    clips, alpha = _data(args)
    ev = evaluate(
        model,
        clips,
        alpha,
        vanilla=vanilla,
        no_plan=no_plan,
        k=args.k,
        solver=args.sampler,
        steps=args.sample_steps,
        seed=args.seed,
        dataset=args.dataset,
        progress=not args.quiet,
        **_sampler_kw(args),
    )
    paths = write_report(ev, args.out, clips=clips)
    if not args.quiet:
        print(ev.main.to_string(index=False, float_format=lambda v: f"{v:.3f}"))
        print(ev.ablation.to_string(index=False, float_format=lambda v: f"{v:.3f}"))
        print(json.dumps(paths, indent=1))
    return 0


@contextlib.contextmanager
def _progress_to_stdout(logger: str, on: bool):
    """While the block runs, ``logger``'s INFO records (the library's progress lines) go to
    stdout as bare messages, as the command's own output does (``on`` False: nothing added)."""
    log = logging.getLogger(logger)
    if not on:
        yield
        return
    handler = logging.StreamHandler(sys.stdout)
    handler.setFormatter(logging.Formatter("%(message)s"))
    level = log.level
    log.addHandler(handler)
    log.setLevel(logging.INFO)
    try:
        yield
    finally:
        log.removeHandler(handler)
        log.setLevel(level)


def _cmd_experiment(args):
    import torch

    from .experiment import VARIANTS, evaluate_suite, load_data, train_variant

    torch.set_num_threads(max(1, args.threads))
    client = None
    if args.workers:
        from svo_infer import local_client

        client = local_client(args.workers, threads_per_worker=1)
    try:
        data, splits = load_data(
            args.scenes,
            args.data_seed,
            cache_dir=args.cache,
            client=client,
            progress=not args.quiet,
            chunk_size=getattr(args, "chunk_size", 200),
        )
    finally:
        if client is not None:
            client.close()
            client.cluster.close()
    if not args.quiet:
        print(
            f"{len(data)} clips from {data.info['n_scenes']} scenes: "
            + ", ".join(f"{k} {len(v)}" for k, v in splits.items())
        )
    names = [n for n in args.variants.split(",") if n] if args.variants else list(VARIANTS)
    for n in names:
        if n not in VARIANTS:
            raise SystemExit(f"unknown variant {n!r}; choose from {', '.join(VARIANTS)}")
    if not args.evaluate_only:
        for n in names:
            c = train_variant(
                n,
                splits,
                args.out,
                size=args.size,
                steps=args.steps,
                iterations=args.iterations,
                batch_size=args.batch_size,
                lr=args.lr,
                ema=args.ema,
                val_every=args.val_every,
                patience=args.patience,
                device=_device(args.device),
                seed=args.seed,
                progress=not args.quiet,
                max_seconds=None if args.max_minutes is None else 60 * args.max_minutes,
            )
            if not args.quiet:
                print(
                    f"{n}: {c['iterations_run']} iterations in {c['seconds']:.0f} s "
                    f"({c['it_per_s']:.2f} it/s), best validation at {c['best_iteration']}"
                )
    if args.train_only:
        return 0
    with _progress_to_stdout("diffusion.experiment", not args.quiet):
        tables = evaluate_suite(
            args.out,
            splits,
            k=args.k,
            solver=args.sampler,
            sample_steps=args.sample_steps,
            solver_kw=_sampler_kw(args),
            ddpm_clips=args.ddpm_clips,
            seed=args.seed,
            progress=not args.quiet,
            eval_clips=getattr(args, "eval_clips", None),
        )
    if not args.quiet:
        for name, t in tables.items():
            print(f"\n## {name}")
            print(
                t.to_string(index=False, float_format=lambda v: f"{v:.3f}")
                if hasattr(t, "to_string")
                else json.dumps(t, indent=1)
            )
    return 0


def register(subparsers) -> argparse.ArgumentParser:
    """Add ``predict`` (with ``train``, ``sample``, ``evaluate``, ``experiment``) to an argparse
    subparsers object; each leaf sets ``func`` (call ``args.func(args)``). Returns the
    ``predict`` parser."""
    p = subparsers.add_parser(
        "predict",
        help="SVO-conditioned diffusion trajectory predictor",
        description="Train, sample and evaluate the diffusion predictor.",
    )
    sub = p.add_subparsers(dest="predict_command", metavar="{train,sample,evaluate,experiment}")
    sub.required = True
    _add_train_parser(sub)
    _add_sample_parser(sub)
    _add_evaluate_parser(sub)
    _add_experiment_parser(sub)
    return p


def _add_train_parser(sub):
    t = sub.add_parser("train", help="train a denoiser and write a checkpoint")
    _add_data_args(t)
    t.add_argument("--out", required=True, help="checkpoint path (.pt)")
    t.add_argument("--iterations", type=int, default=20000)
    t.add_argument("--steps", type=int, default=200, help="diffusion steps T (default 200)")
    t.add_argument("--curriculum-min", type=int, default=100, help="first T of the curriculum")
    t.add_argument("--no-curriculum", action="store_true")
    t.add_argument(
        "--size",
        choices=["paper", "small", "tiny"],
        default=None,
        help="model size (default: the paper's, channels 64-128-256-512)",
    )
    t.add_argument("--channels", default=None, help="U-Net widths (overrides --size)")
    t.add_argument("--dilations", default=None)
    t.add_argument(
        "--val-fraction",
        type=float,
        default=0.1,
        help="clips held out (by vehicle) for the validation loss and early stopping",
    )
    t.add_argument("--val-every", type=int, default=250)
    t.add_argument("--patience", type=int, default=10, help="evaluations without improvement")
    t.add_argument("--device", default="cpu", help="cpu (default), cuda, or auto")
    t.add_argument("--batch-size", type=int, default=64)
    t.add_argument("--lr", type=float, default=2e-4)
    t.add_argument("--ema", type=float, default=0.9999)
    t.add_argument("--no-svo", action="store_true", help="ablation: no SVO input")
    t.add_argument("--no-plan", action="store_true", help="ablation: no EV-plan input")
    t.add_argument("--no-history", action="store_true", help="ablation: no history input")
    t.set_defaults(func=_cmd_train)


def _add_sample_parser(sub):
    s = sub.add_parser("sample", help="sample K x M futures per clip into an .npz")
    _add_data_args(s)
    s.add_argument("--checkpoint", required=True)
    s.add_argument("--out", required=True, help="output .npz")
    s.add_argument("--m", type=int, default=1, help="trajectories per α draw (default 1)")
    _add_sampler_args(s)
    s.set_defaults(func=_cmd_sample)


def _add_evaluate_parser(sub):
    e = sub.add_parser("evaluate", help="metrics, baselines, ablations; tables and figure")
    _add_data_args(e)
    e.add_argument("--checkpoint", help="the full model")
    e.add_argument(
        "--suite",
        help="a folder trained by `predict experiment`: evaluate the whole "
        "suite on the held-out split of the two-interaction data (every table)",
    )
    e.add_argument("--scenes", type=int, default=3800, help="--suite: scenes of the data set")
    e.add_argument("--cache", default=None, help="--suite: data cache folder")
    e.add_argument("--chunk-size", type=int, default=200, help="--suite: scenes per data chunk")
    e.add_argument(
        "--eval-clips",
        type=int,
        default=None,
        help="--suite: a fixed random subset of about this many test clips",
    )
    e.add_argument(
        "--ddpm-clips",
        type=int,
        default=300,
        help="--suite: test clips of the sampler comparison table",
    )
    e.add_argument("--vanilla", help="checkpoint trained with --no-svo --no-plan")
    e.add_argument("--no-plan-model", help="checkpoint trained with --no-plan")
    e.add_argument("--out", help="output folder")
    e.add_argument("--dataset", default="toy", help="dataset label for the tables")
    _add_sampler_args(e, default="ddpm")
    e.set_defaults(func=_cmd_evaluate)


def _add_experiment_parser(sub):
    x = sub.add_parser(
        "experiment",
        help="does SVO help prediction? train the model suite on two-interaction clips and "
        "write every table",
        description="Simulate (or load from the cache) the two-interaction data set, split it "
        "7:1:2 by scene (seed 7), train the suite (post, true, nosvo, vanilla, noplan, reg) with "
        "validation loss and early stopping, and evaluate it on the test split: minADE/minFDE, "
        "RMSE@1-5 s, energy score, KDE NLL, 90 %% coverage, the claim, the epistemic share by "
        "posterior sd, the sampler comparison (DDPM, DDIM, DPM-Solver++). --evaluate-only "
        "re-evaluates a trained folder.",
    )
    x.add_argument("--out", required=True, help="suite folder (checkpoints, curves, tables)")
    x.add_argument("--scenes", type=int, default=3800, help="scenes (two clips each)")
    x.add_argument("--data-seed", type=int, default=0)
    x.add_argument("--cache", default=None, help="data cache folder (default .cache/svo_infer)")
    x.add_argument("--workers", type=int, default=0, help="Dask workers for the data (0: here)")
    x.add_argument("--chunk-size", type=int, default=200, help="scenes per cached data chunk")
    x.add_argument("--variants", default=None, help="comma-separated subset of the suite")
    x.add_argument("--size", choices=["paper", "small", "tiny"], default="paper")
    x.add_argument("--steps", type=int, default=200, help="diffusion steps T")
    x.add_argument("--iterations", type=int, default=20000, help="maximum iterations per model")
    x.add_argument("--batch-size", type=int, default=256)
    x.add_argument("--lr", type=float, default=1e-3)
    x.add_argument("--ema", type=float, default=0.999)
    x.add_argument("--val-every", type=int, default=250)
    x.add_argument("--patience", type=int, default=8)
    x.add_argument("--device", default="cpu", help="cpu (default), cuda, or auto")
    x.add_argument(
        "--max-minutes",
        type=float,
        default=None,
        help="wall-time budget per model (training stops when it is spent)",
    )
    x.add_argument("--threads", type=int, default=1, help="torch threads")
    x.add_argument("--k", type=int, default=20)
    x.add_argument("--sampler", choices=_SAMPLER_CHOICES, default="ddim", help=_SAMPLER_HELP)
    x.add_argument("--sample-steps", type=int, default=20)
    _add_sampler_options(x)
    x.add_argument(
        "--ddpm-clips", type=int, default=300, help="test clips of the sampler comparison table"
    )
    x.add_argument(
        "--eval-clips",
        type=int,
        default=None,
        help="evaluate on a fixed random subset of about this many test clips "
        "(whole scenes, seed 7; default: the whole test split)",
    )
    x.add_argument("--train-only", action="store_true")
    x.add_argument("--evaluate-only", action="store_true")
    x.add_argument("--seed", type=int, default=0)
    x.add_argument("--quiet", action="store_true")
    x.set_defaults(func=_cmd_experiment)


def main(argv=None) -> int:
    """Stand-alone entry point (``python -m diffusion.cli predict ...``)."""
    parser = argparse.ArgumentParser(prog="svo-infer")
    register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
