"""Receding-horizon drivers of the simulator (its defaults: commit=1, safety layer on) with known
α: calibration and ranking of the window and first-action likelihoods, with and without the
rationality β (docs/model.md, "Drivers who re-plan").

    python benchmarks/bench_receding.py [--tracks 60] [--optimum]
"""

from __future__ import annotations

import argparse
import math
import time
import warnings

import numpy as np
import torch
from scipy.stats import spearmanr

import svo_infer as svo
from svo_infer.sim import Vehicle, simulate


def drivers(n: int, seed: int = 0):
    """n MaxEnt drivers (α ~ U[−π/4, π/2]) each with a follower, a leader and a car alongside."""
    rng = np.random.default_rng(seed)
    alphas = rng.uniform(-math.pi / 4, math.pi / 2, n)
    vehicles, vid = [], 1
    for j, a in enumerate(alphas):
        x0 = j * 600.0
        vehicles += [
            Vehicle(vehicle_id=vid, x=x0, vx=25.0, lane=2, desired_speed=30.0, controller="maxent", alpha=float(a)),
            Vehicle(vehicle_id=vid + 1, x=x0 - 25.0, vx=25.0, lane=2, desired_speed=25.0, controller="idm"),
            Vehicle(vehicle_id=vid + 2, x=x0 + 10.0, vx=24.0, lane=1, desired_speed=24.0, controller="idm"),
            Vehicle(vehicle_id=vid + 3, x=x0 + 40.0, vx=24.0, lane=2, desired_speed=26.0, controller="idm"),
        ]
        vid += 4
    return vehicles, [1 + 4 * j for j in range(n)]


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tracks", type=int, default=60)
    p.add_argument("--optimum", action="store_true", help="also the optimum expansion (10× slower)")
    p.add_argument("--quick", action="store_true", help="20 tracks")
    p.add_argument("--duration", type=float, default=11.0, help="seconds per track (default 11: 42 windows)")
    p.add_argument("--cases", default=None, help="comma-separated case numbers to run (default all)")
    args = p.parse_args(argv)
    if args.quick:
        args.tracks = 20
    warnings.simplefilter("ignore")
    torch.set_num_threads(1)
    vehicles, ids = drivers(args.tracks)
    tracks, truth = simulate(vehicles, duration=args.duration, hz=5, seed=1)
    alpha = truth.groupby("vehicle_id")["alpha"].first()
    wins = svo.windows(tracks, vehicle_id=ids, stride=1, desired_speed=30.0)
    print(f"{args.tracks} tracks, {len(wins)} windows, safety interventions {tracks.attrs['safety_interventions']}\n")
    rat = svo.RationalityPrior()
    cases = [("window, overlap=share", dict()),
             ("first-action, demo", dict(scoring="first-action")),
             ("first-action, demo, β inferred", dict(scoring="first-action", rationality=rat)),
             ("first-action, demo, capped steps censored", dict(scoring="first-action", censor=svo.ConstraintRule())),
             ("first-action, demo, β inferred, censored", dict(scoring="first-action", rationality=rat,
                                                               censor=svo.ConstraintRule()))]
    if args.optimum:
        cases += [("first-action, optimum", dict(scoring="first-action", laplace="optimum")),
                  ("first-action, optimum, β inferred", dict(scoring="first-action", laplace="optimum",
                                                             rationality=rat))]
    if args.cases:
        cases = [cases[int(i)] for i in args.cases.split(",")]
    print("| likelihood | 90 % coverage | Spearman | RMSE [rad] | median sd | seconds |\n|---|---|---|---|---|---|")
    for name, kw in cases:
        t = time.perf_counter()
        res = svo.track_windows(wins, update="exact", likelihood=svo.LikelihoodSpec(actions="longitudinal", **kw),
                                progress=False)
        dt = time.perf_counter() - t
        tab = res.table.groupby("vehicle_id").tail(1).copy()
        tab["truth"] = tab["vehicle_id"].map(alpha)
        cov = ((tab.hdi_low <= tab.truth) & (tab.truth <= tab.hdi_high)).mean()
        rho = spearmanr(tab["mean"], tab["truth"]).statistic
        rmse = float(np.sqrt(((tab["mean"] - tab.truth) ** 2).mean()))
        cens = f" ({float(res.table['censored'].mean()):.0%} of steps censored)" if "censored" in res.table else ""
        print(f"| {name}{cens} | {cov:.2f} | {rho:.2f} | {rmse:.2f} | {tab['sd'].median():.2f} | {dt:.1f} |", flush=True)


if __name__ == "__main__":
    main()
