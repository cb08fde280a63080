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
import json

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

    if args.clips:
        from svo_infer.data.containers import Clips

        clips = Clips.load(args.clips)
        alpha = _load_alpha(args.alpha) if args.alpha else None
        return clips, alpha
    if not args.toy:
        raise SystemExit("svo-infer predict: give --clips FILE (with --alpha FILE) or --toy N")
    clips, true_alpha = make_toy_clips(args.toy, seed=args.data_seed)
    return clips, toy_posterior_draws(true_alpha, 100, seed=args.data_seed + 1)


def _add_data_args(p):
    g = p.add_argument_group("data")
    g.add_argument("--clips", help="clips .npz (written by svo_infer Clips.save)")
    g.add_argument("--alpha", help="posterior α draws [rad]: .npy (N, S) or .npz 'draws'")
    g.add_argument("--toy", type=int, default=0, metavar="N", help="use N toy merge clips")
    g.add_argument("--data-seed", type=int, default=0, help="toy generator seed (default 0)")
    p.add_argument("--seed", type=int, default=0, help="training / sampling seed (default 0)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")


def _add_sampler_args(p, default="ddim"):
    p.add_argument("--k", type=int, default=20, help="α draws (samples) per clip (default 20)")
    p.add_argument("--sampler", choices=["ddim", "ddpm"], default=default)
    p.add_argument(
        "--sample-steps",
        type=int,
        default=None,
        help="reverse steps (default: T for DDPM, min(50, T) for DDIM)",
    )


def _cmd_train(args):
    from .model import DiffusionConfig
    from .train import TrainConfig, save_checkpoint, train

    clips, alpha = _data(args)
    cfg = DiffusionConfig(
        steps=args.steps,
        channels=tuple(int(c) for c in args.channels.split(",")),
        dilations=tuple(int(d) for d in args.dilations.split(",")),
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
    )
    res = train(clips, alpha if cfg.use_svo else None, cfg, tc)
    save_checkpoint(args.out, res)
    if not args.quiet:
        print(f"wrote {args.out} (final loss {np.mean(res.losses[-50:]):.4f})")
    return 0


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
        sampler=args.sampler,
        steps=args.sample_steps,
        seed=args.seed,
        progress=not args.quiet,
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
        sampler=args.sampler,
        steps=args.sample_steps,
        seed=args.seed,
        dataset=args.dataset,
        progress=not args.quiet,
    )
    paths = write_report(ev, args.out, clips=clips)
    if not args.quiet:
        print(ev.main.to_string(index=False, float_format=lambda v: f"{v:.3f}"))
        print(ev.ablation.to_string(index=False, float_format=lambda v: f"{v:.3f}"))
        print(json.dumps(paths, indent=1))
    return 0


def register(subparsers) -> argparse.ArgumentParser:
    """Add ``predict`` (with ``train``, ``sample``, ``evaluate``) to an argparse subparsers
    object; each leaf sets ``func`` (call ``args.func(args)``). Returns the ``predict`` parser."""
    p = subparsers.add_parser(
        "predict",
        help="SVO-conditioned diffusion trajectory predictor",
        description="Train, sample and evaluate the diffusion predictor.",
    )
    sub = p.add_subparsers(dest="predict_command", metavar="{train,sample,evaluate}")
    sub.required = True

    t = sub.add_parser("train", help="train a denoiser and write a checkpoint")
    _add_data_args(t)
    t.add_argument("--out", required=True, help="checkpoint path (.pt)")
    t.add_argument("--iterations", type=int, default=20000)
    t.add_argument("--steps", type=int, default=200, help="diffusion steps T (default 200)")
    t.add_argument("--curriculum-min", type=int, default=100, help="first T of the curriculum")
    t.add_argument("--no-curriculum", action="store_true")
    t.add_argument("--channels", default="64,128,256,512")
    t.add_argument("--dilations", default="1,2,4,8")
    t.add_argument("--batch-size", type=int, default=64)
    t.add_argument("--lr", type=float, default=2e-4)
    t.add_argument("--ema", type=float, default=0.9999)
    t.add_argument("--no-svo", action="store_true", help="ablation: no SVO input")
    t.add_argument("--no-plan", action="store_true", help="ablation: no EV-plan input")
    t.add_argument("--no-history", action="store_true", help="ablation: no history input")
    t.set_defaults(func=_cmd_train)

    s = sub.add_parser("sample", help="sample K x M futures per clip into an .npz")
    _add_data_args(s)
    s.add_argument("--checkpoint", required=True)
    s.add_argument("--out", required=True, help="output .npz")
    s.add_argument("--m", type=int, default=1, help="trajectories per α draw (default 1)")
    _add_sampler_args(s)
    s.set_defaults(func=_cmd_sample)

    e = sub.add_parser("evaluate", help="metrics, baselines, ablations; tables and figure")
    _add_data_args(e)
    e.add_argument("--checkpoint", required=True, help="the full model")
    e.add_argument("--vanilla", help="checkpoint trained with --no-svo --no-plan")
    e.add_argument("--no-plan-model", help="checkpoint trained with --no-plan")
    e.add_argument("--out", required=True, help="output folder")
    e.add_argument("--dataset", default="toy", help="dataset label for the tables")
    _add_sampler_args(e, default="ddpm")
    e.set_defaults(func=_cmd_evaluate)
    return p


def main(argv=None) -> int:
    """Stand-alone entry point (``python -m diffusion.cli predict ...``)."""
    parser = argparse.ArgumentParser(prog="svo-infer")
    register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
