"""Few-step solvers chosen on the validation split, reported on the test clips.

1. Validation (``--val-clips`` clips of whole validation scenes, seed 7): DDPM at T steps and
   every candidate setting at T/5 steps (respaced ancestral DDPM σ² ∈ {β, β̃}, DDIM
   η ∈ {0, 0.5}, DPM-Solver++(2M), SDE-DPM-Solver++(2M), each with time or log-SNR spacing),
   K α draws per clip, one thread, in this process.
2. Choice: per family the setting with the lowest validation minADE at T/5 steps; the
   headline solver is the family choice with the lowest validation minADE.
3. Test, once: the same clips, K and α draws as ``svo-infer predict evaluate --suite ...
   --eval-clips 400 --ddpm-clips 80`` (the first ``--test-clips`` clips of the 400-clip
   evaluation subset, seed 0): DDPM-T, DDIM-T/5 and DDIM-T/10 (the reference rows) and the
   chosen settings at T/5 and T/10 steps (:func:`diffusion.experiment.solver_comparison`).

4. Robustness: the reference rows and the choices at T/5 again on the same test clips with
   ``--extra-seeds`` (other α draws and diffusion noise); the test table also carries a paired
   bootstrap 90 % interval over clips of each minADE ratio.

Writes ``--out`` (markdown: the test table, the seed table, the validation table, the choice)
and the test and validation tables as CSV beside it.

    python experiments/svo_helps_prediction/solver_choice.py --suite out/svo_helps_prediction \
        --out out/svo_helps_prediction/solver_choice.md
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np
import pandas as pd
import torch

from diffusion import load_checkpoint
from diffusion.experiment import (
    FAST_SOLVERS,
    _md,
    load_data,
    scene_subset,
    solver_comparison,
    solver_configs,
    solver_label,
)

FAMILIES = {
    "respaced DDPM (stochastic)": [
        {"kind": "ddpm", "variance": v, "spacing": s}
        for v in ("beta", "posterior")
        for s in ("time", "logsnr")
    ],
    "DDIM": [
        {"kind": "ddim", "eta": e, "spacing": s} for e in (0.0, 0.5) for s in ("time", "logsnr")
    ],
    "DPM-Solver++(2M) (deterministic)": [
        {"kind": "dpmpp2m", "spacing": s} for s in ("time", "logsnr")
    ],
    "SDE-DPM-Solver++(2M) (stochastic)": [
        {"kind": "dpmpp2m-sde", "spacing": s} for s in ("time", "logsnr")
    ],
}

SHOW = [
    "sampler",
    "steps",
    "wall [s]",
    "CPU [s]",
    "trajectories/s",
    "minADE",
    "minFDE",
    "ES",
    "cov90@3s",
    "cov90@5s",
    "minADE vs DDPM",
    "speed vs DDPM",
]


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--suite", required=True, help="suite folder with post.pt")
    p.add_argument("--scenes", type=int, default=3600)
    p.add_argument("--eval-clips", type=int, default=400)
    p.add_argument("--test-clips", type=int, default=80)
    p.add_argument("--val-clips", type=int, default=240)
    p.add_argument("--k", type=int, default=20)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--divisor", type=int, default=5, help="choose at T/divisor steps (5)")
    p.add_argument("--out", default=None, help="markdown path (default SUITE/solver_choice.md)")
    p.add_argument("--validation-only", action="store_true")
    p.add_argument(
        "--test-only",
        action="store_true",
        help="skip the validation: DDPM-T, DDIM-T/d and diffusion.experiment.FAST_SOLVERS "
        "(the recorded validation choice) at T/d on the test clips, one seed",
    )
    p.add_argument(
        "--extra-seeds",
        type=int,
        nargs="*",
        default=[1, 2],
        help="re-run DDPM-T, DDIM-T/d and the choices at T/d with these seeds (robustness)",
    )
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    out = a.out or os.path.join(a.suite, "solver_choice.md")
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    _, sp = load_data(a.scenes, 0)
    model = load_checkpoint(os.path.join(a.suite, "post.pt"))
    T = model.config.steps
    n_fast = max(1, T // a.divisor)

    if a.test_only:
        te = scene_subset(sp["test"], a.eval_clips)
        sub = te[np.arange(min(a.test_clips, len(te)))]
        cfgs = solver_configs(T, FAST_SOLVERS, (a.divisor,))
        test = solver_comparison(model, sub, cfgs, k=a.k, seed=a.seed)
        test.to_csv(os.path.splitext(out)[0] + ".csv", index=False)
        shown = _shown(test)
        with open(out, "w") as f:
            f.write(
                f"### Recorded sampler choice, {len(sub)} test clips, K = {a.k}, seed {a.seed}"
                "\n\n" + _md(shown) + "\n"
            )
        print(shown.to_string())
        return
    # 1. validation
    va = scene_subset(sp["val"], a.val_clips)
    cands = [(fam, c) for fam, cs in FAMILIES.items() for c in cs]
    cfgs = [{"kind": "ddpm", "steps": T, "variance": "beta", "spacing": "time", "full": True}]
    cfgs += [{**c, "steps": n_fast} for _, c in cands]
    t0 = time.perf_counter()
    val = solver_comparison(model, va, cfgs, k=a.k, seed=a.seed)
    val.insert(1, "family", ["reference"] + [f for f, _ in cands])
    print(f"validation ({len(va)} clips, {time.perf_counter() - t0:.0f} s)", flush=True)
    print(val[["sampler", "steps", "minADE", "ES", "cov90@5s", "minADE vs DDPM"]].to_string())

    # 2. the choice: lowest validation minADE per family; headline = lowest overall
    chosen, why = [], {}
    for fam in FAMILIES:
        r = val[val.family == fam]
        best = r.minADE.idxmin()
        chosen.append({k: v for k, v in cfgs[best].items() if k != "steps"})
        why[fam] = (
            solver_label(cfgs[best]),
            float(val.minADE[best]),
            float(val["minADE vs DDPM"][best]),
        )
    head = min(why, key=lambda f: why[f][1])
    print("chosen:", json.dumps(chosen), "headline:", head, flush=True)
    if [dict(c) for c in FAST_SOLVERS] != chosen:
        print("note: diffusion.experiment.FAST_SOLVERS differs from this choice", flush=True)
    val_path = os.path.splitext(out)[0] + "_validation.csv"
    val.to_csv(val_path, index=False)
    if a.validation_only:
        return
    # the best deterministic setting on validation (the claim is also checked for one)
    det_rows = [i for i, c in enumerate(cfgs) if i > 0 and not _stochastic(c)]
    best_det = min(det_rows, key=lambda i: val.minADE[i])
    det_label = solver_label(cfgs[best_det])

    # 3. test, once
    te = scene_subset(sp["test"], a.eval_clips)
    sub = te[np.arange(min(a.test_clips, len(te)))]
    t0 = time.perf_counter()
    test_cfgs = solver_configs(T, chosen, (a.divisor, 2 * a.divisor))
    test = solver_comparison(model, sub, test_cfgs, k=a.k, seed=a.seed)
    print(f"test ({len(sub)} clips, {time.perf_counter() - t0:.0f} s)")
    print(test[SHOW + ["ratio CI lo", "ratio CI hi"]].to_string())
    test.to_csv(os.path.splitext(out)[0] + ".csv", index=False)

    # 4. the same clips with other seeds (other α draws and noise): the solvers' own noise
    keep = [0] + [i for i, c in enumerate(test_cfgs) if i > 0 and c["steps"] == n_fast]
    seeds = {a.seed: test["minADE vs DDPM"].iloc[keep].tolist()}
    for sd in a.extra_seeds:
        r = solver_comparison(model, sub, [test_cfgs[i] for i in keep], k=a.k, seed=sd)
        seeds[sd] = r["minADE vs DDPM"].tolist()
        print(f"seed {sd}:", [f"{v:.3f}" for v in seeds[sd]], flush=True)
    seed_tab = pd.DataFrame(
        {"sampler": test.sampler.iloc[keep].tolist(), "steps": test.steps.iloc[keep].tolist()}
        | {f"seed {sd}": v for sd, v in seeds.items()}
    )
    seed_tab["mean"] = seed_tab[[f"seed {sd}" for sd in seeds]].mean(axis=1)

    def ratio(label):
        r = test[(test.sampler == label) & (test.steps == n_fast)]
        return r.iloc[0] if len(r) else None

    h, d = ratio(why[head][0]), ratio(det_label)
    shown = _shown(test)
    verdict = lambda v: "meets" if v <= 1.05 else "misses"  # noqa: E731
    with open(out, "w") as f:
        f.write(
            f"### Samplers side by side, posterior-draw model, {len(sub)} test clips, K = {a.k}\n\n"
            f"The first {len(sub)} clips of the {len(te)}-clip evaluation subset (the same clips "
            f"and α draws, seed {a.seed}, as the earlier DDPM/DDIM table); every row in one "
            "process, one torch thread, on a CPU shared with another job (CPU [s] is the "
            "process time; wall [s] and trajectories/s include waits for the shared cores). "
            "Settings chosen on the validation split (below), reported once here. "
            "90 % CI: paired bootstrap over the clips of the minADE ratio to DDPM.\n\n"
            + _md(shown)
            + "\n\n"
            f"Headline (lowest validation minADE at {n_fast} steps, {T // n_fast}× fewer than "
            f"DDPM-{T}): **{why[head][0]}**, test minADE {h['minADE vs DDPM']:.3f}× DDPM "
            f"({verdict(h['minADE vs DDPM'])} the ≤ 5 % target). Best *deterministic* setting on "
            f"validation: {det_label}, test {d['minADE vs DDPM']:.3f}× DDPM "
            f"({verdict(d['minADE vs DDPM'])}).\n\n"
            f"Same test clips, other seeds (other α draws and diffusion noise), minADE / "
            f"DDPM-{T}'s at the same seed:\n\n" + _md(seed_tab) + "\n\n"
            f"### Validation: {len(va)} clips of whole validation scenes (seed 7), K = {a.k}, "
            f"candidates at {n_fast} steps, seed {a.seed}\n\n"
            + _md(val[["family"] + [c for c in SHOW if c not in ("CPU [s]",)]])
            + "\n\nChosen per family (lowest validation minADE): "
            + "; ".join(
                f"{fam}: {lab} ({v:.3f}, {r:.3f}× DDPM)" for fam, (lab, v, r) in why.items()
            )
            + ".\n"
        )
    print(seed_tab.to_string())
    print("wrote", out)


def _shown(test):
    """The test table's shown columns plus the bootstrap interval of the minADE ratio."""
    shown = test[SHOW].copy()
    shown["90 % CI (clips)"] = [
        f"{lo:.3f}–{hi:.3f}"
        for lo, hi in zip(test["ratio CI lo"], test["ratio CI hi"], strict=True)
    ]
    return shown


def _stochastic(c):
    return c["kind"] in ("ddpm", "dpmpp2m-sde") or (c["kind"] == "ddim" and c.get("eta", 0) > 0)


if __name__ == "__main__":
    main()
