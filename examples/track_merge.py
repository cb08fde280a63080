"""Track the SVO of the merge's two vehicles, window by window (SocialTraj, Section IV-C).

The paper's case study (NGSIM I-80, ego 46 merging in front of target 45) reports the ego's
SVO near 0 rising toward π/4 and then 3π/4, and the target's rising toward 3π/4 while it
yields, then falling toward π/8. This script runs :func:`svo_infer.track` on the bundled
simulated merge (known SVO, drawn dashed) or on a file given with ``--path``, writes the table,
the case-study figure (road snapshot, SVO with credible bands, speeds) and, for the default
``--update hmm`` (α(t) as a hidden Markov chain, switch rate learned), the density heat map
over (time, α) with the filtered and smoothed modes.

    python examples/track_merge.py --out out/merge
"""

from __future__ import annotations

import argparse
from pathlib import Path

import pandas as pd

import svo_infer as svo
from svo_infer.analysis.plots import plot_case_study
from svo_infer.infer.samplers import SAMPLERS, make_sampler
from svo_infer.temporal.sequential import UPDATES

SAMPLE = svo.sample_data_path("merge/ngsim_merge.txt")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--path", default=SAMPLE)
    p.add_argument("--vehicles", default="2,1", help="ego,target ids (real I-80: 46,45)")
    p.add_argument("--update", choices=list(UPDATES), default="hmm")
    p.add_argument("--sampler", "--method", dest="sampler", choices=list(SAMPLERS), default="grid",
                   help="grid: exact quadrature (default); hmc, paper-hmc, nuts: MCMC")
    p.add_argument("--stride", type=int, default=1)
    p.add_argument("--num-warmup", type=int, default=200)
    p.add_argument("--num-samples", type=int, default=200)
    p.add_argument(
        "--actions",
        choices=["both", "longitudinal"],
        default="longitudinal",
        help="longitudinal (default): the simulator scripts lateral motion; use both on real data",
    )
    p.add_argument(
        "--reward",
        default=None,
        help="reward JSON (default: reward.json beside --path if there, else default weights)",
    )
    p.add_argument("--out", default="out/merge")
    args = p.parse_args(argv)
    reward_path = Path(args.reward) if args.reward else Path(args.path).with_name("reward.json")
    reward = svo.RewardModel.load(reward_path) if reward_path.exists() else None
    print(f"reward: {reward_path if reward is not None else 'default weights'}")

    ids = [int(v) for v in args.vehicles.split(",")]
    tracks = svo.resample(svo.read_tracks(args.path), hz=5)
    # the HMM is exact on its own α grid; the other rules draw each window's posterior with a sampler
    sampler = (None if args.update == "hmm" else
               make_sampler(args.sampler, num_warmup=args.num_warmup, num_samples=args.num_samples))
    # the HMM's emissions are each step's new (first) action; the other rules score whole windows
    scoring = "first-action" if args.update == "hmm" else "window"
    likelihood = svo.LikelihoodSpec(reward=reward, actions=args.actions, scoring=scoring)
    result = svo.track(tracks, ids, stride=args.stride, update=args.update, likelihood=likelihood,
                       sampler=sampler, progress=False)
    table = result.table
    truth_path = Path(args.path).with_name("truth.csv")
    truth = pd.read_csv(truth_path) if truth_path.exists() else None
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    table.to_csv(out / "svo_track.csv", index=False)
    plot_case_study(table, tracks, ids, truth=truth, path=out / "svo_track.png")
    figures = [out / "svo_track.png"]
    if result.marginals is not None:
        from svo_infer.analysis.plots import plot_svo_heatmap

        plot_svo_heatmap(result, out / "svo_heatmap.png", vehicles=ids, truth=truth)
        figures.append(out / "svo_heatmap.png")
        print(f"hmm: switch probability ρ = {table.attrs['rho']:.3g} per step (learned), "
              f"log marginal likelihood {table.attrs['loglik_total']:.1f} nats")
    print(table.groupby("vehicle_id")[["mean", "sd"]].describe().round(2).to_string())
    print(f"wrote {out / 'svo_track.csv'} and {', '.join(map(str, figures))}")
    return table


if __name__ == "__main__":
    main()
