"""The HMM's switch probability ρ with and without its prior, on switching merges.

The simulator's merge (:func:`svo_infer.sim.merge`, its own defaults for the drivers unless
``--drivers receding``) with the target's α switching once, 3π/4 → π/8 at ``ts`` s; seeds
11, 12, 13 × ts ∈ {4, 6, 8} s (the simulator acts every 0.2 s and, at its defaults, replans every
14 steps — at 0, 2.8, 5.6, 8.4 s — so the switches at 6 and 8 s both reach the behaviour at the
8.4 s replanning: the same tracks, scored against different truths); tracked at 5 Hz (the target only, first-action likelihood of
:func:`~svo_infer.sim.merge_reward`, longitudinal actions, the default rationality prior) by

* ``ml``: ``HMM(rho_prior=None)``, ρ by maximum marginal likelihood (the release before the prior);
* ``prior``: ``HMM()``, ρ integrated out under the default ``SwitchPrior()`` (10–60 s between
  switches, 90 %).

Per run: the 90 % HDI's coverage of the true α(t) (the preference, ``alpha_at(schedule,
t_action)``) over the track's steps — by its hull [hdi_low, hdi_high] and by the HDI set, and the
share of steps "confidently wrong" (the set excludes the truth with sd < 0.3 rad) —, its coverage of the α of the plan in force
(``alpha_plan`` of the truth table), ρ against the true switch rate (one switch over the
track's T − 1 transitions, 1/(T − 1) per step) and, for ``prior``, ρ's 90 % interval.

    python experiments/tastes_not_svo/switching.py [--quick] [--drivers merge|receding|model]
        [--serial check|adjust] [--tastes step|regime] [--out FILE]

``--quick``: seed 11 only. Writes a markdown table to ``--out`` (default: print only).
"""

from __future__ import annotations

import argparse
import inspect
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
import svo_infer as svo  # noqa: E402
from svo_infer.data import resample  # noqa: E402
from svo_infer.sim import MERGE_TARGET, alpha_at, merge, merge_reward  # noqa: E402
from svo_infer.temporal.hmm import parse_hdi_set  # noqa: E402

SEEDS = (11, 12, 13)
SWITCH_TIMES = (4.0, 6.0, 8.0)


def rules(tastes: str = "step") -> dict:
    """The two ρ rules with the HMM's ``tastes`` (``step``: the default; ``regime``: one taste
    offset per regime, :mod:`svo_infer.temporal.hmm.regimes`)."""
    return {"ml": svo.HMM(rho_prior=None, tastes=tastes), "prior": svo.HMM(tastes=tastes)}


DRIVERS = {"merge": {}, "receding": {"commit": 1, "safety_params": None},
           "model": {"commit": 1, "safety_params": False, "hz": 5.0}}


def one(seed: int, ts: float, drivers: str, serial: str = "check", tastes: str = "step") -> list[dict]:
    sched = ((0.0, 3 * math.pi / 4), (ts, math.pi / 8))
    kw = DRIVERS[drivers]
    tr, truth = merge(seed=seed, target_alpha=sched, **kw)
    tracks = resample(tr, hz=5)
    spec = svo.LikelihoodSpec(reward=merge_reward(), actions="longitudinal", scoring="first-action")
    g = truth[truth["vehicle_id"] == MERGE_TARGET].sort_values("t")
    out = []
    for name, rule in rules(tastes).items():
        t0 = time.perf_counter()
        res = svo.track(tracks, [MERGE_TARGET], likelihood=spec, update=rule, progress=False, serial=serial)
        sec = time.perf_counter() - t0
        t = res.table
        ta = t["t_action"].to_numpy()
        a_true = alpha_at(sched, ta)
        a_plan = np.interp(ta, g["t"].to_numpy(), g["alpha_plan"].to_numpy())
        k = np.searchsorted(g["t"].to_numpy(), ta - 1e-9)  # the plan in force (piecewise constant)
        a_plan = g["alpha_plan"].to_numpy()[np.clip(k, 0, len(g) - 1)]
        lo, hi = t["hdi_low"].to_numpy(), t["hdi_high"].to_numpy()
        # the HDI *set* (a union of intervals where the marginal is multimodal) and "confidently wrong":
        # the set excludes the truth with sd < 0.3 rad
        in_set = np.array([any(a <= x <= b for a, b in parse_hdi_set(h)) for h, x in zip(t["hdi_set"], a_true,
                                                                                          strict=True)])
        n = len(t)
        a = t.attrs
        out.append(dict(seed=seed, ts=ts, rule=name, steps=n, cov=float(((lo <= a_true) & (a_true <= hi)).mean()),
                        cov_set=float(in_set.mean()), wrong=float((~in_set & (t["sd"].to_numpy() < 0.3)).mean()),
                        cov_plan=float(((lo <= a_plan) & (a_plan <= hi)).mean()), rho=float(a["rho"]),
                        rho_low=a.get("rho_low", math.nan), rho_high=a.get("rho_high", math.nan),
                        rho_true=1.0 / (n - 1), at_bound=a["rho_at_bound"], seconds=sec,
                        serial_r1=float(t["serial_r1"].iloc[0]), misfit_serial=bool(t["misfit_serial"].iloc[0]),
                        serial_temper=float(t["serial_temper"].iloc[0]) if "serial_temper" in t else 1.0))
    return out


def table(rows: list[dict]) -> str:
    lines = ["| seed | ts [s] | steps | ρ true | ML: cov α | ML: cov plan | ML: ρ (×true) | prior: cov α | "
             "prior: cov plan | prior: ρ [90 %] (×true) |", "|" + "---|" * 10]
    by = {}
    for r in rows:
        by.setdefault((r["seed"], r["ts"]), {})[r["rule"]] = r
    for (seed, ts), d in by.items():
        m, p = d["ml"], d["prior"]
        lines.append(
            f"| {seed} | {ts:g} | {m['steps']} | {m['rho_true']:.4f} | {m['cov']:.2f} | {m['cov_plan']:.2f} | "
            f"{m['rho']:.3g}{' (at bound)' if m['at_bound'] else ''} (×{m['rho'] / m['rho_true']:.2f}) | "
            f"{p['cov']:.2f} | {p['cov_plan']:.2f} | {p['rho']:.3g} [{p['rho_low']:.3g}, {p['rho_high']:.3g}] "
            f"(×{p['rho'] / p['rho_true']:.2f}) |")
    for name in ("ml", "prior"):
        rs = [r for r in rows if r["rule"] == name]
        ratio = np.array([r["rho"] / r["rho_true"] for r in rs])
        sr = np.array([r["serial_r1"] for r in rs])
        lines.append(f"\n**{name}**: serial dependence r {sr.min():.2f}…{sr.max():.2f}, flagged "
                     f"{sum(r['misfit_serial'] for r in rs)}/{len(rs)}, λ {min(r['serial_temper'] for r in rs):.2f}…"
                     f"{max(r['serial_temper'] for r in rs):.2f}.")
        lines.append(f"\n**{name}**: mean coverage of α {np.mean([r['cov'] for r in rs]):.3f} (by the HDI set "
                     f"{np.mean([r['cov_set'] for r in rs]):.3f}; confidently wrong on "
                     f"{np.mean([r['wrong'] for r in rs]):.3f} of the steps), of the plan's α "
                     f"{np.mean([r['cov_plan'] for r in rs]):.3f}; ρ/ρ_true from {ratio.min():.2f} to "
                     f"{ratio.max():.2f} ({int(((ratio >= 1 / 3) & (ratio <= 3)).sum())}/{len(rs)} within ×3); "
                     f"{np.mean([r['seconds'] for r in rs]):.1f} s per track call.")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="seed 11 only")
    ap.add_argument("--drivers", choices=sorted(DRIVERS), default="merge",
                    help="merge: sim.merge's own defaults (plans executed 14 steps = 2.8 s; output at 10 Hz); "
                         "receding: commit=1 with the safety layer (output at 10 Hz); model: commit=1, no safety "
                         "layer, output at the simulator's own 5 Hz step: the model's own law")
    ap.add_argument("--serial", choices=("check", "adjust"), default="check",
                    help="track(serial=...): check the residuals' serial dependence, or also temper by it")
    ap.add_argument("--tastes", choices=("step", "regime"), default="step",
                    help="HMM(tastes=...): each step's taste offsets integrated separately (the default), or one "
                         "offset per regime between switches")
    ap.add_argument("--out", type=Path, default=None, help="write the markdown table here")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    seeds = SEEDS[:1] if args.quick else SEEDS
    rows = []
    for seed in seeds:
        for ts in SWITCH_TIMES:
            rows += one(seed, ts, args.drivers, args.serial, args.tastes)
            print(*(f"{r['seed']} ts={r['ts']:g} {r['rule']}: cov {r['cov']:.2f} (plan {r['cov_plan']:.2f}) "
                    f"rho {r['rho']:.3g} true {r['rho_true']:.3g} ({r['seconds']:.1f} s)" for r in rows[-2:]),
                  sep="\n", flush=True)
    sig = inspect.signature(merge).parameters
    drv = {"merge": f"sim.merge defaults: commit={sig['commit'].default}, safety_params={sig['safety_params'].default}",
           "receding": "commit=1, safety_params=None (receding horizon, safety layer; output at 10 Hz, resampled to 5 Hz)",
           "model": "commit=1, safety_params=False, hz=5 (receding horizon, output at the simulator's own 5 Hz: "
                    "the model's law)",
           }[args.drivers] + f"; serial={args.serial}; HMM tastes={args.tastes}"
    text = f"Drivers: {drv}. Total {time.perf_counter() - t0:.0f} s.\n\n" + table(rows)
    print(text)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")


if __name__ == "__main__":
    main()
