"""Regenerate the bundled sample data (deterministic, seeded): ``make sample``.

* ``svo_infer/sample_data/merge/``: the merge case study (:func:`svo_infer.sim.merge`, seed 0):
  ``ngsim_merge.txt`` and ``ngsim_merge.csv`` (NGSIM raw and csv-export formats, 10 Hz, feet)
  ``truth.csv`` and ``reward.json`` (the drivers' reward: default weights × 5; pass it to the
  estimator). 16 s. Vehicle 1 is the target (yields with α = 3π/4, then α = π/8 from t = 6 s),
  vehicle 2 the ego (merges in front of it; α = 0, then π/4 from t = 4 s).
* ``svo_infer/sample_data/highd/``: a 30 s, 24-vehicle, 3-lane highway recording
  (:func:`svo_infer.sim.highway`, seed 0; 10 MaxEnt drivers, two per α in
  {−π/4, 0, π/4, π/2, 3π/4}) as HighD recording 01 (25 Hz), ``truth.csv`` and ``reward.json``
  (the default weights).

The HighD tracks file is rewritten with 3 decimals (HighD's own files have 2) to keep the
repository small; positions are then exact to 0.5 mm.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from svo_infer.sim import highway, merge, min_gap, write_scenario  # noqa: E402

OUT = ROOT / "svo_infer" / "sample_data"


def main() -> None:
    tracks, truth = merge(seed=0)
    paths = write_scenario(
        tracks, truth, OUT / "merge", formats=("ngsim-txt", "ngsim-csv"), name="ngsim_merge"
    )
    gap = min_gap(tracks)
    print(
        f"merge: {tracks['vehicle_id'].nunique()} vehicles, {len(tracks)} rows, "
        f"min gap {gap[0]:.2f} m (frame {gap[1]}, vehicles {gap[2]}/{gap[3]}), "
        f"safety interventions {tracks.attrs['safety_interventions']}"
    )
    tracks, truth = highway(n_lanes=3, length_s=30.0, n_vehicles=24, n_controlled=10, seed=0)
    paths.update(write_scenario(tracks, truth, OUT / "highd", formats=("highd",)))
    p = paths["highd"]
    pd.read_csv(p).to_csv(p, index=False, float_format="%.3f")
    gap = min_gap(tracks)
    print(
        f"highway: {tracks['vehicle_id'].nunique()} vehicles, {len(tracks)} rows, "
        f"min gap {gap[0]:.2f} m, safety interventions {tracks.attrs['safety_interventions']}"
    )
    for f in sorted(OUT.rglob("*.*")):
        print(f"  {f.relative_to(ROOT)}  {f.stat().st_size / 1024:.0f} KiB")


if __name__ == "__main__":
    main()
