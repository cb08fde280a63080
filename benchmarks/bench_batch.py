"""Benchmark of dataset-scale estimation (``svo_infer.estimate_dataset``, issue "Scale").

1. Windows per second on the bundled HighD sample (24 vehicles, 30 s; 672 windows at stride 5):
   in-process, on a 1-worker and on a 2-worker ``LocalCluster`` (processes, 1 thread each);
   cluster start-up is excluded, the first task's imports on the workers are included.
2. How the cost grows with N (100, 1,000, 10,000 windows built by repeating the sample's
   windows), each N in a fresh subprocess: wall time, time per window, and peak memory
   (``resource.getrusage(RUSAGE_SELF).ru_maxrss``; also the RSS after imports and loading).

Prints markdown tables. ``--quick``: grid method for the scaling part, fewer HMC draws.

    python benchmarks/bench_batch.py [--quick] [--method hmc]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "svo_infer" / "sample_data" / "highd" / "01_tracks.csv"


def _rss_mb():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB


def child(n, windows_file, method, chunk_size, kw):
    import svo_infer as svo
    from svo_infer.infer.samplers import make_sampler

    w = svo.Windows.load(windows_file)
    reps = -(-n // len(w))
    wins = svo.Windows.concat([w] * reps)[:n]
    base = _rss_mb()
    with tempfile.TemporaryDirectory() as out:
        t = time.perf_counter()
        sampler = make_sampler(method, **kw)
        table = svo.estimate_dataset([wins], out, sampler=sampler, chunk_size=chunk_size, progress=False)
        dt = time.perf_counter() - t
    assert len(table) == n
    print(json.dumps({"n": n, "seconds": dt, "rss_base_mb": base, "rss_peak_mb": _rss_mb()}))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true")
    p.add_argument("--method", default="hmc", choices=["hmc", "grid"], help="method for the throughput part")
    p.add_argument("--chunk-size", type=int, default=512)
    p.add_argument("--child", type=int, default=None, help=argparse.SUPPRESS)
    p.add_argument("--windows-file", default=None, help=argparse.SUPPRESS)
    p.add_argument("--child-method", default="grid", help=argparse.SUPPRESS)
    p.add_argument("--kw", default="{}", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child is not None:
        return child(args.child, args.windows_file, args.child_method, args.chunk_size, json.loads(args.kw))

    import torch

    import svo_infer as svo
    from svo_infer.infer.samplers import make_sampler
    from svo_infer.workflows.batch import local_client

    kw = dict(num_warmup=100, num_samples=100, num_chains=4) if args.quick else {}
    wins = svo.windows(svo.resample(svo.read_tracks(SAMPLE), hz=5), stride=5)
    n = len(wins)
    print(f"HighD sample: {n} windows (stride 5), method {args.method} {kw or '(defaults 200/200 × 4 chains)'}, "
          f"chunk size {args.chunk_size // 4} for the throughput part; machine: {os.cpu_count()} cores, "
          f"shared with other jobs (load average {os.getloadavg()[0]:.1f})\n")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        # chunk_size/4 so that there are enough chunks (6 here) to keep two workers busy
        cs = max(args.chunk_size // 4, 1)
        t = time.perf_counter()
        sampler = make_sampler(args.method, **kw)
        svo.estimate_dataset([SAMPLE], Path(tmp) / "inproc", sampler=sampler, chunk_size=cs, progress=False)
        rows.append(("in-process", time.perf_counter() - t))
        for workers in (1, 2):
            client = local_client(workers, threads_per_worker=1)
            try:
                t = time.perf_counter()
                svo.estimate_dataset([SAMPLE], Path(tmp) / f"w{workers}", sampler=sampler, chunk_size=cs,
                                     client=client, progress=False)
                rows.append((f"LocalCluster {workers} worker(s) × 1 thread", time.perf_counter() - t))
            finally:
                cluster = client.cluster
                client.close()
                cluster.close()
        print("| execution | seconds | windows/s | vs 1 worker |\n|---|---:|---:|---:|")
        one = rows[1][1]
        for name, s in rows:
            print(f"| {name} | {s:.1f} | {n / s:.1f} | {one / s:.2f}× |")
        print(f"\n(in-process uses torch's {torch.get_num_threads()} thread(s); planning — reading, "
              f"resampling, windows — is included in every row)\n")

        wf = Path(tmp) / "windows.npz"
        wins.save(wf)
        method = "grid" if args.quick else args.method
        print(f"Scaling in N ({method}, chunk size {args.chunk_size}, in-process, one subprocess per N):\n")
        print("| N | seconds | ms / window | RSS after load [MB] | peak RSS [MB] |\n|---:|---:|---:|---:|---:|")
        for N in (100, 1000, 10000):
            cmd = [sys.executable, __file__, "--child", str(N), "--windows-file", str(wf), "--child-method", method,
                   "--chunk-size", str(args.chunk_size), "--kw", json.dumps(kw if method != "grid" else {})]
            res = subprocess.run(cmd, capture_output=True, text=True)
            if res.returncode != 0:
                print(f"| {N} | FAILED | | | |\n```\n{res.stderr[-1500:]}\n```")
                continue
            r = json.loads(res.stdout.strip().splitlines()[-1])
            print(f"| {N:,} | {r['seconds']:.1f} | {1000 * r['seconds'] / N:.2f} | {r['rss_base_mb']:.0f} | "
                  f"{r['rss_peak_mb']:.0f} |")


if __name__ == "__main__":
    main()
