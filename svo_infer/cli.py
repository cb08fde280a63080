"""``svo-infer`` command line: inspect data, estimate SVO, track it along episodes.

Sub-commands registered by other installed packages (entry-point group
``svo_infer.commands``, e.g. ``predict`` from the ``diffusion`` package) are added at start-up;
``svo_infer`` itself never imports them by name.
"""

from __future__ import annotations

import argparse
import logging
import sys
import warnings
from importlib.metadata import entry_points
from pathlib import Path

__all__ = ["main", "build_parser"]


def _load_tracks(path, hz=5.0, map_osm=None):
    from svo_infer.data import read_tracks, resample

    tracks = read_tracks(path, map_osm=map_osm)
    if abs(float(tracks.attrs.get("frame_rate", hz)) - hz) > 1e-9:
        tracks = resample(tracks, hz=hz)
    return tracks


def _frames(spec):
    if spec is None:
        return None
    try:
        a, b = spec.split(":")
        return (int(a) if a else None, int(b) if b else None)
    except ValueError:
        raise SystemExit(f"svo-infer: --frames must look like A:B (frame numbers), found {spec!r}") from None


def _reward(path):
    if path is None:
        return None
    from svo_infer.model.reward import RewardModel

    return RewardModel.load(path)


def _likelihood(args):
    """The LikelihoodSpec of the common options (--reward, --actions, --laplace, --scoring,
    --rationality)."""
    from svo_infer.model.likelihood import LikelihoodSpec, RationalityPrior

    rationality = "keep"
    given = getattr(args, "rationality", None)
    if given in ("fixed", "none", "1"):
        rationality = None  # β = 1, the paper
    elif given:
        try:
            shape, rate = (float(v) for v in given.split(","))
        except ValueError:
            raise SystemExit(f"svo-infer: --rationality takes SHAPE,RATE of the Gamma prior on β, e.g. 2,2, or "
                             f"'fixed' (β = 1); found {given!r}") from None
        rationality = RationalityPrior(shape, rate)
    model = getattr(args, "model", None) or "default"
    if getattr(args, "update", None) == "paper" and model == "default":
        model = "paper"  # the paper's Algorithm 1 on the paper's likelihood
    opts = {}  # only what was given: a named configuration keeps the rest
    if getattr(args, "laplace", None):
        opts["laplace"] = args.laplace
    if getattr(args, "actions", None):
        opts["actions"] = args.actions
    if args.reward:
        opts["reward"] = _reward(args.reward)
    if rationality != "keep":
        opts["rationality"] = rationality
    scoring = getattr(args, "scoring", None)
    if scoring is not None:
        opts["scoring"] = scoring
    if getattr(args, "no_censor", False):
        opts["censor"] = None
    if getattr(args, "tastes", None) == "assumed":
        opts["nuisance"] = None
    spec = LikelihoodSpec.named(model, **opts)
    if getattr(args, "update", None) == "hmm" and spec.scoring != "first-action":
        raise SystemExit(f"svo-infer track: --update hmm scores first actions; --model {model} with --scoring "
                         f"{spec.scoring} scores whole windows (use --update forget, or --scoring first-action)")
    return spec


def _sampler(args):
    """The Sampler of --sampler with the --num-* options that apply to it."""
    from svo_infer.infer.samplers import make_sampler

    return make_sampler(args.sampler or "grid", num_warmup=args.num_warmup, num_samples=args.num_samples,
                        num_chains=args.num_chains)


def _cmd_inspect(args):
    from svo_infer.data import describe, format_description, read_tracks

    for path in args.paths:
        tracks = read_tracks(path, map_osm=args.map)
        print(format_description(describe(tracks)))
    return 0


def _cmd_estimate(args):
    from svo_infer.analysis.plots import plot_posterior
    from svo_infer.data import windows as build_windows
    from svo_infer.infer.estimate import estimate

    tracks = _load_tracks(args.path, map_osm=args.map)
    wins = build_windows(tracks, vehicle_id=args.vehicle, length=args.length, stride=args.stride)
    fr = _frames(args.frames)
    if fr is not None:
        a, b = fr
        keep = (wins.start_frame >= (a if a is not None else -10**18)) & (
            wins.end_frame <= (b if b is not None else 10**18))
        if not keep.any():
            raise SystemExit(f"svo-infer: no window of vehicle {args.vehicle} lies within frames {args.frames} "
                             f"(its windows span frames {wins.start_frame.min()}–{wins.end_frame.max()})")
        wins = wins[keep.nonzero()[0]]
    post = estimate(wins, likelihood=_likelihood(args), sampler=_sampler(args), seed=args.seed,
                    progress=not args.quiet)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    summary = post.summary()
    summary.to_csv(out / "summary.csv", index=False)
    post.to_netcdf(out / "posterior.nc")
    plot_posterior(post.idata, path=out / "posterior.png")
    if not args.quiet:
        cols = ["vehicle_id", "end_frame", "t_end", "mean", "sd", "hdi_low", "hdi_high", "mean_deg", "r_hat"]
        print(summary[cols].to_string(index=False, float_format=lambda v: f"{v:.3f}"))
        _print_checks(summary)
        print(f"wrote {out / 'summary.csv'}, {out / 'posterior.nc'}, {out / 'posterior.png'}")
    return 0


def _print_checks(table):
    """The posterior predictive and sign-identification counts of a summary or track table."""
    from svo_infer.infer.checks import ppc_line

    if "pit" in table:
        print(ppc_line(table["pit"]))
    for col, what in (("pit_mixed", "β of the replicate from its prior"), ("pit_track", "track so far"),
                      ("pit_track_mixed", "track so far, β of the replicate from its prior")):
        if col in table:
            print(ppc_line(table[col], what))
    if "misfit_serial" in table:  # one value per vehicle (track tables)
        from svo_infer.infer.checks import serial_line

        per = table.drop_duplicates(["recording", "vehicle_id"]) if "recording" in table else table
        print(serial_line(per["misfit_serial"], per["serial_r1"]))
        if "serial_temper" in table:
            lam = per["serial_temper"].to_numpy()
            print(f"serial='adjust': each track's likelihood tempered by λ = (1 − r)/(1 + r), from {lam.min():.2f} "
                  f"to {lam.max():.2f}")
    if "sign_unidentified" in table:
        print(f"sign of α not identified (likelihood symmetric in α → −α; see abs_mean, abs_hdi_*): "
              f"{int(table['sign_unidentified'].sum())} of {len(table)} windows")


def _update_rule(args):
    """The update rule of --update with the options that apply to it (others refused)."""
    from svo_infer.temporal.updates import HMM, UPDATE_RULES, Forget, rules_taking

    given = {k: getattr(args, k) for k in ("rho", "forget", "overlap") if getattr(args, k) is not None}
    if args.tau != "0":
        given["tau"] = args.tau
    wrong = sorted(k for k in given if args.update not in rules_taking(k))
    if args.hmm_tastes != "auto" and args.update != "hmm":
        wrong.append("hmm-tastes")
    if wrong:
        raise SystemExit("svo-infer track: " + "; ".join(
            f"--{w} applies to --update {'hmm' if w == 'hmm-tastes' else '/'.join(rules_taking(w))}" for w in wrong)
            + f", not to --update {args.update}")
    if args.update == "hmm":
        if args.sampler not in (None, "grid"):
            raise SystemExit(f"svo-infer track: --update hmm is exact on its own α grid; --sampler "
                             f"{args.sampler} applies to --update forget/exact/moment/paper")
        try:
            rho = None if args.rho in (None, "learn") else float(args.rho)
            tau = None if args.tau == "learn" else float(args.tau)
        except ValueError:
            raise SystemExit(f"svo-infer track: --rho and --tau take a number or 'learn'; found "
                             f"--rho {args.rho!r} --tau {args.tau!r}") from None
        if tau is None and rho is not None:
            raise SystemExit("svo-infer track: --tau learn needs --rho learned too (they are fitted jointly)")
        try:
            return HMM(rho=rho, tau=tau, tastes=args.hmm_tastes)
        except ValueError as err:
            raise SystemExit(f"svo-infer track: {err}") from None
    opts = {"overlap": args.overlap} if args.overlap is not None else {}
    if args.update == "forget":
        return Forget(lam=0.9 if args.forget is None else args.forget, **opts)
    return UPDATE_RULES[args.update](**opts)


def _cmd_track(args):
    from svo_infer.analysis.plots import plot_case_study
    from svo_infer.temporal.sequential import track

    tracks = _load_tracks(args.path, map_osm=args.map)
    ids = [int(v) for v in args.vehicles.split(",") if v.strip()]
    result = track(tracks, ids, length=args.length, stride=args.stride, update=_update_rule(args),
                   likelihood=_likelihood(args), sampler=None if args.update == "hmm" else _sampler(args),
                   seed=args.seed, progress=not args.quiet, serial=args.serial)
    table = result.table
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    table.to_csv(out / "svo_track.csv", index=False)
    truth = None
    truth_path = Path(args.path).with_name("truth.csv")
    if args.truth:
        truth_path = Path(args.truth)
    if truth_path.exists():
        import pandas as pd

        truth = pd.read_csv(truth_path)
        truth = truth[truth["vehicle_id"].isin(ids)]
    what = "hmm-grid" if args.update == "hmm" else (args.sampler or "grid")
    plot_case_study(table, tracks, ids, truth=truth, path=out / "svo_track.png",
                    title=f"SVO along {Path(args.path).name} (update={args.update}, sampler={what})")
    figures = [out / "svo_track.png"]
    if result.marginals is not None:
        from svo_infer.analysis.plots import plot_svo_heatmap

        plot_svo_heatmap(result, out / "svo_heatmap.png", vehicles=ids, truth=truth)
        figures.append(out / "svo_heatmap.png")
    if not args.quiet:
        for vid, g in table.groupby("vehicle_id"):
            tastes = ""
            if "desired_speed_mean" in g:  # the driver's own desired speed, integrated out beside α
                tastes = (f"; desired speed {g['desired_speed_mean'].iloc[0]:.1f} ± {g['desired_speed_sd'].iloc[0]:.1f} "
                          f"→ {g['desired_speed_mean'].iloc[-1]:.1f} ± {g['desired_speed_sd'].iloc[-1]:.1f} m/s")
            print(f"vehicle {vid}: {len(g)} windows, mean α from {g['mean'].iloc[0]:.2f} to "
                  f"{g['mean'].iloc[-1]:.2f} rad (range {g['mean'].min():.2f}–{g['mean'].max():.2f}){tastes}")
        if args.update == "hmm":
            a = table.attrs
            learned = " (learned)" if a.get("rho_learned") else ""
            if "rho_low" in a:
                learned += (f" (the posterior median under its prior; {100 * a['rho_interval_prob']:g} % interval "
                            f"[{a['rho_low']:.3g}, {a['rho_high']:.3g}])")
            print(f"hmm: ρ = {a['rho']:.4g}/step{learned}, τ = "
                  f"{a['tau']:.3g} rad/step{' (learned)' if a.get('tau_learned') else ''}, "
                  f"log marginal likelihood {a['loglik_total']:.2f} nats")
        _print_checks(table)
        print(f"wrote {out / 'svo_track.csv'} and the figures {', '.join(str(f) for f in figures)}")
    return 0


def _cmd_batch(args):
    import math

    from svo_infer.infer.posterior import SVO_CLASSES, class_shares
    from svo_infer.workflows.batch import estimate_dataset, local_client

    if args.workers and args.scheduler:
        raise SystemExit("svo-infer: give --workers or --scheduler, not both")
    client = None
    if args.scheduler:
        from dask.distributed import Client

        client = Client(args.scheduler)
    elif args.workers:
        client = local_client(args.workers, threads_per_worker=1)
    sources = args.paths
    if args.map:  # INTERACTION files with their lanelet2 map: read here, estimated as windows
        from svo_infer.data import windows as build_windows

        sources = []
        for path in args.paths:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                sources.append(build_windows(_load_tracks(path, map_osm=args.map), length=args.length,
                                             stride=args.stride))
    try:
        table = estimate_dataset(sources, args.out, length=args.length, stride=args.stride,
                                 chunk_size=args.chunk_size, likelihood=_likelihood(args),
                                 sampler=_sampler(args), seed=args.seed, progress=not args.quiet,
                                 client=client, skip_bad=args.skip_bad)
    finally:
        if client is not None:
            cluster = getattr(client, "cluster", None) if args.workers else None
            client.close()
            if cluster is not None:
                cluster.close()
    out = Path(args.out)
    n = len(table)
    src = table.attrs.get("sources", [])
    short = sum(int(s.get("vehicles_too_short", 0)) for s in src)
    print(f"wrote {out / 'summary.parquet'} and {out / 'summary.csv'}: {n} windows of "
          f"{sum(int(s.get('vehicles', 0)) for s in src)} vehicles in {len(src)} file(s)"
          f" ({short} vehicle(s) shorter than one window; {table.attrs.get('reused', 0)} chunk(s) reused)")
    for s in table.attrs.get("skipped", []):
        print(f"skipped {s['source']}: {s['error']}")
    shares = class_shares(table["mean"])

    def deg(v):
        return "" if math.isinf(v) else f"{math.degrees(v):g}°"

    print("SVO class of the posterior mean (share of windows):")
    for name, lo, hi in SVO_CLASSES:
        bounds = (f"α < {deg(hi)}" if math.isinf(lo) else f"α ≥ {deg(lo)}" if math.isinf(hi)
                  else f"{deg(lo)} ≤ α < {deg(hi)}")
        print(f"  {name:<16} {bounds:<18} {100 * shares[name]:5.1f}%")
    div = int((table["divergences"] > 0).sum())
    rhat = int((table["r_hat"] > 1.01).sum())
    print(f"diagnostics: {div} window(s) with divergences, {rhat} with R-hat > 1.01"
          + (" (grid: independent draws from the exact posterior, no MCMC; R-hat above 1.01 is chance)"
             if args.sampler in (None, "grid") else ""))
    _print_checks(table)
    return 0


def _track_files(folder):
    """What to read of a location folder: the folder itself when it holds INTERACTION
    ``vehicle_tracks_*.csv`` (:func:`~svo_infer.data.read_tracks` reads a location in one go,
    building the map's road frame once), else its files, sorted: HighD ``*_tracks.csv``, else
    CommonRoad ``*.xml``, else every ``*.csv`` / ``*.mat``."""
    d = Path(folder)
    if any(d.glob("vehicle_tracks_*.csv")):
        return [d]
    for pattern in ("*_tracks.csv", "*.xml"):
        found = sorted(d.glob(pattern))
        if found:
            return found
    found = sorted([*d.glob("*.csv"), *d.glob("*.mat")])
    if not found:
        raise SystemExit(f"svo-infer validate: no track files in folder {folder}")
    return found


def _cmd_validate(args):
    import logging

    from svo_infer.analysis.validity import validate_merges
    from svo_infer.data import read_tracks

    files = []
    for p in args.paths:  # a folder is a location: every recording of it, events pooled
        files += _track_files(p) if Path(p).is_dir() else [Path(p)]
    logging.getLogger(__name__).info("validate: %d track table(s) to read", len(files))
    tables = [read_tracks(p, map_osm=args.map) for p in files]  # events at the file's rate
    sampler = "grid" if args.sampler in (None, "grid") else _sampler(args)
    report = validate_merges(tables, likelihood=_likelihood(args), sampler=sampler,
                             seed=args.seed, progress=not args.quiet, length=args.length,
                             min_length=args.min_length, stride=args.stride, early_s=args.early_s,
                             compare=not args.no_compare, k_folds=args.folds, distance=args.distance)
    print(report.text())
    paths = report.save(args.out)
    print("wrote " + ", ".join(str(p) for p in paths.values()))
    return 0


def _cmd_fit_reward(args):
    from svo_infer.data import Windows, split
    from svo_infer.data import windows as build_windows
    from svo_infer.workflows.reward_learning import (
        fit_reward,
        learning_spec,
        marginal_log_likelihood,
    )

    vehicles = [int(v) for v in args.vehicles.split(",") if v.strip()] if args.vehicles else None
    parts, smoothing = [], []
    for path in args.paths:
        tracks = _load_tracks(path)
        if tracks.attrs.get("smooth_s") is not None:
            smoothing.append(float(tracks.attrs["smooth_s"]))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore" if args.quiet else "default")
            parts.append(build_windows(tracks, vehicle_id=vehicles, length=args.length, stride=args.stride))
    wins = Windows.concat(parts) if len(parts) > 1 else parts[0]
    train, val, test = split(wins, (0.7, 0.1, 0.2), seed=args.seed)
    if len(train) == 0 or len(val) == 0:
        raise ValueError(f"fit-reward: too few vehicles to split 7:1:2 ({len(wins)} windows; "
                         f"train {len(train)}, val {len(val)}, test {len(test)})")
    attention = None
    if args.attention:
        from svo_infer.model.attention import TemporalAttention

        attention = TemporalAttention(inputs=args.attention_inputs)
    start = learning_spec(_likelihood(args))  # the demo expansion, window scoring, β = 1: what learning uses
    res = fit_reward(train, val, likelihood=start, epochs=args.epochs, attention=attention, seed=args.seed,
                     batch_size=args.batch_size, progress=not args.quiet,
                     smoothing_s=max(smoothing) if smoothing else None)
    held = test if len(test) else val
    ll0 = float(marginal_log_likelihood(held, likelihood=start).sum())
    ll1 = float(marginal_log_likelihood(held, likelihood=res.likelihood).sum())
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    res.reward.save(out)
    wrote = [str(out)]
    if res.attention is not None:
        att_path = out.with_name(out.stem + ".attention.json")
        res.attention.save(att_path)
        wrote.append(str(att_path))
    name = "test" if len(test) else "validation"
    first = "default" if args.reward is None else "starting"
    print(f"held-out ({name}, {len(held)} windows) marginal log-likelihood: {first} {ll0:.2f}, "
          f"fitted {ll1:.2f} nats ({(ll1 - ll0) / len(held):+.4f} per window)")
    if not args.quiet:
        print("weights: " + ", ".join(f"{k}={v:.3g}" for k, v in res.reward.weights.items())
              + f"; gamma={res.reward.gamma:.3g}")
    print("wrote " + ", ".join(wrote))
    return 0


def _add_likelihood(p):
    p.add_argument("--length", "--window", dest="length", type=int, default=15,
                   help="frames per window at 5 Hz (default 15 = 3 s)")
    p.add_argument("--reward", default=None, help="reward weights JSON (from fit-reward); default weights")
    p.add_argument("--model", choices=["default", "paper", "social"], default="default",
                   help="a named likelihood configuration (docs/model.md): default (= social) = response reward, "
                        "Laplace at the optimum, β inferred, first-action scoring, constrained actions censored, "
                        "α restricted to where the MaxEnt law exists; paper = the paper's model (for reproduction; "
                        "also what --update paper uses); the flags below override it")
    p.add_argument("--tastes", choices=["integrated", "assumed"], default=None,
                   help="the driver's desired speed and taste for progress: integrated out (the default "
                        "model's) or assumed (the windows' desired speed, the reward's speed weight; the paper)")
    p.add_argument("--actions", choices=["both", "longitudinal"], default=None,
                   help="score all actions (default), or longitudinal ones given the lateral (use for data whose "
                        "lateral motion is scripted, e.g. the bundled simulator samples)")
    p.add_argument("--laplace", choices=["demo", "optimum"], default=None,
                   help="where log Z is Laplace-expanded: at the optimum (default) or at the demonstration "
                        "(cheaper, less accurate)")
    p.add_argument("--scoring", choices=["window", "first-action"], default=None,
                   help="first-action (default): drivers re-plan, each recorded action scored once as the first "
                        "action of its plan; window: all of a window's actions (the paper)")
    p.add_argument("--rationality", default=None, metavar="SHAPE,RATE|fixed",
                   help="the Gamma(SHAPE, RATE) prior of the rationality β (R = β R_α), inferred with α "
                        "(default 2,2); 'fixed' keeps β = 1 (the paper)")
    p.add_argument("--no-censor", action="store_true",
                   help="score actions at a physical or safety bound too (default: censored, first-action only)")


def _add_sampler(p):
    from svo_infer.infer.samplers import SAMPLERS

    p.add_argument("--sampler", "--method", dest="sampler", choices=list(SAMPLERS), default=None,
                   help="grid: the exact posterior by quadrature (default); hmc: batched HMC with independence "
                        "jumps from the grid posterior; paper-hmc: the paper's fixed-step HMC; nuts: Pyro NUTS")
    p.add_argument("--num-warmup", type=int, default=None, help="MCMC warm-up iterations (sampler default 200)")
    p.add_argument("--num-samples", type=int, default=None, help="draws per chain (default 200)")
    p.add_argument("--num-chains", type=int, default=None, help="chains (default 4)")
    p.add_argument("--seed", type=int, default=0)
    _add_likelihood(p)
    p.add_argument("--quiet", action="store_true", help="no progress bars or tables")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="svo-infer", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)

    data = sub.add_parser("data", help="inspect data files")
    dsub = data.add_subparsers(dest="data_command", required=True)
    ins = dsub.add_parser("inspect", help="what a NGSIM / HighD / .mat file holds")
    ins.add_argument("paths", nargs="+")
    ins.add_argument("--map", default=None, help="lanelet2 .osm map of INTERACTION vehicle_tracks_NNN.csv files")
    ins.set_defaults(func=_cmd_inspect)

    est = sub.add_parser("estimate", help="SVO posterior of one vehicle's windows")
    est.add_argument("path")
    est.add_argument("--vehicle", type=int, required=True)
    est.add_argument("--frames", default=None, help="A:B, keep windows within these frame numbers")
    est.add_argument("--stride", type=int, default=1)
    est.add_argument("--out", required=True)
    est.add_argument("--map", default=None, help="lanelet2 .osm map of an INTERACTION vehicle_tracks_NNN.csv")
    _add_sampler(est)
    est.set_defaults(func=_cmd_estimate)

    tr = sub.add_parser("track", help="sequential SVO along vehicles' tracks, with the case-study figure")
    tr.add_argument("path")
    tr.add_argument("--vehicles", required=True, help="comma-separated ids, e.g. 45,46")
    tr.add_argument("--update", choices=["hmm", "forget", "exact", "moment", "paper"], default="hmm",
                    help="hmm: α(t) as a hidden Markov chain, exact filter + smoother, switch rate learned "
                         "(default); forget / exact / moment: window-posterior updates; paper: Algorithm 1")
    tr.add_argument("--rho", default=None,
                    help="hmm: switch probability per step (default: learned by marginal likelihood)")
    tr.add_argument("--tau", default="0",
                    help="hmm: random-walk scale [rad/step] (default 0; 'learn' fits it with ρ)")
    tr.add_argument("--hmm-tastes", choices=["auto", "regime", "step"], default="auto",
                    help="hmm: the driver's integrated tastes (desired speed, progress) shared within a regime "
                         "between switches ('regime'; the default 'auto' with --tau 0) or per step ('step')")
    tr.add_argument("--stride", type=int, default=1)
    tr.add_argument("--forget", type=float, default=None,
                    help="forget: λ of the rule (default 0.9; memory 1/(1-λ) windows)")
    tr.add_argument("--overlap", choices=["share", "count"], default=None,
                    help="forget/exact/moment: share: overlapping windows count every action once (default); "
                         "count: the paper's product")
    tr.add_argument("--serial", choices=["check", "adjust"], default="check",
                    help="first-action scoring: check each track's residuals for serial dependence (default), "
                         "or also temper each track's likelihood by it (AR(1) effective sample size) and refit")
    tr.add_argument("--truth", default=None, help="truth.csv (vehicle_id, t, alpha) to draw, if known")
    tr.add_argument("--out", required=True)
    tr.add_argument("--map", default=None, help="lanelet2 .osm map of an INTERACTION vehicle_tracks_NNN.csv")
    _add_sampler(tr)
    tr.set_defaults(func=_cmd_track)

    ba = sub.add_parser("batch", help="SVO of every window of every vehicle in many files (chunked, resumable, Dask)")
    ba.add_argument("paths", nargs="+", help="NGSIM / HighD NN_tracks.csv / .mat files")
    ba.add_argument("--out", required=True, help="output directory (manifest, chunks, summary.parquet)")
    ba.add_argument("--workers", type=int, default=None, help="run on a LocalCluster of N worker processes")
    ba.add_argument("--scheduler", default=None, help="address of a running Dask scheduler")
    ba.add_argument("--stride", type=int, default=5)
    ba.add_argument("--chunk-size", type=int, default=512, help="windows per batched estimate")
    ba.add_argument("--skip-bad", action="store_true", help="report and skip unreadable files")
    ba.add_argument("--map", default=None, help="lanelet2 .osm map of INTERACTION vehicle_tracks_NNN.csv files "
                    "(they are then read and windowed before the batch, and named <windows> in its manifest)")
    _add_sampler(ba)
    ba.set_defaults(func=_cmd_batch)

    va = sub.add_parser("validate", help="merge events and how well the lag vehicles' SVO predicts who yields")
    va.add_argument("paths", nargs="+", metavar="PATH",
                    help="track files (INTERACTION vehicle_tracks_NNN.csv, CommonRoad .xml, NGSIM, HighD) or "
                         "location folders (every track file of the folder); all their events are pooled")
    va.add_argument("--map", default=None, help="lanelet2 .osm map of INTERACTION files")
    va.add_argument("--out", required=True, help="directory for events.csv, vehicles.csv, validity.json, validity.png")
    va.add_argument("--stride", type=int, default=1, help="stride of the lag vehicles' windows [frames at 5 Hz]")
    va.add_argument("--min-length", type=int, default=5,
                    help="[frames at 5 Hz] windows this short are used for lag vehicles seen for less than "
                         "one window before the crossing (default 5; --length: none)")
    va.add_argument("--early-s", type=float, default=2.0,
                    help="[s] span of the window ends at the interaction start (default 2)")
    va.add_argument("--distance", type=float, default=40.0,
                    help="[m] longitudinal distance within which merging and lag vehicle interact (default 40)")
    va.add_argument("--folds", type=int, default=5, help="cross-validation folds (default 5)")
    va.add_argument("--no-compare", action="store_true", help="skip the merging vs non-merging comparison")
    _add_sampler(va)
    va.set_defaults(func=_cmd_validate)

    fr = sub.add_parser("fit-reward", help="learn the reward weights by marginal likelihood (train/val/test by vehicle)")
    fr.add_argument("paths", nargs="+", help="NGSIM / HighD NN_tracks.csv / .mat files")
    fr.add_argument("--out", required=True, help="reward JSON to write (use with --reward)")
    fr.add_argument("--vehicles", default=None, help="comma-separated ids (default: every vehicle)")
    fr.add_argument("--stride", type=int, default=5)
    _add_likelihood(fr)
    fr.add_argument("--epochs", type=int, default=50)
    fr.add_argument("--batch-size", type=int, default=256)
    fr.add_argument("--attention", action="store_true", help="also train the temporal attention (writes *.attention.json)")
    fr.add_argument("--attention-inputs", choices=["context", "trajectory"], default="context",
                    help="context (default): neighbours around the ego's constant-velocity path; trajectory: "
                         "the paper's ego x, y, v, a (the weights then depend on the scored actions)")
    fr.add_argument("--seed", type=int, default=0)
    fr.add_argument("--quiet", action="store_true", help="no per-epoch lines")
    fr.set_defaults(func=_cmd_fit_reward)

    for ep in entry_points(group="svo_infer.commands"):
        try:
            ep.load()(sub)
        except Exception as exc:  # a broken plug-in must not break the core CLI
            warnings.warn(f"svo-infer: could not load sub-command {ep.name!r}: {exc}", stacklevel=1)
    return parser


class _StderrHandler(logging.StreamHandler):
    """Writes to the current ``sys.stderr`` (looked up at each message, so that a redirected or
    captured stderr gets it)."""

    @property
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, value):
        pass


def _log_to_stderr(quiet: bool) -> None:
    """The library's log messages (``svo_infer.*``, ``diffusion.*``: what a long job is doing) on
    stderr at INFO, or only warnings with ``--quiet``; one handler however often ``main`` runs."""
    for name in ("svo_infer", "diffusion"):
        log = logging.getLogger(name)
        if not any(getattr(h, "_svo_cli", False) for h in log.handlers):
            handler = _StderrHandler()
            handler.setFormatter(logging.Formatter("%(message)s"))
            handler._svo_cli = True
            log.addHandler(handler)
        log.setLevel(logging.WARNING if quiet else logging.INFO)


def main(argv=None) -> int:
    from svo_infer.data import DataError

    parser = build_parser()
    args = parser.parse_args(argv)
    _log_to_stderr(bool(getattr(args, "quiet", False)))
    try:
        return int(args.func(args) or 0)
    except (DataError, FileNotFoundError, ValueError) as exc:
        print(f"svo-infer: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
