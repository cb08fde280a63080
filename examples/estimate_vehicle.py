"""Estimate one vehicle's SVO over its track, window by window.

Follows Section III-B of the SocialTraj paper (Bayesian IRL with a Laplace-approximated
partition function and HMC): each 3 s window of the vehicle gives a posterior of its SVO
angle α (and of its rationality β), from all the window's actions (``scoring="window"``; the
default model scores one action per window, for tracks — see track_merge.py); the script prints
the summary table and saves it, the InferenceData and an ArviZ trace plot.

    python examples/estimate_vehicle.py --vehicle 1 --sampler hmc --out out/estimate
"""

from __future__ import annotations

import argparse
from pathlib import Path

import svo_infer as svo
from svo_infer.analysis.plots import plot_posterior
from svo_infer.infer.samplers import SAMPLERS, make_sampler

SAMPLE = svo.sample_data_path("merge/ngsim_merge.txt")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--path", default=SAMPLE, help="NGSIM/HighD/.mat file (default: bundled merge)")
    p.add_argument("--vehicle", type=int, default=1)
    p.add_argument("--sampler", "--method", dest="sampler", choices=list(SAMPLERS), default="grid",
                   help="grid: exact quadrature (default); hmc, paper-hmc, nuts: MCMC")
    p.add_argument("--stride", type=int, default=5)
    p.add_argument("--num-warmup", type=int, default=200)
    p.add_argument("--num-samples", type=int, default=200)
    p.add_argument("--num-chains", type=int, default=4)
    p.add_argument("--max-windows", type=int, default=None)
    p.add_argument("--scoring", choices=["window", "first-action"], default="window",
                   help="window: a window's posterior from all its actions (default here); first-action: "
                        "the default model's scoring (one action per window, to pool along a track)")
    p.add_argument("--out", default="out/estimate")
    args = p.parse_args(argv)

    tracks = svo.resample(svo.read_tracks(args.path), hz=5)
    wins = svo.windows(tracks, vehicle_id=args.vehicle, stride=args.stride)
    if args.max_windows:
        wins = wins[: args.max_windows]
    sampler = make_sampler(args.sampler, num_warmup=args.num_warmup, num_samples=args.num_samples,
                           num_chains=args.num_chains)
    spec = svo.LikelihoodSpec(scoring=args.scoring)  # the default model otherwise
    post = svo.estimate(wins, likelihood=spec, sampler=sampler, seed=0)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    table = post.summary()
    table.to_csv(out / "summary.csv", index=False)
    post.to_netcdf(out / "posterior.nc")
    plot_posterior(post.idata, path=out / "trace.png")
    print(
        table[["vehicle_id", "end_frame", "mean", "sd", "hdi_low", "hdi_high", "beta_mean", "r_hat"]].to_string(
            index=False
        )
    )
    print(f"wrote {out}/summary.csv, posterior.nc, trace.png")
    return table


if __name__ == "__main__":
    main()
