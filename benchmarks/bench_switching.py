"""α(t) on switching receding-horizon drivers (α redrawn once per track at a random time):
90 % coverage, log score at the truth and RMSE of forget + share, forget with first-action
scoring, and the HMM (docs/model.md, "Time-varying SVO as a hidden Markov model").

Two scenarios: ``highway`` (a MaxEnt driver among three IDM cars, default weights; the tracks
say little about α) and ``merge`` (:func:`svo_infer.sim.merge` with ``commit=1``: the target,
with its α drawn from U[−π/4, 3π/4] before and after a switch at a random time, meets a merging
ego; the merge reward).

    python benchmarks/bench_switching.py [--scenario highway|merge|both] [--quick]
"""

from __future__ import annotations

import argparse
import math
import time
import warnings

import numpy as np
import pandas as pd
import torch

import svo_infer as svo
from svo_infer.sim import Vehicle, merge, merge_reward, simulate


def highway(n: int):
    """(windows, schedules keyed by (recording, vehicle), likelihood kwargs) of n highway drivers."""
    rng = np.random.default_rng(5)
    vehicles, ids, sched = [], [], {}
    for j in range(n):
        x0 = j * 600.0
        a1, a2 = rng.uniform(-math.pi / 4, math.pi / 2, 2)
        ts = float(rng.uniform(3.0, 8.0))
        s = [(0.0, float(a1)), (ts, float(a2))]
        vid = 4 * j + 1
        vehicles += [
            Vehicle(vehicle_id=vid, x=x0, vx=25.0, lane=2, desired_speed=30.0, controller="maxent", alpha=s),
            Vehicle(vehicle_id=vid + 1, x=x0 - 25.0, vx=25.0, lane=2, desired_speed=25.0, controller="idm"),
            Vehicle(vehicle_id=vid + 2, x=x0 + 10.0, vx=24.0, lane=1, desired_speed=24.0, controller="idm"),
            Vehicle(vehicle_id=vid + 3, x=x0 + 40.0, vx=24.0, lane=2, desired_speed=26.0, controller="idm"),
        ]
        ids.append(vid)
        sched[("sim", vid)] = s
    tracks, _ = simulate(vehicles, duration=0.2 * 55, hz=5, seed=3)
    wins = svo.windows(tracks, vehicle_id=ids, stride=1, desired_speed=30.0)
    print(f"highway: {n} tracks, {len(wins)} windows, safety interventions {tracks.attrs['safety_interventions']}")
    return wins, sched, {}


def merges(n: int):
    """The same for n receding-horizon merges (the target switches once)."""
    rng = np.random.default_rng(7)
    parts, sched, caps = [], {}, 0
    for j in range(n):
        a1, a2 = rng.uniform(-math.pi / 4, 3 * math.pi / 4, 2)
        ts = float(np.round(rng.uniform(4.0, 10.0) / 0.2) * 0.2)
        s = [(0.0, float(a1)), (ts, float(a2))]
        tr, _ = merge(seed=100 + j, commit=1, safety_params=None, target_alpha=s, recording=f"merge{j}")
        caps += tr.attrs["safety_interventions"]
        tr = svo.resample(tr, hz=5)
        parts.append(svo.windows(tr, vehicle_id=[svo.sim.MERGE_TARGET], stride=1))
        sched[(f"merge{j}", svo.sim.MERGE_TARGET)] = s
    wins = svo.Windows.concat(parts)
    print(f"merge: {n} tracks, {len(wins)} windows, safety interventions {caps}")
    return wins, sched, {"reward": merge_reward()}


def evaluate(wins, sched, lik_kw, quick: bool):
    def truth_at(key, t):
        return float(svo.sim.alpha_at(sched[key], np.array([t]))[0])

    keys = list(zip(np.asarray(wins.recording).astype(str), np.asarray(wins.vehicle_id), strict=True))
    # the prior alone (no data): the floor every rule starts from
    prior = svo.default_prior()
    g = np.linspace(float(prior.low), float(prior.high), 2001)
    dens = np.exp(prior.log_prob(torch.as_tensor(g)).numpy())
    t_act = np.asarray(wins.t_end, float) - int(wins.actions.shape[1]) * float(wins.dt)
    tru = np.array([truth_at(k, t) for k, t in zip(keys, t_act, strict=True)])
    lo, hi = np.interp([0.05, 0.95], np.cumsum(dens) / dens.sum(), g)
    print(f"  prior alone: coverage of its central 90 % {((lo <= tru) & (tru <= hi)).mean():.2f}, log score "
          f"{np.mean(np.log(np.interp(tru, g, dens))):.2f}, RMSE {np.sqrt(((tru - (dens @ g) / dens.sum()) ** 2).mean()):.2f}",
          flush=True)
    win = svo.LikelihoodSpec(actions="longitudinal", **{"scoring": "window", **lik_kw})  # (the default is first-action)
    fa = win.replace(scoring="first-action")
    rules = [
        ("forget+share (window)", dict(update="forget", likelihood=win)),
        ("forget (first-action)", dict(update="forget", likelihood=fa)),
        ("hmm (first-action, learned rho)", dict(update="hmm", likelihood=fa)),
        ("hmm (first-action, learned rho, tastes per step)", dict(update=svo.HMM(tastes="step"), likelihood=fa)),
        ("hmm (first-action, learned rho, capped steps censored)",
         dict(update="hmm", likelihood=fa.replace(censor=svo.ConstraintRule()))),
        ("hmm (first-action, learned rho, tau)", dict(update=svo.HMM(tau=None), likelihood=fa)),
    ][: 4 if quick else None]
    for name, kw in rules:
        t0 = time.time()
        res = svo.track_windows(wins, progress=False, **kw)
        tab = res.table.copy()
        # the time the scored action refers to: first-action/hmm: its first frame; window: the window's end
        tcol = tab["t_action"] if "t_action" in tab else tab["t_end"]
        rk = list(zip(tab["recording"].astype(str), tab["vehicle_id"], strict=True))
        tab["truth"] = [truth_at(k, t) for k, t in zip(rk, tcol, strict=True)]
        cov = ((tab.hdi_low <= tab.truth) & (tab.truth <= tab.hdi_high)).mean()
        rmse = np.sqrt(((tab["mean"] - tab.truth) ** 2).mean())
        if res.marginals is not None:
            gg = np.asarray(res.marginals["grid"])
            dd = np.asarray(res.marginals["smoothed"])
            ls = np.mean([np.log(max(np.interp(tr, gg, d), 1e-12)) for tr, d in zip(tab.truth, dd, strict=True)])
        else:
            gi, di = res.posterior.grid
            ls = np.mean([np.log(max(np.interp(tr, a, d), 1e-12)) for tr, a, d in zip(tab.truth, gi, di, strict=True)])
        extra = ""
        if "rho" in tab.attrs:
            extra += f", rho {tab.attrs['rho']:.3f}, tau {tab.attrs['tau']:.3f}"
        if res.marginals is not None:  # the online (filtered) marginal, comparable with forget
            fd = np.asarray(res.marginals["filtered"])
            fls = np.mean([np.log(max(np.interp(tr, gg, d), 1e-12)) for tr, d in zip(tab.truth, fd, strict=True)])
            fcov = ((tab.filt_hdi_low <= tab.truth) & (tab.truth <= tab.filt_hdi_high)).mean()
            extra += f"; filtered: coverage {fcov:.2f}, log score {fls:.2f}"
            lo_, hi_ = tab.filt_hdi_low.to_numpy(), tab.filt_hdi_high.to_numpy()
        else:
            lo_, hi_ = tab.hdi_low.to_numpy(), tab.hdi_high.to_numpy()
        # settling: seconds after the switch until the (filtered / online) band holds the new α for good
        settle = []
        tt = np.asarray(tcol, float)
        truth = tab.truth.to_numpy()
        for key in sched:
            rows = np.flatnonzero(pd.Series(rk).isin([key]).to_numpy())
            ts = sched[key][1][0]
            after = rows[tt[rows] >= ts - 1e-9]
            if len(after) == 0:
                continue
            ok = (lo_[after] <= truth[after]) & (truth[after] <= hi_[after])
            bad = np.flatnonzero(~ok)
            settle.append(0.0 if len(bad) == 0 else (tt[after][bad[-1]] - ts + 0.2 if bad[-1] + 1 < len(after)
                                                    else np.inf))
        settle = np.asarray(settle)
        extra += (f"; settling median {np.median(settle):.1f} s, never settled {np.isinf(settle).sum()}"
                  f"/{len(settle)}")
        print(f"  {name}: coverage {cov:.2f}, log score {ls:.2f}, RMSE {rmse:.2f} ({time.time() - t0:.1f}s){extra}",
              flush=True)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tracks", type=int, default=24)
    p.add_argument("--scenario", choices=["highway", "merge", "both"], default="both")
    p.add_argument("--quick", action="store_true", help="12 highway tracks, 6 merges, three rules")
    args = p.parse_args(argv)
    warnings.simplefilter("ignore")
    torch.set_num_threads(2)
    if args.scenario in ("highway", "both"):
        evaluate(*highway(12 if args.quick else args.tracks), args.quick)
    if args.scenario in ("merge", "both"):
        evaluate(*merges(6 if args.quick else args.tracks), args.quick)


if __name__ == "__main__":
    main()
