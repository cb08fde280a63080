"""SVO of every vehicle of a whole recording: chunked, resumable, optionally on Dask.

Plans every 3 s window of every vehicle in the given files (default: the bundled HighD
sample, 24 vehicles over 30 s), estimates them chunk by chunk (one batched model per chunk),
writes per-chunk Parquet + NetCDF atomically with a manifest (rerun the same command after an
interruption: finished chunks are kept), and prints the share of windows per SVO class.

    python examples/batch_recording.py --sampler grid --out out/batch
    python examples/batch_recording.py --workers 2 --out out/batch2     # a 2-process LocalCluster
"""

from __future__ import annotations

import argparse
from pathlib import Path

import svo_infer as svo
from svo_infer.infer.posterior import SVO_CLASSES, class_shares
from svo_infer.infer.samplers import SAMPLERS, make_sampler
from svo_infer.workflows.batch import local_client

SAMPLE = svo.sample_data_path("highd/01_tracks.csv")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "paths", nargs="*", default=[SAMPLE], help="track files (default: bundled HighD)"
    )
    p.add_argument("--sampler", "--method", dest="sampler", choices=list(SAMPLERS), default="grid",
                   help="grid: exact quadrature (default); hmc, paper-hmc, nuts: MCMC")
    p.add_argument("--stride", type=int, default=5, help="frames between window starts (5 Hz)")
    p.add_argument("--chunk-size", type=int, default=256)
    p.add_argument("--num-warmup", type=int, default=200)
    p.add_argument("--num-samples", type=int, default=200)
    p.add_argument("--num-chains", type=int, default=4)
    p.add_argument(
        "--workers", type=int, default=0, help="LocalCluster worker processes (0: in-process)"
    )
    p.add_argument("--out", default="out/batch")
    args = p.parse_args(argv)

    client = local_client(args.workers) if args.workers else None
    try:
        sampler = make_sampler(args.sampler, num_warmup=args.num_warmup, num_samples=args.num_samples,
                               num_chains=args.num_chains)
        table = svo.estimate_dataset(args.paths, args.out, stride=args.stride, chunk_size=args.chunk_size,
                                     sampler=sampler, client=client)
    finally:
        if client is not None:
            cluster = client.cluster
            client.close()
            cluster.close()
    print(
        f"{len(table)} windows of {table.groupby(['source', 'recording', 'vehicle_id']).ngroups} vehicles "
        f"→ {Path(args.out) / 'summary.parquet'} ({table.attrs['reused']} chunk(s) reused)"
    )
    shares = class_shares(table["mean"])
    for name, lo, hi in SVO_CLASSES:
        print(f"  {name:<16} [{lo:+.3f}, {hi:+.3f}) rad  {100 * shares[name]:5.1f}%")
    per_vehicle = table.groupby("vehicle_id")["mean"].agg(["count", "mean", "min", "max"])
    print(per_vehicle.head(10).to_string(float_format=lambda v: f"{v:.2f}"))
    return table


if __name__ == "__main__":
    main()
