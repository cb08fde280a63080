"""Sequential tracking of the bundled merge (markdown table on stdout; ``--quick``).

The whole episode of the issue's case study: two vehicles, 16 s at 5 Hz, stride 1 (134
windows), ``svo_infer.track`` with each update rule and sampler, the sample's reward, the
longitudinal actions scored. Wall time includes building the Laplace likelihood; one untimed
warm-up call first (imports, first-call allocations).
"""

from __future__ import annotations

import argparse
import time
import warnings

import torch

import svo_infer as svo

SAMPLE = svo.sample_data_path("merge/ngsim_merge.txt")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true")
    args = p.parse_args(argv)
    torch.set_num_threads(2)
    tracks = svo.resample(svo.read_tracks(SAMPLE), hz=5)
    reward = svo.RewardModel.load(svo.sample_data_path("merge/reward.json"))
    runs = [("forget", "grid"), ("forget", "hmc"), ("exact", "hmc"), ("moment", "hmc")]
    if args.quick:
        runs = runs[:2]
    kw = dict(likelihood=svo.LikelihoodSpec(reward=reward, actions="longitudinal"), progress=False)
    svo.track(tracks, [2, 1], sampler="grid", **kw)  # warm-up
    print("| update | sampler | windows | seconds | windows/s | max R-hat | divergences |")
    print("|---|---|---|---|---|---|---|")
    for update, method in runs:
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            tab = svo.track(tracks, [2, 1], update=update, sampler=method, **kw).table
        dt = time.perf_counter() - t0
        rh = "—" if method == "grid" else f"{tab.r_hat.max():.3f}"
        dv = "—" if method == "grid" else f"{int(tab.divergences.sum())}"
        print(f"| {update} | {method} | {len(tab)} | {dt:.2f} | {len(tab) / dt:.0f} | {rh} | {dv} |", flush=True)
    print("\nDefaults: HMC 4 chains × (200 warm-up + 200 draws), 10 leapfrog steps, all windows in one "
          "batched run (forget/exact); moment: one batched run per step (67 steps), later steps start "
          "from the previous mean and step size with 50 warm-up iterations. Pyro NUTS runs one window "
          "after another (per-window cost in bench_posterior.py): minutes for this episode.", flush=True)


if __name__ == "__main__":
    main()
