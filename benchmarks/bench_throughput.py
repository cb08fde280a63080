"""Throughput on recorded windows: windows per second of each estimator.

Windows: the bundled HighD sample (``svo_infer/sample_data/highd``; 24 vehicles, 30 s), cut at
stride 1 into 3,288 windows of 15 frames with up to 8 neighbour slots (4.5 present on average);
N of them (default 1,000), evenly spaced over the sample, are used. One process, one torch thread (the machine is shared),
each case timed after warm-up calls on 8 windows (TorchScript compilation, lazy imports) of both
the first release's model and the default; the grid cases report the fastest of ``--repeat`` runs
(default 3: the machine is shared and single runs vary by ±20 %), HMC one run.

Cases (each: windows → ``estimate`` with a fresh likelihood, so the likelihood build is included):
the first release's default — the paper's model (``LikelihoodSpec.paper()``: paper reward, demo
expansion, window scoring, β = 1) on the 1-D grid, the baseline of every ratio — and the same at
the optimum; the default model (``LikelihoodSpec()``: response reward, optimum, first-action
scoring, censoring, β inferred — the (α, β) posterior, β integrated in closed form, ``Grid`` on
the exact α-marginal with β drawn from its Gamma conditional), with window scoring, and at the
demonstration; HMC (``HMC()``, 4 chains × 200 + 200) on both models. Then: the default reward's
precompute per window (``RewardModel.derivatives``), ``Posterior.summary()`` per window, and end
to end (windows → estimate → summary → CSV table) per window with the default likelihood.
Where ``../shared/data/commonroad_us101`` exists (real NGSIM US-101 recordings as CommonRoad
scenarios), the first release's default, the default and the default with the tastes assumed
also on N windows of its longest scenario. Prints markdown tables.

    python benchmarks/bench_throughput.py [--n 1000] [--quick]
"""

from __future__ import annotations

import argparse
import io
import math
import os
import time
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "svo_infer" / "sample_data" / "highd" / "01_tracks.csv"
US101 = ROOT.parent / "shared" / "data" / "commonroad_us101"  # real recordings, where the checkout has them


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=1000)
    p.add_argument("--quick", action="store_true", help="N = 200, HMC 2 chains × 100 + 100")
    p.add_argument("--repeat", type=int, default=3, help="grid cases: the fastest of this many runs")
    args = p.parse_args(argv)

    import numpy as np
    import torch

    import svo_infer as svo
    from svo_infer.infer.samplers import HMC, Grid
    from svo_infer.model.likelihood import LikelihoodSpec

    torch.set_num_threads(1)
    warnings.simplefilter("ignore")
    all_wins = svo.windows(svo.resample(svo.read_tracks(SAMPLE), hz=5), stride=1)
    n = min(200 if args.quick else args.n, len(all_wins))
    wins = all_wins[np.linspace(0, len(all_wins) - 1, n).round().astype(np.int64)]
    K = wins.neighbours.shape[1]
    present = float(wins.neighbour_mask.any(-1).sum(1).double().mean())
    hmc = HMC(num_chains=2, num_warmup=100, num_samples=100) if args.quick else HMC()
    default = LikelihoodSpec()
    print(f"HighD sample: {len(all_wins)} windows at stride 1, N = {n} used ({K} neighbour slots, "
          f"{present:.1f} present on average); 1 torch thread; machine: {os.cpu_count()} cores shared with "
          f"other jobs (load average {os.getloadavg()[0]:.1f}); default expansion: laplace="
          f"{default.laplace!r}\n")

    def run(spec, sampler, on=None):
        on = wins if on is None else on
        best, post = math.inf, None
        for _ in range(1 if isinstance(sampler, HMC) else args.repeat):  # the fastest of a few: the machine is shared
            t = time.perf_counter()
            post = svo.estimate(on, likelihood=spec, sampler=sampler, progress=False, warn=False)
            best = min(best, time.perf_counter() - t)
        return best, post

    hmc_name = f"HMC ({hmc.num_chains} × {hmc.num_warmup} + {hmc.num_samples})"
    cases = [  # the first row is the baseline: the first release's default, the paper's model on the 1-D grid,
        # at the first release's interpolation degree (32)
        ("1-D grid, first release's default (`paper()`: paper reward, demo, window, β = 1; degree 32)",
         LikelihoodSpec.paper(degree=32), Grid()),
        ("1-D grid, `paper()` (degree from 16)", LikelihoodSpec.paper(), Grid()),
        ("1-D grid, `paper()` at the optimum", LikelihoodSpec.paper(laplace="optimum"), Grid()),
        ("(α, β) grid, **default** (response reward, optimum, first-action, censored)", LikelihoodSpec(), Grid()),
        ("(α, β) grid, default with the tastes assumed (`nuisance=None`: the desired speed and progress "
         "weight not integrated out)", LikelihoodSpec(nuisance=None), Grid()),
        ("(α, β) grid, default with window scoring", LikelihoodSpec(scoring="window"), Grid()),
        ("(α, β) grid, default at the demonstration", LikelihoodSpec(laplace="demo"), Grid()),
        (f"{hmc_name}, `paper()`", LikelihoodSpec.paper(indefinite="restrict"), hmc),
        (f"{hmc_name}, default (α, β)", LikelihoodSpec(), hmc),
    ]
    for spec in (LikelihoodSpec(), LikelihoodSpec.paper(degree=32)):  # warm-up (compilation, imports)
        for sampler in (Grid(), hmc.replace(num_warmup=5, num_samples=5)):
            svo.estimate(wins[:8], likelihood=spec, sampler=sampler, progress=False, warn=False).summary()
    rows = []
    base = None
    for name, spec, sampler in cases:
        dt, post = run(spec, sampler)
        base = dt if base is None else base
        rows.append((name, dt, post))
        print(f"| {name} | {dt:.2f} | {n / dt:.0f} | {dt / base:.2f} |" if len(rows) > 1 else
              f"| case | wall [s] | windows/s | time / first row |\n|---|---|---|---|\n"
              f"| {name} | {dt:.2f} | {n / dt:.0f} | 1.00 |", flush=True)

    us101 = sorted(US101.glob("*.xml")) if US101.is_dir() else []
    if us101:  # real recordings (NGSIM US-101 as CommonRoad scenarios): noisy lateral speeds, 6 neighbours present
        rec = max((svo.windows(svo.resample(svo.read_commonroad(f), hz=5), stride=1) for f in us101), key=len)
        m = min(n, len(rec))
        rec_wins = rec[np.linspace(0, len(rec) - 1, m).round().astype(np.int64)]
        rec_present = float(rec_wins.neighbour_mask.any(-1).sum(1).double().mean())
        print(f"\nNGSIM US-101 (CommonRoad, {US101.name}): N = {m} windows of the longest scenario "
              f"({rec_wins.neighbours.shape[1]} neighbour slots, {rec_present:.1f} present on average)\n\n"
              f"| case | wall [s] | windows/s | time / first row |\n|---|---|---|---|")
        rbase = None
        for name, spec in (("1-D grid, first release's default (`paper()`, degree 32)", LikelihoodSpec.paper(degree=32)),
                           ("(α, β) grid, **default**", LikelihoodSpec()),
                           ("(α, β) grid, default with the tastes assumed", LikelihoodSpec(nuisance=None))):
            dt, _ = run(spec, Grid(), rec_wins)
            rbase = dt if rbase is None else rbase
            print(f"| {name} | {dt:.2f} | {m / dt:.0f} | {dt / rbase:.2f} |", flush=True)

    t = time.perf_counter()
    default.reward.derivatives(wins)
    pre = time.perf_counter() - t
    post = rows[3][2]
    t = time.perf_counter()
    post.summary()
    summ = time.perf_counter() - t
    post_hmc = rows[7][2]
    t = time.perf_counter()
    post_hmc.summary()
    summ_hmc = time.perf_counter() - t
    t = time.perf_counter()
    p2 = svo.estimate(wins, progress=False, warn=False)
    table = p2.summary()
    buf = io.StringIO()
    table.to_csv(buf, index=False)
    e2e = time.perf_counter() - t
    print(f"\n| per window | ms |\n|---|---|\n"
          f"| reward precompute (`RewardModel.derivatives`, {K} neighbour slots) | {1e3 * pre / n:.3f} |\n"
          f"| `Posterior.summary()`, default grid posterior (4 × 200 draws of α and β) | {1e3 * summ / n:.3f} |\n"
          f"| `Posterior.summary()`, default HMC posterior | {1e3 * summ_hmc / n:.3f} |\n"
          f"| end to end, default likelihood (laplace={default.laplace!r}): windows → estimate → summary → CSV "
          f"| {1e3 * e2e / n:.3f} |")


if __name__ == "__main__":
    main()
