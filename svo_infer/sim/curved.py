"""Simulated scenarios on a CURVED road, in world coordinates, with their lane maps.

The simulator works in a straight road frame (``x`` along the road, ``y`` positive to the
left, lane ``k`` centred at ``y = -(k - 1/2) w``; :mod:`svo_infer.sim.core`). Here that frame is
laid onto a curved road: its left edge is a reference line ``r(s)`` (a straight run, a
clothoid transition and a circular arc, or an arc only) and a simulated vehicle at ``(x, y)``
is at ``r(x + s0) + y n(x + s0)`` in the world (``n`` the left normal). World velocities are
``(1 - kappa y) vx t + vy n`` and the heading ``psi`` is their direction (the reference's
heading where the vehicle stands still). Lanes become lanelets (bounds at ``d = -(k-1) w``
and ``-k w``, nodes every ``node_step`` metres, cut at every lane start and end so that
adjacent lanelets share their bounds). The result is written by
:func:`svo_infer.data.write_interaction` (CSV + lanelet2 OSM) and
:func:`svo_infer.data.write_commonroad` (CommonRoad XML), and read back by the loaders, whose
Frenet frame is then the simulator's frame shifted by ``s0``.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from svo_infer.data.lanes import Lanelet
from svo_infer.data.roadframe import ReferenceLine
from svo_infer.sim.core import LANE_WIDTH

__all__ = ["curved_reference", "road_lanelets", "to_world", "curved_merge"]


def curved_reference(
    length: float = 420.0,
    *,
    radius: float = 250.0,
    straight: float = 20.0,
    transition: float = 60.0,
    heading0: float = 0.2,
    start=(1000.0, 1000.0),
    left_turn: bool = True,
    step: float = 0.05,
) -> ReferenceLine:
    """A road edge: ``straight`` metres straight, a clothoid over ``transition`` metres
    (curvature rising linearly from 0 to ``1/radius``), then a circular arc of ``radius``
    [m] to a total ``length`` [m]; starting at ``start`` [m] with heading ``heading0``
    [rad]; turning left (``left_turn``) or right. ``transition = 0`` and ``straight = 0``
    give a pure arc. Integrated exactly in heading and by the trapezoidal rule in position on
    a ``step`` grid (error < 1e-6 m), then sampled every 0.5 m."""
    s = np.arange(0.0, length + step / 2, step)
    k_max = (1.0 if left_turn else -1.0) / float(radius)
    u = s - straight
    # heading: exact integral of the piecewise-linear curvature
    theta = (
        np.where(
            u <= 0,
            0.0,
            np.where(
                u < transition,
                0.5 * k_max * u**2 / max(transition, 1e-12),
                0.5 * k_max * transition + k_max * (u - transition),
            ),
        )
        + heading0
    )
    dx, dy = np.cos(theta), np.sin(theta)
    x = start[0] + np.r_[0.0, np.cumsum(0.5 * (dx[1:] + dx[:-1]) * step)]
    y = start[1] + np.r_[0.0, np.cumsum(0.5 * (dy[1:] + dy[:-1]) * step)]
    keep = np.r_[np.arange(0, len(s) - 1, int(round(0.5 / step))), len(s) - 1]
    return ReferenceLine(np.stack([x[keep], y[keep]], 1))


def road_lanelets(
    ref: ReferenceLine,
    lanes,
    *,
    lane_width: float = LANE_WIDTH,
    node_step: float = 2.0,
    first_id: int = 1000,
):
    """Lanelets of a road whose left edge is ``ref``.

    Parameters
    ----------
    ref : the left edge (lane 1's left bound).
    lanes : list of ``(lane, s_start, s_end)`` — lane ``k >= 1`` (1 = leftmost) between arc
        lengths ``s_start`` and ``s_end`` [m] of ``ref``, driven along ``ref``; ``k <= 0``
        are lanes on the other side (``k = 0`` between ``d = 0`` and ``d = +w``, ``-1``
        beyond), driven AGAINST ``ref``.
    lane_width : [m].
    node_step : node spacing [m] along the bounds.
    first_id : id of the first lanelet (ids increase by one).

    Returns
    -------
    list of :class:`~svo_infer.data.lanes.Lanelet`, every lane cut at all the lanes' start
    and end points so that neighbouring lanelets share bounds.
    """
    cuts = sorted({float(a) for _, a, _ in lanes} | {float(b) for _, _, b in lanes})
    out = []
    nid = first_id
    for k, a, b in lanes:
        edges = [c for c in cuts if a - 1e-9 <= c <= b + 1e-9]
        for s0, s1 in zip(edges[:-1], edges[1:], strict=False):
            m = max(2, int(np.ceil((s1 - s0) / node_step)) + 1)
            ss = np.linspace(s0, s1, m)
            dl, dr = -(k - 1) * lane_width, -k * lane_width
            L = np.stack(ref.to_cartesian(ss, dl), 1)
            R = np.stack(ref.to_cartesian(ss, dr), 1)
            if k <= 0:  # against the reference: reversed, left bound is the one nearer d = 0
                L, R = R[::-1], L[::-1]
            out.append(Lanelet(nid, L, R, "road", {"lane": str(k)}))
            nid += 1
    return out


def to_world(tracks: pd.DataFrame, ref: ReferenceLine, s0: float = 0.0) -> pd.DataFrame:
    """A canonical (straight-road) table laid onto ``ref``: world ``x, y`` [m], ``vx, vy``
    [m/s], heading ``psi`` [rad], plus ``recording, vehicle_id, frame, t, length, width`` and
    ``agent_type`` (``"truck"`` for vehicles longer than 6 m, else ``"car"``)."""
    s = tracks["x"].to_numpy(np.float64) + s0
    d = tracks["y"].to_numpy(np.float64)
    x, y = ref.to_cartesian(s, d)
    vx, vy = ref.velocity_to_cartesian(s, d, tracks["vx"].to_numpy(), tracks["vy"].to_numpy())
    psi = np.where(np.hypot(vx, vy) > 1e-6, np.arctan2(vy, vx), ref.heading(s))
    return pd.DataFrame(
        {
            "recording": tracks["recording"].to_numpy(),
            "vehicle_id": tracks["vehicle_id"].to_numpy(np.int64),
            "frame": tracks["frame"].to_numpy(np.int64),
            "t": tracks["t"].to_numpy(np.float64),
            "x": x,
            "y": y,
            "vx": vx,
            "vy": vy,
            "psi": psi,
            "length": tracks["length"].to_numpy(np.float64),
            "width": tracks["width"].to_numpy(np.float64),
            "agent_type": np.where(tracks["length"].to_numpy() > 6.0, "truck", "car"),
        }
    )


def curved_merge(
    seed: int = 0,
    *,
    radius: float = 250.0,
    merge_lane_end: float = 110.0,
    oncoming: bool = False,
    margin: float = 20.0,
    **merge_kwargs,
) -> dict:
    """The merge scenario (:func:`svo_infer.sim.merge`) on a curved road, with its lanelets.

    The road: lanes 1 and 2 over its whole length; lane 3 (the merging lane) ends
    ``merge_lane_end`` metres (simulator ``x``) downstream; its left edge is
    :func:`curved_reference` (a clothoid into an arc of ``radius``). With ``oncoming`` a lane
    driven the other way lies left of lane 1 (``d`` in [0, 3.7] m) and vehicle 7 drives it
    at 12 m/s (constant speed, centred at ``y = +1.85`` m in the simulator frame).

    Returns a dict: ``tracks`` (the simulator's canonical table, straight frame), ``truth``,
    ``world`` (:func:`to_world`), ``lanelets``, ``reference`` (the left edge), ``s0`` (the
    arc length of simulator ``x = 0``).
    """
    from svo_infer.data.schema import NEIGHBOUR_COLUMNS, finalize_tracks
    from svo_infer.sim.scenarios import merge

    tracks, truth = merge(seed=seed, **merge_kwargs)
    half = 0.5 * tracks["length"].to_numpy()
    xmin = float((tracks["x"] - half).min())
    xmax = float((tracks["x"] + half).max())
    s0 = margin - xmin
    total = xmax + s0 + margin
    if oncoming:
        t = np.unique(tracks["t"].to_numpy())
        fr = float(tracks.attrs["frame_rate"])
        on = pd.DataFrame(
            {
                "recording": tracks["recording"].iloc[0],
                "vehicle_id": 7,
                "frame": np.rint(t * fr).astype(np.int64),
                "t": t,
                "x": (xmax - 10.0) - 12.0 * t,
                "y": 0.5 * LANE_WIDTH,
                "vx": -12.0,
                "vy": 0.0,
                "ax": 0.0,
                "ay": 0.0,
                "speed": 12.0,
                "length": 4.6,
                "width": 1.8,
                "lane_id": 0,
                **{c: 0 for c in NEIGHBOUR_COLUMNS},
            }
        )
        attrs = dict(tracks.attrs)
        both = pd.concat([tracks, on], ignore_index=True)
        tracks = finalize_tracks(
            both,
            source=attrs["source"],
            fmt=attrs["format"],
            frame_rate=attrs["frame_rate"],
            **{k: v for k, v in attrs.items() if k not in ("source", "format", "frame_rate")},
        )
    ref = curved_reference(total, radius=radius)
    lanes = [(1, 0.0, total), (2, 0.0, total), (3, 0.0, merge_lane_end + s0)]
    if oncoming:
        lanes.append((0, 0.0, total))
    lanelets = road_lanelets(ref, lanes)
    return {
        "tracks": tracks,
        "truth": truth,
        "world": to_world(tracks, ref, s0),
        "lanelets": lanelets,
        "reference": ref,
        "s0": s0,
    }
