"""Neighbour ids from lanes and longitudinal positions (for formats that lack them)."""

from __future__ import annotations

import numpy as np
import pandas as pd

from svo_infer.data.schema import NEIGHBOUR_COLUMNS

__all__ = ["assign_neighbours"]


def _asof(left, right, left_on, right_on, direction):
    """merge_asof on float keys grouped by (recording, frame, lane); returns ids aligned to
    ``left``'s original order (0 where none)."""
    lo = left[["recording", "frame", "lane", left_on]].copy()
    lo["_pos"] = np.arange(len(lo))
    lo = lo.sort_values(left_on, kind="stable")
    ro = right[["recording", "frame", "lane", right_on, "vehicle_id"]].sort_values(
        right_on, kind="stable"
    )
    m = pd.merge_asof(
        lo,
        ro.rename(columns={right_on: left_on}),
        on=left_on,
        by=["recording", "frame", "lane"],
        direction=direction,
        allow_exact_matches=True,
    )
    out = np.zeros(len(left), dtype=np.int64)
    ids = m["vehicle_id"].to_numpy(dtype=np.float64, na_value=np.nan)
    ok = np.isfinite(ids)
    out[m["_pos"].to_numpy()[ok]] = ids[ok].astype(np.int64)
    return out


def assign_neighbours(
    tracks: pd.DataFrame, lane_width: float = 3.7, only_missing: bool = True, lanes=None
) -> pd.DataFrame:
    """Fill the neighbour-id columns from ``lane_id`` and ``x`` at each frame.

    Lanes follow the NGSIM convention: lane 1 is the leftmost, so the left lane of lane ``k``
    is ``k - 1`` and the right lane ``k + 1``. Rows with ``lane_id <= 0`` (unknown) get a lane
    from their lateral position, ``1 + floor(-y / lane_width)``, used only here.

    In the same or an adjacent lane at the same frame:

    * preceding: the vehicle whose rear (``x - length/2``) is the nearest at or ahead of this
      vehicle's front (``x + length/2``);
    * following: the vehicle whose front is the nearest at or behind this vehicle's rear;
    * alongside (adjacent lanes only): the vehicle nearest by centre, when the two overlap
      longitudinally (``|dx| < (length_a + length_b) / 2``).

    With ``only_missing`` (default) a column is computed only where it is entirely 0 within a
    recording (the format did not provide it); otherwise every column is recomputed.

    ``lanes`` (optional): a lane table from a map (columns ``lane_id, s_start, s_end,
    d_centre, width`` [m] along ``x``, optionally ``recording``; e.g. ``tracks.attrs["lanes"]``
    of the INTERACTION and CommonRoad loaders). Then the left and right lanes of a row are
    the lanes present at its ``x`` next to its own lane's centre (so lanes that end or merge,
    and unequal widths, are handled) and unknown lanes are the nearest lane present
    (:func:`svo_infer.data.lanes.lane_adjacency`). Without it (default) the rule above.
    Vectorised with :func:`pandas.merge_asof` (no loop over rows). Returns a copy.
    """
    df = tracks.copy()
    lane = df["lane_id"].to_numpy(dtype=np.int64).copy()
    unknown = lane <= 0
    if lanes is not None:
        from svo_infer.data.lanes import lane_adjacency

        lanes = lanes if isinstance(lanes, pd.DataFrame) else pd.DataFrame(lanes)
        lane, left_lane, right_lane = lane_adjacency(df, lane, lanes, lane_width)
    elif unknown.any():
        lane[unknown] = 1 + np.floor(-df["y"].to_numpy()[unknown] / lane_width).astype(np.int64)
    if lanes is None:
        left_lane, right_lane = lane - 1, lane + 1
    adjacent = {0: lane, -1: left_lane, 1: right_lane}
    base = pd.DataFrame(
        {
            "recording": df["recording"].astype(str).to_numpy(),
            "frame": df["frame"].to_numpy(dtype=np.int64),
            "lane": lane,
            "vehicle_id": df["vehicle_id"].to_numpy(dtype=np.int64),
            "x": df["x"].to_numpy(dtype=np.float64),
        }
    )
    half = 0.5 * df["length"].to_numpy(dtype=np.float64)
    base["front"] = base["x"] + half
    base["rear"] = base["x"] - half
    base["half"] = half

    computed = {}
    for prefix, offset in (("", 0), ("left_", -1), ("right_", 1)):
        q = base.copy()
        q["lane"] = adjacent[offset]
        computed[f"{prefix}preceding_id"] = _asof(q, base, "front", "rear", "forward")
        computed[f"{prefix}following_id"] = _asof(q, base, "rear", "front", "backward")
        if offset:
            near = _asof(q, base, "x", "x", "nearest")
            # overlap check with the matched vehicle
            key = pd.DataFrame(
                {"recording": base["recording"], "frame": base["frame"], "vehicle_id": near}
            )
            other = base[["recording", "frame", "vehicle_id", "x", "half"]]
            mm = key.merge(other, on=["recording", "frame", "vehicle_id"], how="left")
            dx = np.abs(mm["x"].to_numpy() - base["x"].to_numpy())
            overlap = dx < (mm["half"].to_numpy() + half)
            alongside = np.where((near > 0) & overlap, near, 0)
            computed[f"{prefix}alongside_id"] = alongside
            # an overlapping vehicle is alongside, not preceding/following
            for k in (f"{prefix}preceding_id", f"{prefix}following_id"):
                computed[k] = np.where(computed[k] == alongside, 0, computed[k])

    rec = base["recording"]
    for col in NEIGHBOUR_COLUMNS:
        new = computed[col]
        if col not in df.columns:
            df[col] = new
            continue
        if only_missing:
            cur = df[col].to_numpy(dtype=np.int64)
            empty = ~pd.Series(cur != 0).groupby(rec.to_numpy()).transform("any").to_numpy(bool)
            df[col] = np.where(empty, new, cur)
        else:
            df[col] = new
        df[col] = df[col].astype(np.int64)
    return df
