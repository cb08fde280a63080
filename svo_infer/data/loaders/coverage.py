"""World tracks on a lanelet map: directions of travel from motion, and map coverage.

* :func:`travel_directions` — a vehicle's direction along a reference line is the sign of its
  net displacement along it (last minus first arc length) when that is at least ``min_m``
  metres; the heading decides only for vehicles that (nearly) stand still. Vehicles whose
  heading says the opposite of their motion are reported (a heading flipped by 180 deg in
  the source).
* :func:`trim_to_map` — a row is on the map when a lanelet spans its arc length (the
  lanelets at the road's ends extended by ``s_tol`` metres along their end tangents) and it
  lies at most ``tol`` metres beside that lanelet. Rows off the map at the start or end of a
  track (a track beginning before the mapped road, or leaving it) are trimmed and counted by
  reason; a row off the map between rows on it, or a vehicle with no row on the map, is an
  error naming the row.
"""

from __future__ import annotations

import numpy as np

from svo_infer.data.schema import DataError

__all__ = ["travel_directions", "trim_to_map", "TRIM_REASONS"]

TRIM_REASONS = {
    "before": "rows_before_the_mapped_road",
    "after": "rows_after_the_mapped_road",
    "beside": "rows_beside_the_road_at_track_ends",
}


def _runs(veh):
    """Start and end (exclusive) positions of each vehicle's consecutive rows."""
    veh = np.asarray(veh)
    if not len(veh):
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    starts = np.flatnonzero(np.r_[True, veh[1:] != veh[:-1]])
    return starts, np.r_[starts[1:], len(veh)]


def travel_directions(s, veh, heading_sign, min_m: float = 1.0):
    """Direction of travel (+1 along the reference, -1 against) of each vehicle.

    Parameters
    ----------
    s : (n,) [m] arc lengths along the reference; rows of a vehicle consecutive, in time order.
    veh : (n,) vehicle ids.
    heading_sign : (n,) +1/-1 — the direction the heading gives (per row, constant per vehicle).
    min_m : [m] net displacement below which the heading decides.

    Returns
    -------
    sign : (n,) int per row; flipped : list of the vehicle ids whose heading disagrees with
    their motion (read by their motion).
    """
    s = np.asarray(s, np.float64)
    hs = np.asarray(heading_sign, np.int64)
    sign = hs.copy()
    flipped = []
    starts, ends = _runs(veh)
    for a, b in zip(starts, ends, strict=True):
        ds = s[b - 1] - s[a]
        if abs(ds) < min_m:
            continue
        m = 1 if ds > 0 else -1
        if m != hs[a]:
            flipped.append(int(veh[a]))
        sign[a:b] = m
    return sign, flipped


def trim_to_map(droad, s, d, veh, *, tol, s_tol, where, xy, frames, source, map_name):
    """Lanes of rows on ``droad`` (a :class:`~svo_infer.data.lanes.DirectionRoad`); rows off
    it at track ends are left out.

    Parameters
    ----------
    s, d : (n,) [m] Frenet coordinates in ``droad.ref``; rows of a vehicle consecutive, in
        time order.
    veh, frames : (n,) ids and frame numbers; where : (n,) how the source names each row;
        xy : (n, 2) world positions [m] (messages).
    tol : [m] lateral tolerance; s_tol : [m] the road's end lanelets extended this far.

    Returns
    -------
    keep : (n,) bool; lane, lanelet : (n,) int (0 where not kept); dropped : dict reason ->
    rows (:data:`TRIM_REASONS`).

    Raises
    ------
    DataError : a row off the map between rows on it (the track leaves the road), or a
        vehicle none of whose rows lies on the map (wrong map, or wrong origin).
    """
    lane, lid, margin = droad.locate(s, d, tol, s_tol=s_tol, vehicle=veh)
    off = lane == 0
    keep = ~off
    lo, hi = droad.extent(s_tol)
    # off rows beyond the road's ends: before / after it only if they lie in the band of its
    # end lanelets extended indefinitely (else beside it, as a map of another place gives)
    band = np.zeros(len(s), bool)
    if off.any():  # laterally on the road where it starts (ends): its lanelets there
        lo0, hi0 = droad.extent(0.0)
        s_clamped = np.clip(s[off], lo0 + 1e-3, hi0 - 1e-3)
        band[off] = droad.locate(s_clamped, d[off], tol)[0] != 0
    reason = np.where(band & (s < lo), 0, np.where(band & (s > hi), 1, 2))
    dropped = {}
    starts, ends = _runs(veh)
    for a, b in zip(starts, ends, strict=True):
        o = off[a:b]
        if not o.any():
            continue
        on = np.flatnonzero(~o)
        if not len(on):
            if (reason[a:b] < 2).all():
                dropped["vehicles_entirely_beyond_the_mapped_road"] = (
                    dropped.get("vehicles_entirely_beyond_the_mapped_road", 0) + 1
                )
                _count(dropped, reason[a:b])
                continue
            i = a + int(np.argmax(np.where(np.isfinite(margin[a:b]), margin[a:b], -np.inf)))
            raise DataError(
                f"{source}, {where[i]}: vehicle {veh[i]} at ({xy[i, 0]:.2f}, {xy[i, 1]:.2f}) "
                f"(frame {frames[i]}) lies outside every lanelet of {map_name} "
                f"({_far(margin[i])}; lateral tolerance {tol:g} m), as do all its {b - a} rows: "
                f"the map's lanelets do not cover the tracks (wrong map, or wrong origin?)"
            )
        inner = np.flatnonzero(o[on[0] : on[-1] + 1])
        if len(inner):
            i = a + on[0] + int(inner[0])
            raise DataError(
                f"{source}, {where[i]}: vehicle {veh[i]} at ({xy[i, 0]:.2f}, {xy[i, 1]:.2f}) "
                f"(frame {frames[i]}) lies outside every lanelet of {map_name} "
                f"({_far(margin[i])}; lateral tolerance {tol:g} m; {len(inner)} such row(s)) in "
                f"the middle of its track, between rows on the road: the track leaves the road "
                f"(a position error in the source? fix or remove the vehicle, or pass a larger "
                f"map_tolerance)"
            )
        cut = np.r_[np.arange(a, a + on[0]), np.arange(a + on[-1] + 1, b)]
        _count(dropped, reason[cut])
    lane = np.where(keep, lane, 0)
    lid = np.where(keep, lid, 0)
    return keep, lane, lid, dropped


def _far(m):
    if not np.isfinite(m):
        return "no lanelet spans its position along the road"
    return f"{-m:.1f} m beside the nearest lanelet"


def _count(dropped, reason):
    for k, key in enumerate(("before", "after", "beside")):
        n = int((reason == k).sum())
        if n:
            dropped[TRIM_REASONS[key]] = dropped.get(TRIM_REASONS[key], 0) + n
