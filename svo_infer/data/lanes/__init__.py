"""Lane maps: lanelets (lanelet2 OSM, CommonRoad), their road frames and lane tables.

Lanelets. A :class:`Lanelet` is a lane piece bounded by a left and a right polyline, both
oriented in the direction of travel (world metres). Lanelet2 ``.osm`` maps (INTERACTION,
Autoware) are read by :func:`read_lanelet_osm`, with the ``lanelet2`` package when it is
installed (``pip install svo-infer[maps]``) or else by a standard-library parser
(``xml.etree``) that gives the same lanelets: nodes with local ``x``/``y`` (or
``local_x``/``local_y``) tags are taken as they are, other nodes' ``lat``/``lon`` are
projected to UTM in the zone of ``origin`` and made relative to it (lanelet2's
``UtmProjector(Origin(lat0, lon0))``; the INTERACTION maps use ``origin = (0, 0)``); ways give
the bounds; relations with ``type = lanelet`` and ``left``/``right`` way members are the
lanelets. Bounds are oriented as lanelet2 does: when the right bound runs against the left
one it is reversed, and when the left bound then lies on the right of the direction of
travel both are reversed.

Road frame of a map (:class:`RoadMap`).

* The seed line is the centreline of the longest chain of lanelets joined end to start
  (successors: both bounds' end points meet the next lanelet's start points within 0.1 m).
* Lanelets whose centreline runs along the seed (mean ``cos`` of the heading difference
  ``> 0.5``) form one direction, those running against it (``< -0.5``) the other; the rest
  (crossing roads) are ignored and listed.
* In each direction the reference line is the left bound of the longest chain of leftmost
  lanelets (most of whose left bound — 3 of 5 points along it — lies on no right bound of
  that direction, so lanes split at different places are handled): the road's left edge. So ``d`` is the offset from the left edge, positive to the left, and a lane ``k``
  of width ``w`` has its centre near ``d = -(k - 1/2) w`` — the NGSIM and simulator
  convention.
* Lane numbers (1 = leftmost, NGSIM): a lanelet's lane is 1 + the number of lanelets of its
  direction that lie to its left at its middle. Lanelets of one lane share its number.
* The lanelet graph of a direction: successors (both bounds' end points meet the next
  lanelet's start points within 0.1 m) and predecessors. :meth:`DirectionRoad.locate` puts a
  point in a lanelet that spans its arc length and holds it laterally (within a tolerance;
  the lanelets at the road's ends extend along their end tangents by ``s_tol``); given the
  rows' vehicles, a vehicle keeps its lanelet while it lies inside it, then that lanelet's
  successor, so where lanelets overlap (a ramp converging into the main lane) its lane
  changes when it leaves its lanelet or the lanelet ends, not where another lanelet becomes
  the deeper one.
* The lane table (:meth:`DirectionRoad.lane_table`): per lanelet, pieces of at most 10 m of
  arc length with the mean centre offset ``d_centre`` and ``width`` [m] — what
  :func:`svo_infer.data.neighbours.assign_neighbours` uses for lanes that end or merge — and
  ``through``: whether a chain of successors of the same lane number reaches the end of the
  mapped road (False for on-ramps and acceleration lanes, which end or converge).

Modules: :mod:`~svo_infer.data.lanes.geometry` (lanelets, polylines, successors, chains),
:mod:`~svo_infer.data.lanes.osm` (lanelet2 maps, UTM), :mod:`~svo_infer.data.lanes.road`
(:class:`RoadMap`, :class:`DirectionRoad`), :mod:`~svo_infer.data.lanes.table` (lane tables,
own/left/right lanes).
"""

from __future__ import annotations

from svo_infer.data.lanes.geometry import _JOIN_TOL as _JOIN_TOL
from svo_infer.data.lanes.geometry import (
    Lanelet,
    lanelet_successors,
    orient_lanelet,
    resample_polyline,
    same_line,
)
from svo_infer.data.lanes.geometry import _join as _join
from svo_infer.data.lanes.geometry import _longest_chain as _longest_chain
from svo_infer.data.lanes.geometry import _plen as _plen
from svo_infer.data.lanes.geometry import _seg_dist as _seg_dist
from svo_infer.data.lanes.osm import _SKIP_SUBTYPES as _SKIP_SUBTYPES
from svo_infer.data.lanes.osm import _node_xy as _node_xy
from svo_infer.data.lanes.osm import _parse_osm_lanelet2 as _parse_osm_lanelet2
from svo_infer.data.lanes.osm import _parse_osm_xml as _parse_osm_xml
from svo_infer.data.lanes.osm import _utm_forward as _utm_forward
from svo_infer.data.lanes.osm import _utm_inverse as _utm_inverse
from svo_infer.data.lanes.osm import _zone_lon0 as _zone_lon0
from svo_infer.data.lanes.osm import (
    lanelet2_available,
    latlon_to_local,
    local_to_latlon,
    read_lanelet_osm,
    write_lanelet_osm,
)
from svo_infer.data.lanes.road import DirectionRoad, RoadMap
from svo_infer.data.lanes.road import _mono as _mono
from svo_infer.data.lanes.table import LANE_TABLE_COLUMNS, NO_LANE, lane_adjacency
from svo_infer.data.lanes.table import _lookup as _lookup

__all__ = [
    "Lanelet",
    "RoadMap",
    "DirectionRoad",
    "LANE_TABLE_COLUMNS",
    "read_lanelet_osm",
    "write_lanelet_osm",
    "orient_lanelet",
    "latlon_to_local",
    "local_to_latlon",
    "lanelet2_available",
    "lane_adjacency",
    "lanelet_successors",
    "same_line",
    "resample_polyline",
    "NO_LANE",
]
