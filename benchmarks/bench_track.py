"""Sequential tracking of the bundled merge (markdown table on stdout; ``--quick``).

The whole episode of the merge case study: two vehicles, 16 s at 5 Hz, stride 1 (134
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
    window = svo.LikelihoodSpec(reward=reward, actions="longitudinal")
    first = window.replace(scoring="first-action")
    # (label, update rule, sampler (None: the HMM's own grid), likelihood)
    runs = [("forget", "forget", "grid", window),
            ("hmm (ρ learned)", svo.HMM(), None, first),
            ("hmm (ρ, τ learned)", svo.HMM(tau=None), None, first),
            ("forget", "forget", "hmc", window),
            ("exact", "exact", "hmc", window),
            ("moment", "moment", "hmc", window)]
    if args.quick:
        runs = runs[:4]
    svo.track(tracks, [2, 1], update="forget", sampler="grid", likelihood=window, progress=False)  # warm-up
    svo.track(tracks, [2, 1], likelihood=first, progress=False)
    print("| update | sampler | scoring | windows | seconds | windows/s | × forget-grid | max R-hat | divergences |")
    print("|---|---|---|---|---|---|---|---|---|")
    base = None
    for label, update, method, spec in runs:
        times = []
        for _ in range(3 if method in ("grid", None) else 1):  # the fast rows: the best of 3 (less noise)
            t0 = time.perf_counter()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                tab = svo.track(tracks, [2, 1], update=update, sampler=method, likelihood=spec, progress=False).table
            times.append(time.perf_counter() - t0)
        dt = min(times)
        base = dt if base is None else base
        mcmc = method not in ("grid", None)
        rh = f"{tab.r_hat.max():.3f}" if mcmc else "—"
        dv = f"{int(tab.divergences.sum())}" if mcmc else "—"
        what = "exact (grid HMM)" if method is None else method
        print(f"| {label} | {what} | {spec.scoring} | {len(tab)} | {dt:.2f} | {len(tab) / dt:.0f} | "
              f"{dt / base:.2f} | {rh} | {dv} |", flush=True)
    print("\nhmm: filter + smoother on a 192-point α grid with ρ learned by the marginal likelihood (and τ "
          "where stated); × forget-grid: time relative to the first row, the previous default, in this run; "
          "grid and hmm rows: the best of 3 runs.")
    print("\nDefaults: HMC 4 chains × (200 warm-up + 200 draws), 10 leapfrog steps, all windows in one "
          "batched run (forget/exact); moment: one batched run per step (67 steps), later steps start "
          "from the previous mean and step size with 50 warm-up iterations. Pyro NUTS runs one window "
          "after another (per-window cost in bench_posterior.py): minutes for this episode.", flush=True)


if __name__ == "__main__":
    main()
