"""The serial-dependence check on recordings: how dependent real tracks' first-action residuals are,
and what tempering by it does to the bands.

For each file: every vehicle with at least 26 frames at 5 Hz (one window and 10 lag pairs),
``svo.track(..., update=UPDATE)`` with the default model, once with ``serial="check"`` and once with
``serial="adjust"``; prints one markdown row: tracks checked, flagged (p < 0.01), the median lag-1
autocorrelation r with its 10 %/90 % quantiles, the median tempering power λ = (1 − r)/(1 + r), and
the median sd of each vehicle's last row (the posterior given its whole track), checked → adjusted.

    python experiments/tastes_not_svo/serial_recordings.py FILE [FILE ...] [--update exact|hmm]

Files: anything ``svo.read_tracks`` reads (NGSIM, HighD, INTERACTION, CommonRoad ``.xml``).
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
import svo_infer as svo  # noqa: E402


def row(path: str, update: str) -> str:
    tracks = svo.resample(svo.read_tracks(path), hz=5)
    counts = tracks.groupby("vehicle_id").size()
    ids = [int(v) for v in counts.index if counts[v] >= 15 + 11]
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        chk = svo.track(tracks, ids, update=update, progress=False).table
        sec = time.perf_counter() - t0
        adj = svo.track(tracks, ids, update=update, progress=False, serial="adjust").table
    per = chk.drop_duplicates(["recording", "vehicle_id"])
    ok = per["serial_r1"].notna()
    r = per["serial_r1"][ok]
    lam = adj.drop_duplicates(["recording", "vehicle_id"])["serial_temper"]
    sd_c = chk.groupby("vehicle_id")["sd"].last().median()
    sd_a = adj.groupby("vehicle_id")["sd"].last().median()
    return (f"| {Path(path).name} | {update} | {int(ok.sum())} of {len(per)} | {int(per['misfit_serial'][ok].sum())} | "
            f"{r.median():.2f} [{r.quantile(0.1):.2f}, {r.quantile(0.9):.2f}] | {lam.median():.2f} | "
            f"{sd_c:.3f} → {sd_a:.3f} | {sec:.0f} s |")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("files", nargs="+")
    p.add_argument("--update", default="exact", choices=("exact", "hmm"))
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    print("| file | update | tracks checked | flagged | r median [10 %, 90 %] | λ median | final sd: check → adjust "
          "| checked pass |\n|---|---|---|---|---|---|---|---|")
    for f in a.files:
        print(row(f, a.update), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
