"""Is the estimated SVO fooled by drivers' own tastes? Coverage of α on heterogeneous drivers.

Simulated highway drivers with known α ∈ {0, π/4, π/2} who also differ in what the estimator
does not model: their desired speeds spread N(0, 2²) m/s around their lane's flow speed, and
each one's taste for progress (its weight of the ``speed`` feature) is its own, × U(0.5, 2).
Every driver's α is estimated from 24 s of its track (``svo.track``, ``update="exact"``: the
pooled posterior of all its windows) and the 90 % bands are checked against the truth.

    python experiments/tastes_not_svo/coverage.py --model default
    python experiments/tastes_not_svo/coverage.py --model default --quick --out /tmp/x

Writes ``OUT/<name>.md`` (the table) and ``OUT/<name>.csv`` (one row per driver), where
``<name>`` is the model's name, with ``-<option>-speed`` appended for a ``--desired-speed``
other than ``free-flow``, ``-no-tastes`` for the homogeneous control and ``-quick`` for
``--quick``; prints the table. A new likelihood model is one entry of :data:`MODELS`.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.stats import spearmanr
from tqdm.auto import tqdm

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

import svo_infer as svo  # noqa: E402
from svo_infer.sim import highway  # noqa: E402

#: The likelihood models compared, by name: a function returning the ``LikelihoodSpec``.
MODELS = {
    "default": lambda: svo.LikelihoodSpec(actions="longitudinal"),
    # the default model before the tastes were integrated out: desired speed and progress weight assumed
    "assumed-tastes": lambda: svo.LikelihoodSpec(actions="longitudinal", nuisance=None),
    "beta1": lambda: svo.LikelihoodSpec(actions="longitudinal", rationality=None),
}

ALPHAS = (0.0, math.pi / 4, math.pi / 2)  # [rad] the true SVOs
NOISES = (0.5, 1.0, 2.0)  # the MaxEnt draw's scale (1 = the model's own law)
DESIRED_SPEED_SD = 2.0  # [m/s] spread of desired speeds around the lane's flow speed
PROGRESS_SCALE = (0.5, 2.0)  # range of each driver's factor on its speed weight
N_LANES = 3
HZ = 5.0  # [Hz] output rate (the estimator's)
WARMUP = 4.0  # [s] simulated before a driver's first window
SPAN = 24.0  # [s] of window starts per driver
WINDOW = 15  # frames per window (H)
HDI = 0.9
SD_CONFIDENT = 0.3  # [rad] a posterior narrower than this is "confident"
#: --prior -> the prior on each driver's α: the default TN(0, π/4) on [−π/2, π], or (a diagnostic)
#: one flat on the same support (σ = 100 rad: a density ratio ≤ 1.0001 across it), which shows
#: what the likelihood alone says where the default prior decides
PRIORS = {"default": lambda: None,
          "flat": lambda: svo.TruncatedNormal(0.0, 100.0, -math.pi / 2, math.pi)}
#: --desired-speed -> svo.windows' argument ("truth": the simulated drivers' own, a diagnostic)
DESIRED_SPEEDS = {"recording": None, "free-flow": "free-flow", "truth": "truth"}


def scene(noise: float, per_alpha: int, seed: int, span: float, tastes: bool = True, safety: bool = True):
    """One heterogeneous 3-lane highway at MaxEnt noise ``noise``: ``per_alpha`` drivers per α
    of :data:`ALPHAS` among IDM traffic (a third of the vehicles are MaxEnt drivers), planning
    with the response reward. Returns ``(tracks, truth)`` of the whole run
    (``WARMUP + span + (WINDOW − 1)/HZ`` s). ``tastes=False``: the control, the simulator's
    homogeneous drivers (desired speeds ± 1.5 m/s, no progress taste of their own);
    ``safety=False``: the MaxEnt drivers execute their plans without the safety layer."""
    n_ctrl = per_alpha * len(ALPHAS)
    duration = WARMUP + span + (WINDOW - 1) / HZ
    return highway(
        n_lanes=N_LANES, length_s=duration, n_vehicles=3 * n_ctrl, n_controlled=n_ctrl,
        alphas=ALPHAS, seed=seed, hz=HZ, noise=noise, reward=svo.RewardModel.response(),
        desired_speed_sd=DESIRED_SPEED_SD if tastes else 1.5,
        progress_scale=PROGRESS_SCALE if tastes else None,
        recording=f"noise{noise:g}", **({} if safety else {"safety_params": False}),
    )


def estimate_drivers(tracks, truth, spec, desired_speed: str, noise: float, bar,
                     neighbour_motion: str = "observed", prior=None, serial: str = "check") -> list[dict]:
    """The pooled (last-window) posterior of every MaxEnt driver of a scene, from its windows
    after :data:`WARMUP`; one dict per driver."""
    seen = tracks[tracks["t"] >= WARMUP - 1e-9].reset_index(drop=True)
    seen.attrs = dict(tracks.attrs)
    ff = svo.data.free_flow_speed(seen)
    first = truth.drop_duplicates("vehicle_id").set_index("vehicle_id")
    rec = str(seen["recording"].iloc[0])
    p85 = float(seen["speed"].quantile(0.85))  # the windows' default desired speed (one recording)
    own = first["desired_speed"] if desired_speed == "truth" else None
    rows = []
    for vid in tracks.attrs["controlled"]:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            res = svo.track(seen, int(vid), update="exact", likelihood=spec,
                            desired_speed=own if own is not None else DESIRED_SPEEDS[desired_speed],
                            neighbour_motion=neighbour_motion, prior=prior, progress=False, serial=serial)
        last = res.table.iloc[-1]
        a = float(first.loc[vid, "alpha"])
        covered = float(last["hdi_low"]) <= a <= float(last["hdi_high"])
        rows.append(dict(
            noise=noise, vehicle_id=int(vid), alpha=a, alpha_deg=math.degrees(a),
            desired_speed=float(first.loc[vid, "desired_speed"]),
            free_flow_speed=float(ff.loc[(rec, int(vid)), "desired_speed"]),
            free_flow_source=str(ff.loc[(rec, int(vid)), "source"]),
            desired_speed_used={"recording": p85, "truth": float(first.loc[vid, "desired_speed"])}.get(
                desired_speed, float(ff.loc[(rec, int(vid)), "desired_speed"])),
            progress_scale=float(first.loc[vid, "progress_scale"]),
            n_windows=len(res.table), mean=float(last["mean"]), sd=float(last["sd"]),
            hdi_low=float(last["hdi_low"]), hdi_high=float(last["hdi_high"]), covered=covered,
            confidently_wrong=(not covered) and float(last["sd"]) < SD_CONFIDENT,
            serial_r1=float(last.get("serial_r1", math.nan)), misfit_serial=bool(last.get("misfit_serial", False)),
            serial_temper=float(last.get("serial_temper", 1.0)),
            warnings=len(caught),
        ))
        bar.update(1)
    return rows


def _summary(g: pd.DataFrame) -> dict:
    err = g["mean"] - g["alpha"]
    return {
        "n": len(g),
        "coverage": g["covered"].mean(),
        "confidently wrong": g["confidently_wrong"].mean(),
        "mean of means [°]": math.degrees(g["mean"].mean()),
        "RMSE [°]": math.degrees(float(np.sqrt((err ** 2).mean()))),
        "v_des bias [m/s]": float((g["desired_speed_used"] - g["desired_speed"]).mean()),
        "serial flagged": g["misfit_serial"].mean() if "misfit_serial" in g else float("nan"),
    }


def tables(df: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Per cell (α × noise) and overall (per noise and all): n, 90 % coverage, confidently
    wrong share, mean of posterior means, RMSE, and the mean error of the desired speed the
    estimator was given; the overall rows add Spearman(mean, truth) and the share of drivers
    with a free-flow speed of their own (the others take the recording's)."""
    cells = pd.DataFrame([{"α [°]": round(a), "noise": f"{nz:g}", **_summary(g)}
                          for (a, nz), g in df.groupby(["alpha_deg", "noise"])])
    over = []
    for label, g in [*((f"noise {nz:g}", g) for nz, g in df.groupby("noise")), ("all", df)]:
        rho = spearmanr(g["mean"], g["alpha"]).statistic if g["alpha"].nunique() > 1 else float("nan")
        s = _summary(g)
        over.append({"drivers": label, "n": s["n"], "coverage": s["coverage"],
                     "confidently wrong": s["confidently wrong"], "Spearman": rho,
                     "RMSE [°]": s["RMSE [°]"], "v_des bias [m/s]": s["v_des bias [m/s]"],
                     "own free-flow speed": (g["free_flow_source"] == "own").mean(),
                     "serial flagged": s["serial flagged"]})
    return cells, pd.DataFrame(over)


def _markdown(df: pd.DataFrame) -> str:
    def fmt(v):
        return f"{v:.2f}" if isinstance(v, float) else str(v)

    lines = ["| " + " | ".join(df.columns) + " |", "|" + "---|" * len(df.columns)]
    lines += ["| " + " | ".join(fmt(v) for v in row) + " |" for row in df.itertuples(index=False)]
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--model", default="default", choices=sorted(MODELS))
    p.add_argument("--desired-speed", default="free-flow", choices=sorted(DESIRED_SPEEDS),
                   help="the estimator's desired speed: the recording's 85th-percentile speed, "
                        "or each driver's own free-flow speed (default); 'truth' (a diagnostic): the "
                        "simulated driver's desired speed")
    p.add_argument("--no-tastes", action="store_true",
                   help="the control: homogeneous drivers (desired speeds ±1.5 m/s, no progress taste)")
    p.add_argument("--no-safety", action="store_true",
                   help="a diagnostic: the MaxEnt drivers execute their plans without the safety layer")
    p.add_argument("--neighbour-motion", default="observed", choices=("observed", "constant-velocity"),
                   help="how the windows' neighbours move (svo.windows): as recorded, or as predicted at "
                        "the window's start (what the simulated drivers plan with)")
    p.add_argument("--prior", default="default", choices=sorted(PRIORS),
                   help="the prior on α: the default TN(0, π/4), or 'flat' on the same support (a diagnostic)")
    p.add_argument("--drivers-per-alpha", type=int, default=4, help="per α and noise level (4)")
    p.add_argument("--seed", type=int, default=0, help="scene k (noise level k) uses seed + k")
    p.add_argument("--quick", action="store_true", help="1 driver per α, noise 1, 12 s (a smoke run)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--serial", default="check", choices=("check", "adjust"),
                   help="track(serial=...): check the residuals' serial dependence (default) or also temper by it")
    p.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results")
    a = p.parse_args(argv)
    per_alpha, noises, span = (1, (1.0,), 12.0) if a.quick else (a.drivers_per_alpha, NOISES, SPAN)
    if per_alpha < 1:
        p.error("--drivers-per-alpha must be ≥ 1")
    name = (a.model + ("" if a.desired_speed == "free-flow" else f"-{a.desired_speed}-speed")
            + ("-no-tastes" if a.no_tastes else "") + ("-no-safety" if a.no_safety else "")
            + ("-cv" if a.neighbour_motion == "constant-velocity" else "")
            + ("" if a.prior == "default" else f"-{a.prior}-prior")
            + ("" if a.serial == "check" else f"-serial-{a.serial}")
            + ("-quick" if a.quick else ""))
    spec = MODELS[a.model]()
    t0 = time.perf_counter()
    rows = []
    bar = tqdm(total=len(noises) * per_alpha * len(ALPHAS), desc="drivers", disable=a.quiet)
    for k, noise in enumerate(noises):
        bar.set_postfix_str(f"simulating noise {noise:g}")
        tracks, truth = scene(noise, per_alpha, a.seed + k, span, tastes=not a.no_tastes, safety=not a.no_safety)
        bar.set_postfix_str(f"estimating noise {noise:g}")
        part = estimate_drivers(tracks, truth, spec, a.desired_speed, noise, bar, a.neighbour_motion,
                                PRIORS[a.prior](), a.serial)
        for r in part:
            r["safety_interventions"] = int(tracks.attrs["safety_interventions"])
        rows += part
    bar.close()
    seconds = time.perf_counter() - t0
    df = pd.DataFrame(rows)
    cells, over = tables(df)
    head = (f"# α coverage on heterogeneous drivers: model `{a.model}`\n\n"
            f"Desired speed given to the estimator: `{a.desired_speed}`; {per_alpha} driver(s) per α "
            f"per noise level, noise {', '.join(f'{n:g}' for n in noises)}; {span:g} s of window starts "
            f"per driver after a {WARMUP:g} s warm-up; seed {a.seed}; "
            + ("homogeneous drivers (the control): desired speeds lane flow + N(0, 1.5²) m/s, no progress "
               "scale. " if a.no_tastes else f"desired speeds lane flow + N(0, {DESIRED_SPEED_SD:g}²) m/s, "
               f"progress scale U{PROGRESS_SCALE}. ")
            + f"prior on α: `{a.prior}`; serial: `{a.serial}`; 90 % HDI; "
            f"confidently wrong = the band excludes the truth and sd < {SD_CONFIDENT} rad. "
            f"Run time {seconds:.0f} s.\n")
    text = f"{head}\n## Per cell (α × noise)\n\n{_markdown(cells)}\n\n## Overall\n\n{_markdown(over)}\n"
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / f"{name}.md").write_text(text, encoding="utf-8")
    df.to_csv(a.out / f"{name}.csv", index=False)
    print(text)
    print(f"wrote {a.out / (name + '.md')} and {a.out / (name + '.csv')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
