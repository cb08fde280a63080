"""Real recordings as published: the per-file table (vehicles, rows trimmed by reason, merges
found, events with a through-lane partner, yields / merge-behind) on a simulated INTERACTION
location with the published quirks and on the shared NGSIM US-101 CommonRoad scenarios.

    python experiments/recordings_as_published/tables.py --out out/recordings_as_published

The simulated location (:func:`svo_infer.sim.write_merge_location`: tracks that start before
the map, oncoming cars on a one-direction map, tapering ramps, one flipped heading) has its
truth, so every merge is also checked for its roles (merging car, lag car, outcome). The
US-101 scenarios (``../shared/data/commonroad_us101``) have no truth; their table says what the
loader and the detector make of them.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import warnings
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

import svo_infer as svo  # noqa: E402

US101 = (ROOT / ".." / "shared" / "data" / "commonroad_us101").resolve()


def _trimmed(tracks) -> str:
    d = {k: v for k, v in (tracks.attrs.get("dropped") or {}).items() if v}
    return ", ".join(f"{k} {v}" for k, v in sorted(d.items())) or "none"


def _markdown(df: pd.DataFrame) -> str:
    cols = list(df.columns)
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(str(v) for v in r) + " |" for r in df.itertuples(index=False)]
    return "\n".join(lines)


def _partner_in_through_lane(tracks, events) -> int:
    """Events whose lag car, at the crossing, is in a lane the lane table calls through
    (checked here from the tracks and ``attrs["lanes"]``, not from the detector's own columns)."""
    lanes = tracks.attrs.get("lanes")
    if lanes is None or "through" not in pd.DataFrame(lanes):
        return -1
    lanes = pd.DataFrame(lanes)
    n = 0
    for _, e in events[events["lag_id"] > 0].iterrows():
        r = tracks[(tracks["recording"] == e["recording"]) & (tracks["vehicle_id"] == e["lag_id"])
                   & (tracks["frame"] == e["frame_cross"])]
        if not len(r):
            continue
        x, lane = float(r["x"].iloc[0]), int(r["lane_id"].iloc[0])
        lt = lanes[(lanes["lane_id"] == lane) & (lanes["s_start"] <= x) & (lanes["s_end"] >= x)]
        if "recording" in lt:
            lt = lt[lt["recording"].astype(str) == str(e["recording"])]
        n += bool(len(lt)) and bool(lt["through"].astype(bool).all())
    return n


def _row(name, tracks, events):
    through = _partner_in_through_lane(tracks, events)
    recs = tracks["recording"].astype(str)
    return {
        "file": name,
        "vehicles": int(tracks.groupby(["recording", "vehicle_id"]).ngroups),
        "reverse vehicles": int(tracks[recs.str.endswith("_reverse")]
                                .groupby(["recording", "vehicle_id"]).ngroups),
        "flipped headings": len(tracks.attrs.get("flipped_heading") or []),
        "rows trimmed": _trimmed(tracks),
        "merges found": int(len(events)),
        "on-ramp": int((events["kind"] == "on_ramp").sum()),
        "with a partner": int((events["lag_id"] > 0).sum()),
        "partner in a through lane": "no lane table" if through < 0 else int(through),
        "yield / merge_behind": f"{int((events['outcome'] == 'yield').sum())} / "
                                f"{int((events['outcome'] == 'merge_behind').sum())}",
    }


def location_table(folder: Path, n_files: int, seed: int):
    truth = svo.sim.write_merge_location(folder, n_files=n_files, seed=seed)
    maps = sorted((folder / "maps").glob("*.osm"))
    files = sorted(folder.rglob("vehicle_tracks_*.csv"))
    rows, checks = [], []
    for f in files:
        tracks = svo.read_tracks(f, map_osm=maps[0])
        events = svo.find_merges(tracks)
        rows.append(_row(f.name, tracks, events))
        rec = tracks["recording"].iloc[0]
        want = truth[truth["recording"] == rec]
        for _, t in want.iterrows():
            hit = events[(events["recording"] == rec) & (events["merging_id"] == t["merging_id"])]
            ok = len(hit) == 1 and int(hit["lag_id"].iloc[0]) == int(t["lag_id"]) and (
                (hit["outcome"].iloc[0] == "yield") == bool(t["yielded"]))
            checks.append(ok)
    return pd.DataFrame(rows), truth, int(np.sum(checks)), len(checks)


def us101_table():
    rows = []
    for f in sorted(US101.glob("*.xml")):
        tracks = svo.read_tracks(f)
        rows.append(_row(f.name, tracks, svo.find_merges(tracks)))
    return pd.DataFrame(rows)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="out/recordings_as_published")
    p.add_argument("--files", type=int, default=15)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    warnings.simplefilter("ignore")
    with tempfile.TemporaryDirectory() as tmp:
        loc, truth, right, n = location_table(Path(tmp), args.files, args.seed)
    text = ["## Simulated INTERACTION location (published quirks)", "", _markdown(loc), "",
            f"merges of the truth found with the right merging car, lag car and outcome: {right} / {n}", ""]
    if US101.is_dir():
        text += ["## NGSIM US-101 as CommonRoad (../shared/data/commonroad_us101)", "",
                 _markdown(us101_table()), ""]
    (out / "tables.md").write_text("\n".join(text), encoding="utf-8")
    print("\n".join(text))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
