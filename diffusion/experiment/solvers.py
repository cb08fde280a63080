"""Few-step solvers side by side: the settings compared, their labels and the comparison
table (the same clips and α draws for every solver)."""

from __future__ import annotations

import time

import pandas as pd
import torch

from ..evaluate import full_metrics
from ..predict import predict

__all__ = ["FAST_SOLVERS", "solver_label", "solver_configs", "solver_comparison"]

FAST_SOLVERS = (
    {"kind": "ddpm", "variance": "posterior", "spacing": "time"},
    {"kind": "ddim", "eta": 0.5, "spacing": "logsnr"},
    {"kind": "dpmpp2m", "spacing": "time"},
    {"kind": "dpmpp2m-sde", "spacing": "time"},
)
"""One setting per few-step solver family for the comparison table (run at T/5 and T/10
steps): respaced ancestral DDPM with the posterior variance (stochastic), DDIM η = 0.5 with
log-SNR spacing (stochastic), DPM-Solver++(2M) (deterministic), SDE-DPM-Solver++(2M)
(stochastic), time spacing unless said. Each is its family's lowest validation minADE at
T/5 = 40 steps for the posterior-draw model of the "does SVO help prediction?" suite (240
validation clips, K = 20; ``experiments/svo_helps_prediction/solver_choice.py``,
``experiments/svo_helps_prediction/results/solvers.md``); the test split played no part."""


def solver_label(cfg: dict) -> str:
    """A name for a solver setting ``{"kind", "steps", ...}`` that says what it is."""
    kind, sp = cfg["kind"], cfg.get("spacing", "time")
    space = "" if sp == "time" else ", log-SNR spacing"
    if kind == "ddpm":
        var = "σ²=β̃" if cfg.get("variance", "beta") == "posterior" else "σ²=β"
        full = cfg.get("steps") is None or cfg.get("full", False)
        return f"DDPM{'' if full else ' respaced'} ({var}{space}; stochastic)"
    if kind == "ddim":
        eta = float(cfg.get("eta", 0.0))
        return f"DDIM (η={eta:g}{space}; {'stochastic' if eta > 0 else 'deterministic'})"
    if kind == "dpmpp2m":
        return f"DPM-Solver++(2M) ({space[2:] + '; ' if space else ''}deterministic)"
    if kind == "dpmpp2m-sde":
        return f"SDE-DPM-Solver++(2M) ({space[2:] + '; ' if space else ''}stochastic)"
    raise ValueError(f"unknown solver kind {kind!r}")


def solver_configs(T: int, fast=FAST_SOLVERS, divisors=(5, 10)) -> list[dict]:
    """The comparison's settings: DDPM at T, DDIM (η = 0) at T/5 and T/10 (the reference),
    then every ``fast`` setting at T/d for each divisor d (an η = 0 time-spaced DDIM in
    ``fast`` is not repeated)."""
    ref = {"kind": "ddim", "eta": 0.0, "spacing": "time"}
    out = [{"kind": "ddpm", "steps": T, "variance": "beta", "spacing": "time", "full": True}]
    out += [{**ref, "steps": max(1, T // d)} for d in divisors]
    for d in divisors:
        for f in fast:
            c = {**f, "steps": max(1, T // d)}
            if not (c["kind"] == "ddim" and c.get("eta", 0.0) == 0 and c["spacing"] == "time"):
                out.append(c)
    return out


def solver_comparison(
    model, part, configs, *, k: int = 20, seed: int = 0, ci: float = 0.9, n_boot: int = 2000
) -> pd.DataFrame:
    """Run each solver setting on the same clips and α draws (``seed``; the α draws come
    first from the generator, so they are the same for every solver) in this process.

    ``model``: a Predictor; ``part``: InteractionData (``.clips``, ``.draws``); ``configs``:
    dicts with ``kind``, ``steps`` and the solver options (``variance``, ``eta``,
    ``spacing``). One row per setting: ``sampler`` (the solver's label), kind, steps, options,
    wall and CPU seconds, trajectories/s (wall), minADE, minFDE, energy score, cov90 at 3 and
    5 s, and minADE and speed relative to the first row (the DDPM reference), and a paired
    bootstrap ``ci`` interval of the minADE ratio over clips (``n_boot`` resamples of the clips,
    seed 0; it holds the clips' sampling variability, not the solvers' own noise). Positions in
    metres.
    """
    gt, dt = part.clips.target_future, part.clips.dt
    rows, per_clip = [], []
    for c in configs:
        t0, c0 = time.perf_counter(), time.process_time()
        p = predict(
            model,
            part.clips,
            part.draws,
            k=k,
            solver=c["kind"],
            steps=c["steps"],
            variance=c.get("variance", "beta"),
            eta=c.get("eta", 0.0),
            spacing=c.get("spacing", "time"),
            seed=seed,
        )
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        fm = full_metrics(p.trajectories, gt, dt)
        per_clip.append((p.trajectories - gt[:, None]).norm(dim=-1).mean(-1).min(1).values)
        rows.append(
            {
                "sampler": solver_label(c),
                "kind": c["kind"],
                "steps": int(c["steps"]),
                "options": ", ".join(
                    f"{o}={c[o]}" for o in ("variance", "eta", "spacing") if o in c
                ),
                "wall [s]": wall,
                "CPU [s]": cpu,
                "trajectories/s": len(part) * k / wall,
                "minADE": fm["minADE"],
                "minFDE": fm["minFDE"],
                "ES": fm["ES"],
                "cov90@3s": fm.get("cov90@3s", float("nan")),
                "cov90@5s": fm.get("cov90@5s", float("nan")),
            }
        )
    sm = pd.DataFrame(rows)
    sm["minADE vs DDPM"] = sm["minADE"] / sm["minADE"].iloc[0]
    idx = torch.randint(
        0, len(part), (n_boot, len(part)), generator=torch.Generator().manual_seed(0)
    )
    ref = per_clip[0][idx].mean(1)
    q = torch.tensor([(1 - ci) / 2, (1 + ci) / 2], dtype=torch.float64)
    lo_hi = [torch.quantile((pc[idx].mean(1) / ref).double(), q).tolist() for pc in per_clip]
    sm["ratio CI lo"] = [v[0] for v in lo_hi]
    sm["ratio CI hi"] = [v[1] for v in lo_hi]
    sm["speed vs DDPM"] = sm["trajectories/s"] / sm["trajectories/s"].iloc[0]
    return sm


