"""A simulated INTERACTION merge location with the quirks of the published recordings.

:func:`write_merge_location` writes ``n_files`` recordings of one location in the dataset's
layout (``<folder>/recorded_trackfiles/<location>/vehicle_tracks_NNN.csv`` and
``<folder>/maps/<location>.osm``, by :func:`~svo_infer.data.write_interaction` and
:func:`~svo_infer.data.write_lanelet_osm`). Each file is :func:`~svo_infer.sim.merge_pairs`
(``pairs_per_file`` merges, seed ``seed + file``) on a gently curved road
(:func:`~svo_infer.sim.curved.curved_reference`, radius ``radius``), with:

* tapering on-ramps: the last ``taper_m`` metres of each ramp (lane 3) shift into the main
  lane, by ``taper_shift`` lane widths at the ramp's end (a smootherstep in arc length), so the ramp lanelet and lane 2
  overlap there (the lanelets converge). Positions are laid onto that geometry by a
  monotone lateral map that keeps the lane-2 centre, moves the ramp by the shift and
  carries the boundary between the lanes (sim ``y = -2w``) onto the ramp lanelet's left
  bound, so a merging car leaves the ramp lanelet exactly when it leaves lane 3 in the
  simulator (the simulator's ``lane_id`` is the truth, row by row);
* tracks that begin before the map: the map starts ``lead_m`` metres after the first
  positions of the road's first vehicles (pair 0's follower), and ``entering`` cars per file
  enter lane 1 ``lead_m`` metres before the map (at 14 m/s, one every 3 s);
* tracks that leave the map: the map ends ``exit_m`` metres before the farthest lane-2
  position, so the last rows of the fastest cars lie beyond the mapped road;
* oncoming cars on a one-direction map: in files ``oncoming_files``, ``oncoming`` cars drive
  the unmapped carriageway to the left (6 m left of the road's left edge, 13 m/s against
  the road);
* one car with its heading flipped by 180 deg in every row (``psi_rad + pi``) while it
  drives forward: the leader of pair 0 in file ``flipped_file``.

Deterministic by ``seed``; about one second per file.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from svo_infer.data.lanes import write_lanelet_osm
from svo_infer.data.loaders.interaction import write_interaction
from svo_infer.sim.core import LANE_WIDTH
from svo_infer.sim.curved import curved_reference, road_lanelets, to_world
from svo_infer.sim.merges import merge_pairs

__all__ = ["write_merge_location", "LOCATION"]

LOCATION = "DR_SIM_Merging"
_W = LANE_WIDTH
_ENTER_ID, _ONCOMING_ID = 900, 800  # ids of the added lane-1 and oncoming cars (+ k)


def _shift(x, ramp_end, taper_m, taper_shift):
    """Lateral shift [m] of the ramp at simulator ``x`` (0 before the taper)."""
    u = np.clip((x - (ramp_end - taper_m)) / taper_m, 0.0, 1.0)
    return taper_shift * _W * u**3 * (10.0 + u * (6.0 * u - 15.0))  # smootherstep: C2


def _lay_onto_taper(y, sigma):
    """The lateral map: ``y`` [m] (simulator) -> road offset, given the ramp's shift ``sigma``.

    ``y <= -2w``: ``y + sigma``; ``-2w .. -1.5w``: linear onto ``-2w + sigma .. -1.5w``;
    above: unchanged (``sigma < w / 2``)."""
    lo, mid = -2.0 * _W, -1.5 * _W
    inner = mid + (y - mid) * (mid - (lo + sigma)) / (mid - lo)
    return np.where(y <= lo, y + sigma, np.where(y < mid, inner, y))


def _constant_cars(rec, ids, x0, y, vx, t0, t_end, hz):
    """Cars at constant speed ``vx`` [m/s] on ``y`` [m], from ``x0`` at ``t0`` [s] to ``t_end``."""
    rows = []
    for vid, a, b in zip(ids, x0, t0, strict=True):
        fr = np.arange(int(round(b * hz)), int(round(t_end * hz)) + 1)
        t = fr / hz
        rows.append(
            pd.DataFrame(
                {
                    "recording": rec,
                    "vehicle_id": int(vid),
                    "frame": fr,
                    "t": t,
                    "x": a + vx * (t - b),
                    "y": y,
                    "vx": vx,
                    "vy": 0.0,
                    "length": 4.6,
                    "width": 1.8,
                    "lane_id": int(1 + np.floor(-y / _W)) if y < 0 else 0,
                }
            )
        )
    return pd.concat(rows, ignore_index=True) if rows else pd.DataFrame()


def write_merge_location(
    folder,
    n_files: int = 15,
    seed: int = 0,
    *,
    pairs_per_file: int = 2,
    location: str = LOCATION,
    duration: float = 22.0,
    radius: float = 2000.0,
    taper_m: float = 60.0,
    taper_shift: float = 0.4,
    lead_m: float = 5.6,
    exit_m: float = 25.0,
    entering: int = 4,
    oncoming: int = 2,
    oncoming_files=(1, 4, 8, 12),
    flipped_file: int = 2,
) -> pd.DataFrame:
    """Write a simulated merge location (module docstring); returns the truth.

    Parameters
    ----------
    folder : root of the layout (``recorded_trackfiles/<location>/``, ``maps/``).
    n_files : recordings ``vehicle_tracks_000.csv ...``.
    seed : file ``i`` simulates :func:`~svo_infer.sim.merge_pairs` with seed ``seed + i``.
    pairs_per_file : merges per file (pair ``k``'s ramp ends ``200 + 250 k`` metres after its
        lag driver's start, the same in every file).
    duration : [s] per file. radius : [m] of the road's arc.
    taper_m, taper_shift : [m] length of each ramp's taper; its shift at the ramp's end
        [lane widths, < 0.5].
    lead_m, exit_m : [m] the first tracks begin ``lead_m`` before the map; the map ends
        ``exit_m`` before the farthest lane-2 position.
    entering, oncoming : cars per file entering lane 1 before the map; oncoming cars per file
        of ``oncoming_files``. flipped_file : the file with a flipped heading (None: none).

    Returns
    -------
    truth : DataFrame, one row per merge: ``recording, pair, merging_id, lag_id, leader_id,
        follower_id, alpha`` [rad], ``t_decide, t_cross`` [s] (the simulator's, on its 0.2 s
        steps; NaN: M did not merge), ``frame_cross`` (the first 10 Hz frame with M's centre
        out of lane 3: there M leaves the ramp lanelet),
        ``merged``, ``ahead_id, behind_id`` (M's lane-2 neighbours at ``t_cross``; 0 none),
        ``yielded`` (the lag driver let M in ahead of it), ``ramp_end_s, taper_start_s``
        [m] (arc length in the loader's frame). ``attrs``: ``tracks_dir``, ``map``,
        ``recordings``, ``oncoming`` and ``flipped_heading`` (lists of ``[recording, id]``),
        ``entering`` (ids), ``s0`` (loader ``x`` = simulator ``x + s0``; the map starts at 0),
        ``map_end_s``, ``sim`` (recording -> the simulator's table, straight frame, the added
        cars included, lateral positions laid onto the taper, ``lane_true``: the lane of the
        simulator's own lateral position, 0 off the mapped carriageway).
    """
    if not 0.0 <= taper_shift < 0.5:
        raise ValueError(f"write_merge_location: taper_shift must be in [0, 0.5), got {taper_shift}")
    folder = Path(folder)
    tdir = folder / "recorded_trackfiles" / location
    osm = folder / "maps" / f"{location}.osm"
    hz = 10.0
    sims, merges = [], []
    for i in range(n_files):
        rec = f"{location}_{i:03d}"
        tr, _, pairs = merge_pairs(pairs_per_file, seed + i, duration=duration, recording=rec)
        pairs = pairs.assign(recording=rec)
        sims.append((rec, tr, pairs))
        merges.append(pairs)
    x_first = min(float(tr["x"].min()) for _, tr, _ in sims)
    x_map0 = x_first + lead_m
    x_lane2 = max(float(tr.loc[tr["lane_id"] == 2, "x"].max()) for _, tr, _ in sims)
    x_map1 = x_lane2 - exit_m
    s0 = 50.0 - x_map0  # the map starts at arc length 50 of the road's reference
    ramp_ends = merges[0]["ramp_end"].to_numpy(np.float64)
    total = x_map1 + s0 + 20.0
    ref = curved_reference(total + 100.0, radius=radius, straight=60.0, transition=60.0)
    # lanelets: lanes 1 and 2 from the map's start to its end; ramp k from 40 m behind its lag
    # driver (pair 0: the map's start) to its end, its last taper_m metres shifted (the taper)
    a_map, b_map = x_map0 + s0, x_map1 + s0
    lanes = [(1, a_map, b_map), (2, a_map, b_map)]
    tapers = []
    for k, end in enumerate(ramp_ends):
        start = a_map if k == 0 else max(a_map, s0 + 250.0 * k - 40.0)
        tapers.append((s0 + end - taper_m, s0 + end))
        lanes += [(3, start, tapers[-1][0]), (3, *tapers[-1])]
    lanelets = road_lanelets(ref, lanes)
    for ll in lanelets:
        if ll.attributes.get("lane") != "3":
            continue
        ss, _ = ref.to_frenet(ll.left)
        k = [j for j, (a, b) in enumerate(tapers) if a - 1e-6 <= ss[0] and ss[-1] <= b + 1e-6]
        if k:  # the taper: both bounds shifted toward lane 2 (nodes at the same arc lengths)
            sig = _shift(ss - s0, ramp_ends[k[0]], taper_m, taper_shift)
            ll.left = np.stack(ref.to_cartesian(ss, -2.0 * _W + sig), 1)
            ll.right = np.stack(ref.to_cartesian(ss, -3.0 * _W + sig), 1)
            ll.attributes["taper"] = "yes"
    oncoming_out, flipped_out, sim_out = [], [], {}
    entering_ids = [_ENTER_ID + k for k in range(entering)]
    for i, (rec, tr, pairs) in enumerate(sims):
        t_end = float(tr["t"].max())
        parts = [tr[["recording", "vehicle_id", "frame", "t", "x", "y", "vx", "vy", "length", "width", "lane_id"]]]
        if entering:
            parts.append(
                _constant_cars(
                    rec, entering_ids, [x_first] * entering, -0.5 * _W, 14.0,
                    3.0 * np.arange(entering), t_end, hz,
                )
            )
        if oncoming and i in set(oncoming_files):
            ids = [_ONCOMING_ID + k for k in range(oncoming)]
            parts.append(
                _constant_cars(
                    rec, ids, [x_map1 + 20.0] * oncoming, 6.0, -13.0,
                    4.0 * np.arange(oncoming), t_end, hz,
                )
            )
            oncoming_out += [[rec, v] for v in ids]
        sim = pd.concat(parts, ignore_index=True).sort_values(["vehicle_id", "frame"], kind="stable")
        sim = sim.reset_index(drop=True)
        x = sim["x"].to_numpy(np.float64)
        # each pair's vehicles on its own ramp's taper (the shift held beyond the ramp's end)
        vid = sim["vehicle_id"].to_numpy(np.int64)
        pair = np.where(vid < _ONCOMING_ID, vid // 10, -1)
        sigma = np.zeros(len(sim))
        for k, end in enumerate(ramp_ends):
            sigma = np.where(pair == k, _shift(x, end, taper_m, taper_shift), sigma)
        y0 = sim["y"].to_numpy(np.float64)
        sim["lane_true"] = np.where(y0 < 0, 1 + np.floor(-y0 / _W), 0).astype(np.int64)
        y = _lay_onto_taper(y0, sigma)
        vy = np.zeros(len(sim))
        for _, idx in sim.groupby("vehicle_id").indices.items():
            if len(idx) > 1:
                vy[idx] = np.gradient(y[idx], sim["t"].to_numpy()[idx])
        sim["y"], sim["vy"] = y, vy
        sim_out[rec] = sim
        world = to_world(sim, ref, s0)
        if flipped_file is not None and i == flipped_file:
            vid = int(pairs["leader_id"].iloc[0])
            sel = world["vehicle_id"] == vid
            world.loc[sel, "psi"] = np.angle(np.exp(1j * (world.loc[sel, "psi"] + np.pi)))
            flipped_out.append([rec, vid])
        write_interaction(world, tdir / f"vehicle_tracks_{i:03d}.csv")
        for p in range(len(pairs)):
            pr = pairs.iloc[p]
            ahead = behind = 0
            if np.isfinite(pr["t_cross"]):
                fr = int(round(pr["t_cross"] * hz))
                at = tr[(tr["frame"] == fr) & (tr["lane_id"] == 2)]
                xm = float(tr.loc[(tr["frame"] == fr) & (tr["vehicle_id"] == pr["merging_id"]), "x"].iloc[0])
                at = at[(np.abs(at["x"] - xm) < 125.0) & (at["vehicle_id"] != pr["merging_id"])]
                a_, b_ = at[at["x"] > xm], at[at["x"] <= xm]
                ahead = int(a_.loc[a_["x"].idxmin(), "vehicle_id"]) if len(a_) else 0
                behind = int(b_.loc[b_["x"].idxmax(), "vehicle_id"]) if len(b_) else 0
            mr = sim[sim["vehicle_id"] == pr["merging_id"]]
            out = mr.loc[mr["lane_true"] < 3, "frame"]
            merges[i].loc[merges[i].index[p], "frame_cross"] = out.min() if len(out) else np.nan
            merges[i].loc[merges[i].index[p], "ahead_id"] = ahead
            merges[i].loc[merges[i].index[p], "behind_id"] = behind
    write_lanelet_osm(lanelets, osm)
    truth = pd.concat(merges, ignore_index=True)
    truth["merged"] = truth["t_cross"].notna()
    truth["ahead_id"] = truth["ahead_id"].astype(np.int64)
    truth["behind_id"] = truth["behind_id"].astype(np.int64)
    s_off = s0 - a_map  # the loader's arc length: 0 at the map's start
    truth["ramp_end_s"] = truth["ramp_end"] + s_off
    truth["taper_start_s"] = truth["ramp_end_s"] - taper_m
    truth = truth[
        [
            "recording", "pair", "merging_id", "lag_id", "leader_id", "follower_id", "alpha",
            "t_decide", "t_cross", "frame_cross", "merged", "ahead_id", "behind_id", "yielded",
            "ramp_end_s", "taper_start_s",
        ]
    ]
    truth.attrs.update(
        {
            "tracks_dir": str(tdir),
            "map": str(osm),
            "recordings": [r for r, _, _ in sims],
            "oncoming": oncoming_out,
            "flipped_heading": flipped_out,
            "entering": entering_ids,
            "s0": float(s_off),
            "map_end_s": float(b_map - a_map),
            "sim": sim_out,
        }
    )
    return truth

