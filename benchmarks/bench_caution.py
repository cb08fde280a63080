"""Caution is not prosociality (a test against truth): individualistic drivers (α = 0)
behind a scripted leader, read by the default model and by the paper's (``paper()``, with the
paper's own reward).

8 MaxEnt drivers with the response reward and the simulator's safety layer (receding horizon,
``svo_infer.sim.queue``), each behind a slower IDM leader (``slow``) or a leader that brakes and
accelerates every 2 s (``stop-and-go``), 24 s per driver; longitudinal actions; each driver's
posterior from all its windows (``track_windows(update="exact")``, stride 1). Prints, per case
and likelihood, how many pooled 90 % intervals hold 0 and exclude π/4, and the pooled means.

    python benchmarks/bench_caution.py [--quick]
"""

from __future__ import annotations

import argparse
import math
import time
import warnings


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="4 drivers × 16 s")
    args = p.parse_args(argv)

    import torch

    import svo_infer as svo
    from svo_infer.sim import queue

    torch.set_num_threads(1)
    warnings.simplefilter("ignore")
    n, duration = (4, 16.0) if args.quick else (8, 24.0)
    specs = {"default model": svo.LikelihoodSpec(actions="longitudinal"),
             "`paper()` (its own reward)": svo.LikelihoodSpec.paper(actions="longitudinal")}
    print(f"{n} α = 0 drivers × {duration:g} s per case, response reward, safety layer on; one torch thread\n")
    print("| leader | likelihood | 90 % holds 0 | excludes π/4 | pooled means [rad] | wall [s] |\n|---|---|---|---|---|---|")
    for leader in ("slow", "stop-and-go"):
        tracks, truth = queue(n, seed=0, leader=leader, duration=duration, reward=svo.RewardModel.response())
        ids = sorted(truth["vehicle_id"].unique())
        wins = svo.windows(tracks, vehicle_id=ids, stride=1, desired_speed=30.0)
        for name, spec in specs.items():
            t = time.perf_counter()
            res = svo.track_windows(wins, update="exact", likelihood=spec, progress=False)
            last = res.table.groupby("vehicle_id").tail(1)
            hold = int(((last.hdi_low <= 0) & (0 <= last.hdi_high)).sum())
            excl = int((last.hdi_high < math.pi / 4).sum())
            means = ", ".join(f"{m:.2f}" for m in last["mean"])
            print(f"| {leader} | {name} | {hold}/{len(last)} | {excl}/{len(last)} | {means} | "
                  f"{time.perf_counter() - t:.1f} |", flush=True)


if __name__ == "__main__":
    main()
