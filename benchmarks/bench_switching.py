"""α(t) on switching receding-horizon drivers (α redrawn once per track at a random time):
90 % coverage, log score at the truth and RMSE of forget + share, forget with first-action
scoring, and the HMM (docs/model.md, "Time-varying SVO as a hidden Markov model").

    python benchmarks/bench_switching.py [--quick]
"""

from __future__ import annotations

import argparse
import math
import time
import warnings

import numpy as np
import torch

import svo_infer as svo
from svo_infer.sim import Vehicle, simulate


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tracks", type=int, default=24)
    p.add_argument("--quick", action="store_true", help="12 tracks")
    args = p.parse_args(argv)
    warnings.simplefilter("ignore")
    torch.set_num_threads(2)
    n = 12 if args.quick else args.tracks
    rng = np.random.default_rng(5)
    vehicles, ids, sched = [], [], {}
    for j in range(n):
        x0 = j * 600.0
        a1, a2 = rng.uniform(-math.pi / 4, math.pi / 2, 2)
        ts = float(rng.uniform(3.0, 8.0))
        s = [(0.0, float(a1)), (ts, float(a2))]
        vid = 4 * j + 1
        vehicles += [
            Vehicle(
                vehicle_id=vid,
                x=x0,
                vx=25.0,
                lane=2,
                desired_speed=30.0,
                controller="maxent",
                alpha=s,
            ),
            Vehicle(
                vehicle_id=vid + 1,
                x=x0 - 25.0,
                vx=25.0,
                lane=2,
                desired_speed=25.0,
                controller="idm",
            ),
            Vehicle(
                vehicle_id=vid + 2,
                x=x0 + 10.0,
                vx=24.0,
                lane=1,
                desired_speed=24.0,
                controller="idm",
            ),
            Vehicle(
                vehicle_id=vid + 3,
                x=x0 + 40.0,
                vx=24.0,
                lane=2,
                desired_speed=26.0,
                controller="idm",
            ),
        ]
        ids.append(vid)
        sched[vid] = s
    tracks, truth = simulate(vehicles, duration=0.2 * 55, hz=5, seed=3)
    wins = svo.windows(tracks, vehicle_id=ids, stride=1, desired_speed=30.0)
    print("windows", len(wins), "safety interventions", tracks.attrs["safety_interventions"])

    def truth_at(vid, t):
        return float(svo.sim.alpha_at(sched[vid], np.array([t]))[0])

    # the prior alone (no data): the floor every rule starts from
    prior = svo.default_prior()
    g = np.linspace(float(prior.low), float(prior.high), 2001)
    dens = np.exp(prior.log_prob(torch.as_tensor(g)).numpy())
    rows = [(v, t) for v in ids for t in tracks[tracks.vehicle_id == v]["t"].to_numpy()[:42]]
    tru = np.array([truth_at(v, t) for v, t in rows])
    lo, hi = np.interp([0.05, 0.95], np.cumsum(dens) / dens.sum(), g)
    print(f"prior alone: coverage of its central 90 % {((lo <= tru) & (tru <= hi)).mean():.2f}, log score "
          f"{np.mean(np.log(np.interp(tru, g, dens))):.2f}, RMSE {np.sqrt(((tru - (dens @ g) / dens.sum()) ** 2).mean()):.2f}",
          flush=True)
    fa = svo.LikelihoodSpec(actions="longitudinal", scoring="first-action")
    for name, kw in [
        (
            "forget+share (window)",
            dict(update="forget", likelihood=svo.LikelihoodSpec(actions="longitudinal")),
        ),
        ("forget (first-action)", dict(update="forget", likelihood=fa)),
        ("hmm (first-action, learned rho)", dict(update="hmm", likelihood=fa)),
        ("hmm (first-action, learned rho, capped steps censored)",
         dict(update="hmm", likelihood=fa.replace(censor=svo.ConstraintRule()))),
        ("hmm (first-action, learned rho, tau)", dict(update="hmm", likelihood=fa, tau=None)),
    ][: 4 if args.quick else None]:
        t0 = time.time()
        res = svo.track_windows(wins, progress=False, **kw)
        tab = res.table.copy()
        # the time the scored action refers to: first-action/hmm: t_end - 2.8 s; window: the window's end
        tcol = (
            tab["t_action"]
            if "t_action" in tab
            else tab["t_end"] - (2.8 if "first" in name else 0.0)
        )
        tab["truth"] = [truth_at(v, t) for v, t in zip(tab.vehicle_id, tcol, strict=False)]
        cov = ((tab.hdi_low <= tab.truth) & (tab.truth <= tab.hdi_high)).mean()
        rmse = np.sqrt(((tab["mean"] - tab.truth) ** 2).mean())
        # log score at the truth from the posterior's grid/draws: KDE-free: use the marginals where available
        if res.marginals is not None:
            g = np.asarray(res.marginals["grid"])
            dens = np.asarray(res.marginals["smoothed"])
            ls = np.mean(
                [np.log(max(np.interp(tr, g, d), 1e-12)) for tr, d in zip(tab.truth, dens, strict=False)]
            )
        elif res.posterior.grid is not None:
            gg, dd = res.posterior.grid
            ls = np.mean(
                [np.log(max(np.interp(tr, gi, di), 1e-12)) for tr, gi, di in zip(tab.truth, gg, dd, strict=False)]
            )
        else:
            ls = float("nan")
        extra = f", rho {res.table.attrs.get('rho'):.3f}" if "rho" in res.table.attrs else ""
        if "tau" in res.table.attrs:
            extra += f", tau {res.table.attrs['tau']:.3f}"
        if res.marginals is not None:  # the online (filtered) marginal, comparable with forget
            fd = np.asarray(res.marginals["filtered"])
            fls = np.mean([np.log(max(np.interp(tr, g, d), 1e-12)) for tr, d in zip(tab.truth, fd, strict=False)])
            fcov = ((tab.filt_hdi_low <= tab.truth) & (tab.truth <= tab.filt_hdi_high)).mean()
            extra += f"; filtered: coverage {fcov:.2f}, log score {fls:.2f}"
            lo, hi = tab.filt_hdi_low.to_numpy(), tab.filt_hdi_high.to_numpy()
        else:
            lo, hi = tab.hdi_low.to_numpy(), tab.hdi_high.to_numpy()
        # settling: seconds after the switch until the (filtered / online) band holds the new α for good
        settle = []
        tt = np.asarray(tcol, float)
        for v in ids:
            rows = np.flatnonzero(tab.vehicle_id.to_numpy() == v)
            ts = sched[v][1][0]
            after = rows[tt[rows] >= ts - 1e-9]
            ok = (lo[after] <= tab.truth.to_numpy()[after]) & (tab.truth.to_numpy()[after] <= hi[after])
            if len(after) == 0:
                continue
            bad = np.flatnonzero(~ok)
            settle.append(0.0 if len(bad) == 0 else (tt[after][bad[-1]] - ts + 0.2 if bad[-1] + 1 < len(after)
                                                    else np.inf))
        settle = np.asarray(settle)
        extra += (f"; settling median {np.median(settle):.1f} s, never settled {np.isinf(settle).sum()}"
                  f"/{len(settle)}")
        print(
            f"{name}: coverage {cov:.2f}, log score {ls:.2f}, RMSE {rmse:.2f} ({time.time() - t0:.1f}s){extra}",
            flush=True,
        )


if __name__ == "__main__":
    main()
