"""The simulator's merge on a curved road, written in the INTERACTION and CommonRoad layouts
(test helper for tests/data/test_interaction.py, tests/data/test_commonroad.py, tests/data/test_roadframe.py)."""

from __future__ import annotations

import functools
from pathlib import Path

from svo_infer.sim.curved import curved_merge

SCENARIO = "DR_SIM_CurvedMerge"
ONCOMING = 7  # the vehicle driving the other way (curved_merge(oncoming=True))


@functools.lru_cache(maxsize=2)
def scenario(oncoming: bool = True) -> dict:
    """curved_merge(seed=0, oncoming=...) computed once per session (the dict is shared: do
    not modify it)."""
    return curved_merge(seed=0, oncoming=oncoming)


def interaction_files(root: Path, oncoming: bool = True, number: str = "000"):
    """Write ``<root>/recorded_trackfiles/<SCENARIO>/vehicle_tracks_<number>.csv`` and
    ``<root>/maps/<SCENARIO>.osm`` (the dataset's own layout); returns (csv, osm)."""
    from svo_infer.data import write_interaction

    sc = scenario(oncoming)
    csv = Path(root) / "recorded_trackfiles" / SCENARIO / f"vehicle_tracks_{number}.csv"
    osm = Path(root) / "maps" / f"{SCENARIO}.osm"
    return write_interaction(sc["world"], csv, osm, sc["lanelets"])


def recording(number: str = "000") -> str:
    return f"{SCENARIO}_{number}"
