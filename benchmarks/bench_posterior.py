"""Benchmark of the SVO posterior (issue: speed targets).

Cases, each in a fresh subprocess so that peak memory (max RSS) is its own:
one window (hmc, grid, nuts); N windows as one batched HMC run; N windows by grid; Pyro NUTS
as one plate over n_plate windows; a loop of single-window NUTS runs (extrapolated from a
sample of the loop). Prints a markdown table: wall seconds, windows/s, ESS/s, peak memory.

    python benchmarks/bench_posterior.py [--n 1000] [--quick]
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run_case(case: str, n: int) -> dict:
    sys.path.insert(0, str(ROOT / "tests"))
    import warnings

    import numpy as np
    import torch
    from _windows import synthetic_windows

    from svo_infer.infer.estimate import estimate

    warnings.simplefilter("ignore")
    torch.set_num_threads(2)
    wins = synthetic_windows(n, seed=1)
    from svo_infer.infer.samplers import HMC, NUTS, Grid, PaperHMC

    sampler = {"hmc": HMC(), "paper-hmc": PaperHMC(), "grid": Grid(), "nuts": NUTS(num_chains=2),
               "nuts_plate": NUTS(num_chains=2, plate=True)}[case]
    # warm-up call on 2 windows (TorchScript compilation, lazy imports), not timed
    estimate(wins[:2], sampler=sampler if sampler.name != "nuts" else "grid", progress=False, warn=False)
    t0 = time.perf_counter()
    post = estimate(wins, sampler=sampler, progress=False, warn=False)
    t_est = time.perf_counter() - t0
    s = post.summary()
    t_all = time.perf_counter() - t0
    ess = float(np.nanmedian(s["ess_bulk"]))
    return {
        "case": case, "n": n, "wall_s": t_est, "wall_with_summary_s": t_all,
        "windows_per_s": n / t_est, "median_ess_bulk": ess,
        "ess_per_s": ess * n / t_est,
        "rhat_gt_101": float((s["r_hat"] > 1.01).mean()),
        "divergences": int(s["divergences"].sum()),
        "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    }


def spawn(case, n):
    out = subprocess.run([sys.executable, __file__, "--case", case, "--n", str(n)],
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=1000)
    p.add_argument("--quick", action="store_true", help="smaller N and fewer NUTS runs")
    p.add_argument("--case", default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.case:
        print(json.dumps(run_case(args.case, args.n)))
        return
    n = 200 if args.quick else args.n
    rows = [spawn("hmc", 1), spawn("grid", 1), spawn("nuts", 1), spawn("hmc", n), spawn("paper-hmc", n),
            spawn("grid", n), spawn("nuts_plate", 10 if args.quick else 50)]
    loop = spawn("nuts", 3 if args.quick else 10)
    loop = dict(loop, case=f"nuts loop (from {loop['n']}, extrapolated to {n})", n=n,
                wall_s=loop["wall_s"] / loop["n"] * n, windows_per_s=loop["windows_per_s"],
                ess_per_s=loop["ess_per_s"])
    rows.append(loop)
    hdr = "| case | N | wall [s] | windows/s | median ESS_bulk | ESS/s | R-hat>1.01 | divergences | peak RSS [MB] |"
    lines = [hdr, "|" + "---|" * 9]
    for r in rows:
        lines.append(f"| {r['case']} | {r['n']} | {r['wall_s']:.2f} | {r['windows_per_s']:.1f} | "
                     f"{r['median_ess_bulk']:.0f} | {r['ess_per_s']:.0f} | {100 * r['rhat_gt_101']:.1f} % | "
                     f"{r['divergences']} | {r['peak_mb']:.0f} |")
    print("\n".join(lines))
    print("\nNUTS rows use 2 chains (Pyro runs them one after another); hmc, paper-hmc and grid use 4 chains "
          "× (200 + 200) draws. Wall time excludes ArviZ summaries and a small untimed warm-up call "
          "(TorchScript compilation); windows are synthetic (tests/_windows.py).")


if __name__ == "__main__":
    main()
