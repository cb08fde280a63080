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
* The lane table (:meth:`DirectionRoad.lane_table`): per lanelet, pieces of at most 10 m of
  arc length with the mean centre offset ``d_centre`` and ``width`` [m] — what
  :func:`svo_infer.data.neighbours.assign_neighbours` uses for lanes that end or merge.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from svo_infer.data.roadframe import ReferenceLine
from svo_infer.data.schema import DataError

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

LANE_TABLE_COLUMNS = ["lane_id", "s_start", "s_end", "d_centre", "width", "lanelet_id"]
_JOIN_TOL = 0.1  # [m] end points of joined bounds
_SKIP_SUBTYPES = {"crosswalk", "walkway", "stairs", "bicycle_lane"}


@dataclass
class Lanelet:
    """One lanelet: ``left``, ``right`` (n, 2) / (m, 2) polylines [m] in the direction of
    travel; ``id``; ``subtype`` (lanelet2 ``subtype`` tag or CommonRoad lanelet type);
    ``attributes`` (the source's tags)."""

    id: int
    left: np.ndarray
    right: np.ndarray
    subtype: str = "road"
    attributes: dict = field(default_factory=dict)

    def centreline(self, step: float = 1.0) -> np.ndarray:
        """(M, 2) centreline [m]: both bounds resampled at the same arc-length fractions
        (at most ``step`` apart) and averaged."""
        n = max(len(self.left), len(self.right), int(np.ceil(self.length / step)) + 1, 2)
        return 0.5 * (resample_polyline(self.left, n) + resample_polyline(self.right, n))

    @property
    def length(self) -> float:
        """Mean length of the two bounds [m]."""
        return 0.5 * (_plen(self.left) + _plen(self.right))


def _plen(p):
    return float(np.hypot(*np.diff(p, axis=0).T).sum()) if len(p) > 1 else 0.0


def resample_polyline(p, n):
    """``n`` points at equal arc-length fractions along polyline ``p``."""
    p = np.asarray(p, np.float64)
    c = np.r_[0.0, np.cumsum(np.hypot(*np.diff(p, axis=0).T))]
    if c[-1] <= 0:
        return np.repeat(p[:1], n, axis=0)
    f = np.linspace(0.0, c[-1], n)
    return np.stack([np.interp(f, c, p[:, 0]), np.interp(f, c, p[:, 1])], 1)


def orient_lanelet(left, right):
    """Orient a lanelet's bounds as lanelet2 does; returns ``(left, right)``.

    The right bound is reversed when it runs against the left one (its start is nearer the
    left bound's end); then, when the left bound lies to the RIGHT of the direction of travel
    (negative cross product of the mean direction and the right-to-left vector), both are
    reversed.
    """
    L = np.asarray(left, np.float64)
    R = np.asarray(right, np.float64)
    same = np.hypot(*(L[0] - R[0])) + np.hypot(*(L[-1] - R[-1]))
    opp = np.hypot(*(L[0] - R[-1])) + np.hypot(*(L[-1] - R[0]))
    if opp < same:
        R = R[::-1]
    direction = (L[-1] - L[0]) + (R[-1] - R[0])
    across = L.mean(0) - R.mean(0)
    if direction[0] * across[1] - direction[1] * across[0] < 0:
        L, R = L[::-1], R[::-1]
    return L.copy(), R.copy()


# ----------------------------------------------------------------------------------------------
# UTM (WGS84, Kruger series to n^6; Karney 2011) — the projection lanelet2's UtmProjector uses

_A_WGS, _F_WGS, _K0 = 6378137.0, 1 / 298.257223563, 0.9996
_N3 = _F_WGS / (2 - _F_WGS)
_RECT = _A_WGS / (1 + _N3) * (1 + _N3**2 / 4 + _N3**4 / 64 + _N3**6 / 256)
_ECC = math.sqrt(_F_WGS * (2 - _F_WGS))


def _series(n):
    alpha = [
        n / 2
        - 2 * n**2 / 3
        + 5 * n**3 / 16
        + 41 * n**4 / 180
        - 127 * n**5 / 288
        + 7891 * n**6 / 37800,
        13 * n**2 / 48
        - 3 * n**3 / 5
        + 557 * n**4 / 1440
        + 281 * n**5 / 630
        - 1983433 * n**6 / 1935360,
        61 * n**3 / 240 - 103 * n**4 / 140 + 15061 * n**5 / 26880 + 167603 * n**6 / 181440,
        49561 * n**4 / 161280 - 179 * n**5 / 168 + 6601661 * n**6 / 7257600,
        34729 * n**5 / 80640 - 3418889 * n**6 / 1995840,
        212378941 * n**6 / 319334400,
    ]
    beta = [
        n / 2
        - 2 * n**2 / 3
        + 37 * n**3 / 96
        - n**4 / 360
        - 81 * n**5 / 512
        + 96199 * n**6 / 604800,
        n**2 / 48 + n**3 / 15 - 437 * n**4 / 1440 + 46 * n**5 / 105 - 1118711 * n**6 / 3870720,
        17 * n**3 / 480 - 37 * n**4 / 840 - 209 * n**5 / 4480 + 5569 * n**6 / 90720,
        4397 * n**4 / 161280 - 11 * n**5 / 504 - 830251 * n**6 / 7257600,
        4583 * n**5 / 161280 - 108847 * n**6 / 3991680,
        20648693 * n**6 / 638668800,
    ]
    return np.array(alpha), np.array(beta)


_ALPHA, _BETA = _series(_N3)
_J2 = 2.0 * np.arange(1, 7)


def _zone_lon0(lon_origin):
    zone = math.floor((lon_origin + 180.0) / 6.0) + 1
    return zone, 6.0 * zone - 183.0


def _utm_forward(lat, lon, lon0, south):
    phi = np.radians(np.asarray(lat, np.float64)).ravel()
    lam = np.radians(np.asarray(lon, np.float64).ravel() - lon0)
    t = np.sinh(np.arctanh(np.sin(phi)) - _ECC * np.arctanh(_ECC * np.sin(phi)))
    xi_p = np.arctan2(t, np.cos(lam))
    eta_p = np.arctanh(np.sin(lam) / np.sqrt(1 + t * t))
    xi = xi_p + (_ALPHA[:, None] * np.sin(_J2[:, None] * xi_p) * np.cosh(_J2[:, None] * eta_p)).sum(
        0
    )
    eta = eta_p + (
        _ALPHA[:, None] * np.cos(_J2[:, None] * xi_p) * np.sinh(_J2[:, None] * eta_p)
    ).sum(0)
    return 500000.0 + _K0 * _RECT * eta, (1e7 if south else 0.0) + _K0 * _RECT * xi


def _utm_inverse(E, N, lon0, south):
    xi = (np.asarray(N, np.float64).ravel() - (1e7 if south else 0.0)) / (_K0 * _RECT)
    eta = (np.asarray(E, np.float64).ravel() - 500000.0) / (_K0 * _RECT)
    xi_p = xi - (_BETA[:, None] * np.sin(_J2[:, None] * xi) * np.cosh(_J2[:, None] * eta)).sum(0)
    eta_p = eta - (_BETA[:, None] * np.cos(_J2[:, None] * xi) * np.sinh(_J2[:, None] * eta)).sum(0)
    tau_p = np.sin(xi_p) / np.sqrt(np.sinh(eta_p) ** 2 + np.cos(xi_p) ** 2)
    lam = np.arctan2(np.sinh(eta_p), np.cos(xi_p))
    e2 = _ECC * _ECC
    tau = tau_p.copy()
    for _ in range(6):  # Newton for tau = tan(phi) (Karney 2011, eqs. 19-21)
        sig = np.sinh(_ECC * np.arctanh(_ECC * tau / np.sqrt(1 + tau * tau)))
        tp = tau * np.sqrt(1 + sig * sig) - sig * np.sqrt(1 + tau * tau)
        dtp = (1 - e2) * np.sqrt(1 + tp * tp) * np.sqrt(1 + tau * tau) / (1 + (1 - e2) * tau * tau)
        tau = tau + (tau_p - tp) / dtp
    return np.degrees(np.arctan(tau)), lon0 + np.degrees(lam)


def latlon_to_local(lat, lon, origin=(0.0, 0.0)):
    """Project WGS84 ``lat, lon`` [deg] to local metres: UTM in the zone (and hemisphere) of
    ``origin = (lat0, lon0)``, minus the origin's UTM coordinates — lanelet2's
    ``UtmProjector(Origin(lat0, lon0))`` (agrees to 1e-9 m). Returns ``(x, y)`` arrays."""
    lat0, lon0 = float(origin[0]), float(origin[1])
    _, cm = _zone_lon0(lon0)
    south = lat0 < 0
    e0, n0 = _utm_forward([lat0], [lon0], cm, south)
    shape = np.shape(lat)
    e, n = _utm_forward(lat, lon, cm, south)
    return (e - e0[0]).reshape(shape), (n - n0[0]).reshape(shape)


def local_to_latlon(x, y, origin=(0.0, 0.0)):
    """Inverse of :func:`latlon_to_local`: ``(lat, lon)`` [deg] of local ``x, y`` [m]."""
    lat0, lon0 = float(origin[0]), float(origin[1])
    _, cm = _zone_lon0(lon0)
    south = lat0 < 0
    e0, n0 = _utm_forward([lat0], [lon0], cm, south)
    shape = np.shape(x)
    lat, lon = _utm_inverse(
        np.asarray(x, np.float64) + e0[0], np.asarray(y, np.float64) + n0[0], cm, south
    )
    return lat.reshape(shape), lon.reshape(shape)


# ----------------------------------------------------------------------------------------------
# lanelet2 OSM


def lanelet2_available() -> bool:
    """Whether the ``lanelet2`` package can be imported."""
    try:
        import lanelet2  # noqa: F401
        import lanelet2.io  # noqa: F401
        import lanelet2.projection  # noqa: F401
    except Exception:
        return False
    return True


def _node_xy(node, origin):
    tags = {t.get("k"): t.get("v") for t in node.findall("tag")}
    for kx, ky in (("local_x", "local_y"), ("x", "y")):
        if kx in tags and ky in tags:
            return float(tags[kx]), float(tags[ky]), True
    lat, lon = node.get("lat"), node.get("lon")
    if lat is None or lon is None:
        return None
    x, y = latlon_to_local(np.array([float(lat)]), np.array([float(lon)]), origin)
    return float(x[0]), float(y[0]), False


def _parse_osm_xml(path: Path, origin):
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as e:
        raise DataError(f"{path}: cannot parse as OSM XML ({e})") from e
    if root.tag != "osm":
        raise DataError(f"{path}: not an OSM map (root element <{root.tag}>, expected <osm>)")
    nodes, local = {}, False
    lat, lon, ids = [], [], []
    for nd in root.iter("node"):
        tags = {t.get("k"): t.get("v") for t in nd.findall("tag")}
        nid = int(nd.get("id"))
        hit = None
        for kx, ky in (("local_x", "local_y"), ("x", "y")):
            if kx in tags and ky in tags:
                hit = (float(tags[kx]), float(tags[ky]))
                break
        if hit is not None:
            nodes[nid] = hit
            local = True
        elif nd.get("lat") is not None and nd.get("lon") is not None:
            ids.append(nid)
            lat.append(float(nd.get("lat")))
            lon.append(float(nd.get("lon")))
        else:
            raise DataError(f"{path}: node {nid} has neither lat/lon nor local x/y tags")
    if ids:
        x, y = latlon_to_local(np.array(lat), np.array(lon), origin)
        nodes.update({i: (float(a), float(b)) for i, a, b in zip(ids, x, y, strict=False)})
    ways = {
        int(w.get("id")): [int(n.get("ref")) for n in w.findall("nd")] for w in root.iter("way")
    }
    out, skipped = [], []
    for rel in root.iter("relation"):
        tags = {t.get("k"): t.get("v") for t in rel.findall("tag")}
        if tags.get("type") != "lanelet":
            continue
        rid = int(rel.get("id"))
        if tags.get("subtype", "road") in _SKIP_SUBTYPES:
            skipped.append(rid)
            continue
        mem = {m.get("role"): m for m in rel.findall("member") if m.get("type") == "way"}
        if "left" not in mem or "right" not in mem:
            raise DataError(f"{path}: lanelet relation {rid} lacks a left or right way member")
        bounds = []
        for role in ("left", "right"):
            wid = int(mem[role].get("ref"))
            if wid not in ways:
                raise DataError(f"{path}: lanelet {rid}: its {role} way {wid} is not in the file")
            try:
                bounds.append(np.array([nodes[n] for n in ways[wid]], np.float64))
            except KeyError as e:
                raise DataError(
                    f"{path}: way {wid} refers to node {e.args[0]}, not in the file"
                ) from None
        if len(bounds[0]) < 2 or len(bounds[1]) < 2:
            raise DataError(f"{path}: lanelet {rid}: a bound has fewer than 2 nodes")
        L, R = orient_lanelet(*bounds)
        out.append(Lanelet(rid, L, R, tags.get("subtype", "road"), tags))
    return out, skipped, local


def _parse_osm_lanelet2(path: Path, origin):
    import lanelet2
    from lanelet2.io import Origin
    from lanelet2.projection import UtmProjector

    proj = UtmProjector(Origin(float(origin[0]), float(origin[1])))
    lmap, errors = lanelet2.io.loadRobust(str(path), proj)
    out, skipped = [], []
    for ll in lmap.laneletLayer:
        attrs = {k: str(v) for k, v in ll.attributes.items()}
        if attrs.get("subtype", "road") in _SKIP_SUBTYPES:
            skipped.append(int(ll.id))
            continue
        L = np.array([(p.x, p.y) for p in ll.leftBound], np.float64)
        R = np.array([(p.x, p.y) for p in ll.rightBound], np.float64)
        if len(L) < 2 or len(R) < 2:
            raise DataError(f"{path}: lanelet {ll.id}: a bound has fewer than 2 nodes")
        L, R = orient_lanelet(L, R)
        out.append(Lanelet(int(ll.id), L, R, attrs.get("subtype", "road"), attrs))
    out.sort(key=lambda a: a.id)
    return out, skipped, [str(e) for e in errors]


def read_lanelet_osm(path, *, origin=(0.0, 0.0), backend: str = "auto"):
    """Read the lanelets of a lanelet2 ``.osm`` map.

    Parameters
    ----------
    path : the ``.osm`` file.
    origin : ``(lat0, lon0)`` [deg] of the local frame (INTERACTION: ``(0, 0)``).
    backend : ``"lanelet2"`` (the ``lanelet2`` package), ``"xml"`` (standard library) or
        ``"auto"``: lanelet2 when it is installed and the nodes carry ``lat``/``lon`` only,
        else xml (nodes with local ``x``/``y`` tags, which lanelet2 ignores).

    Returns
    -------
    lanelets : list of :class:`Lanelet` sorted by id (crosswalks, walkways, stairs and
        bicycle lanes left out).
    info : dict — ``backend``, ``n_lanelets``, ``skipped`` (ids left out), ``errors`` (what
        lanelet2's robust loader reported), ``origin``, ``path``.
    """
    path = Path(path)
    if not path.exists():
        raise DataError(f"{path}: no such map file")
    if backend not in ("auto", "xml", "lanelet2"):
        raise ValueError(
            f"read_lanelet_osm: backend must be 'auto', 'xml' or 'lanelet2', got {backend!r}"
        )
    lanelets, skipped, local = _parse_osm_xml(path, origin)
    errors: list = []
    used = "xml"
    if backend == "lanelet2" or (backend == "auto" and not local and lanelet2_available()):
        if not lanelet2_available():
            raise ImportError("read_lanelet_osm(backend='lanelet2'): lanelet2 is not installed")
        lanelets, skipped, errors = _parse_osm_lanelet2(path, origin)
        used = "lanelet2"
    lanelets.sort(key=lambda a: a.id)
    if not lanelets:
        raise DataError(f"{path}: the map holds no lanelets (relations with type=lanelet)")
    return lanelets, {
        "backend": used,
        "n_lanelets": len(lanelets),
        "skipped": skipped,
        "errors": errors,
        "origin": [float(origin[0]), float(origin[1])],
        "path": str(path),
    }


def write_lanelet_osm(lanelets, path, *, origin=(0.0, 0.0), local_xy: bool = False) -> Path:
    """Write lanelets as a lanelet2 ``.osm`` map (the INTERACTION layout).

    Nodes carry ``lat``/``lon`` (11 decimals, ~1 µm) from :func:`local_to_latlon` with
    ``origin``; with ``local_xy`` also ``x``/``y`` tags. Bounds shared by two lanelets (the
    same points) are one way; ways are ``line_thin``/``dashed`` when shared, else
    ``road_border``. Lanelets are relations ``type=lanelet, subtype=<subtype>,
    one_way=yes`` with ``left``/``right`` members.
    """
    path = Path(path)
    node_id: dict = {}
    nodes: list = []
    ways: list = []
    way_of: dict = {}
    use: dict = {}

    def nid(p):
        key = (round(float(p[0]), 6), round(float(p[1]), 6))
        if key not in node_id:
            node_id[key] = 1 + len(node_id)
            nodes.append(key)
        return node_id[key]

    def wid(poly):
        ids = tuple(nid(p) for p in poly)
        key = ids if ids[0] <= ids[-1] else ids[::-1]
        if key not in way_of:
            way_of[key] = 100000 + len(way_of)
            ways.append((way_of[key], list(ids)))
        use[way_of[key]] = use.get(way_of[key], 0) + 1
        return way_of[key]

    rels = [(ll, wid(ll.left), wid(ll.right)) for ll in lanelets]
    xy = np.array(nodes, np.float64).reshape(-1, 2)
    lat, lon = local_to_latlon(xy[:, 0], xy[:, 1], origin)
    root = ET.Element("osm", {"version": "0.6", "generator": "svo_infer"})
    for i, (a, b) in enumerate(zip(lat, lon, strict=False)):
        el = ET.SubElement(
            root,
            "node",
            {
                "id": str(i + 1),
                "visible": "true",
                "version": "1",
                "lat": f"{a:.11f}",
                "lon": f"{b:.11f}",
            },
        )
        if local_xy:
            ET.SubElement(el, "tag", {"k": "x", "v": f"{xy[i, 0]:.6f}"})
            ET.SubElement(el, "tag", {"k": "y", "v": f"{xy[i, 1]:.6f}"})
    for w, ids in ways:
        el = ET.SubElement(root, "way", {"id": str(w), "visible": "true", "version": "1"})
        for n in ids:
            ET.SubElement(el, "nd", {"ref": str(n)})
        if use[w] > 1:
            ET.SubElement(el, "tag", {"k": "subtype", "v": "dashed"})
            ET.SubElement(el, "tag", {"k": "type", "v": "line_thin"})
        else:
            ET.SubElement(el, "tag", {"k": "type", "v": "road_border"})
    for ll, lw, rw in rels:
        el = ET.SubElement(
            root, "relation", {"id": str(int(ll.id)), "visible": "true", "version": "1"}
        )
        ET.SubElement(el, "member", {"type": "way", "ref": str(lw), "role": "left"})
        ET.SubElement(el, "member", {"type": "way", "ref": str(rw), "role": "right"})
        for k, v in (
            ("location", "urban"),
            ("one_way", "yes"),
            ("region", "us"),
            ("subtype", ll.subtype),
            ("type", "lanelet"),
        ):
            ET.SubElement(el, "tag", {"k": k, "v": v})
    ET.indent(root, space="  ")
    path.parent.mkdir(parents=True, exist_ok=True)
    ET.ElementTree(root).write(path, encoding="utf-8", xml_declaration=True)
    return path


# ----------------------------------------------------------------------------------------------
# road frames of a map


def _seg_dist(points, poly):
    """Distance [m] from each of ``points`` (k, 2) to polyline ``poly`` (m, 2)."""
    a, b = poly[:-1], poly[1:]
    ab = b - a
    L2 = np.maximum((ab * ab).sum(1), 1e-18)
    ap = points[:, None, :] - a[None]
    t = np.clip((ap * ab[None]).sum(-1) / L2[None], 0.0, 1.0)
    foot = a[None] + t[..., None] * ab[None]
    return np.sqrt(((points[:, None, :] - foot) ** 2).sum(-1)).min(1)


def same_line(p, q, tol=0.1):
    """Whether polyline ``p`` lies on polyline ``q`` (5 points along p within ``tol``)."""
    return bool((_seg_dist(resample_polyline(p, 5), q) < tol).all())


def lanelet_successors(lanelets):
    """Successor lanelet indices of each lanelet (its bounds' ends meet the other's starts)."""
    ends_l = np.array([ll.left[-1] for ll in lanelets])
    ends_r = np.array([ll.right[-1] for ll in lanelets])
    st_l = np.array([ll.left[0] for ll in lanelets])
    st_r = np.array([ll.right[0] for ll in lanelets])
    dl = np.hypot(*(ends_l[:, None] - st_l[None]).transpose(2, 0, 1))
    dr = np.hypot(*(ends_r[:, None] - st_r[None]).transpose(2, 0, 1))
    m = (dl < _JOIN_TOL) & (dr < _JOIN_TOL)
    np.fill_diagonal(m, False)
    return [list(np.flatnonzero(m[i])) for i in range(len(lanelets))]


def _longest_chain(idx, succ, length):
    """Longest path (by length) through the successor graph restricted to ``idx``."""
    allowed = set(idx)
    best: dict = {}

    def walk(i, stack):
        if i in best:
            return best[i]
        stack.add(i)
        tail = (0.0, [])
        for j in succ[i]:
            if j in allowed and j not in stack:
                cand = walk(j, stack)
                if cand[0] > tail[0]:
                    tail = cand
        stack.discard(i)
        best[i] = (length[i] + tail[0], [i] + tail[1])
        return best[i]

    out = (0.0, [])
    for i in sorted(idx):  # ties (within 1 mm) go to the chain found first (lowest index)
        c = walk(i, set())
        if c[0] > out[0] + 1e-3:
            out = c
    return out[1]


def _join(polys):
    pts = [polys[0]]
    for p in polys[1:]:
        pts.append(p[1:] if np.hypot(*(p[0] - pts[-1][-1])) < _JOIN_TOL else p)
    return np.concatenate(pts)


class DirectionRoad:
    """The lanelets of one direction of travel in the frame of their reference line.

    Attributes
    ----------
    ref : :class:`~svo_infer.data.roadframe.ReferenceLine` — the road's left edge.
    lanelet_ids : (J,) int.
    lane_of : dict lanelet id -> lane number (1 = leftmost).
    s_range : (J, 2) [m] — each lanelet's arc-length range along ``ref``.
    """

    def __init__(self, lanelets, ref: ReferenceLine):
        self.ref = ref
        self.lanelets = list(lanelets)
        self.lanelet_ids = np.array([ll.id for ll in self.lanelets], np.int64)
        self._s, self._dl, self._dr = [], [], []
        rng = []
        for ll in self.lanelets:
            n = max(len(ll.left), len(ll.right), int(np.ceil(ll.length / 1.0)) + 1, 2)
            Lr, Rr = resample_polyline(ll.left, n), resample_polyline(ll.right, n)
            sc, _ = ref.to_frenet(0.5 * (Lr + Rr))
            sl, dl = ref.to_frenet(Lr)
            sr, dr = ref.to_frenet(Rr)
            o = np.argsort(sc, kind="stable")
            sc = sc[o]
            self._s.append(sc)
            self._dl.append(np.interp(sc, *_mono(sl, dl)))
            self._dr.append(np.interp(sc, *_mono(sr, dr)))
            rng.append((sc[0], sc[-1]))
        self.s_range = np.array(rng, np.float64).reshape(-1, 2)
        self.lane_of = self._number_lanes()

    def bounds_at(self, j, s):
        """Left and right bound offsets [m] of lanelet ``j`` (position) at ``s`` (clamped)."""
        return np.interp(s, self._s[j], self._dl[j]), np.interp(s, self._s[j], self._dr[j])

    def _number_lanes(self):
        out = {}
        for j, ll in enumerate(self.lanelets):
            sm = 0.5 * (self.s_range[j, 0] + self.s_range[j, 1])
            lj, rj = self.bounds_at(j, sm)
            cj, wj = 0.5 * (lj + rj), lj - rj
            left = 0
            for k in range(len(self.lanelets)):
                if k == j or not (self.s_range[k, 0] < sm < self.s_range[k, 1]):
                    continue
                lk, rk = self.bounds_at(k, sm)
                if 0.5 * (lk + rk) > cj + 0.5 * min(wj, lk - rk):
                    left += 1
            out[int(ll.id)] = 1 + left
        return out

    def locate(self, s, d, tol: float = 1.0):
        """The lanelet holding each Frenet point.

        Parameters
        ----------
        s, d : (n,) [m].
        tol : [m] how far outside a lanelet (laterally or beyond its ends) a point may lie.

        Returns
        -------
        lane_id, lanelet_id : (n,) int (0 where uncovered); margin : (n,) [m] — distance
        inside the best lanelet (negative: outside by that much; -inf: no lanelet spans s).
        """
        s = np.asarray(s, np.float64)
        d = np.asarray(d, np.float64)
        n = len(s)
        best = np.full(n, -np.inf)
        arg = np.full(n, -1, np.int64)
        for j in range(len(self.lanelets)):
            s0, s1 = self.s_range[j]
            dl, dr = self.bounds_at(j, s)
            m = np.minimum.reduce([dl - d, d - dr, s - s0, s1 - s])
            m = np.where((s >= s0 - tol) & (s <= s1 + tol), m, -np.inf)
            better = m > best
            best = np.where(better, m, best)
            arg = np.where(better, j, arg)
        ok = (arg >= 0) & (best >= -tol)
        lid = np.where(ok, self.lanelet_ids[np.maximum(arg, 0)], 0)
        lanes = (
            np.array([self.lane_of.get(int(i), 0) for i in lid], np.int64)
            if n
            else np.zeros(0, np.int64)
        )
        return np.where(ok, lanes, 0), lid, best

    def lane_table(self, piece_m: float = 10.0) -> pd.DataFrame:
        """Lane geometry along ``ref``: columns :data:`LANE_TABLE_COLUMNS` (``s_start``,
        ``s_end``, ``d_centre``, ``width`` [m]); one row per piece of at most ``piece_m``
        metres of each lanelet."""
        rows = []
        for j, ll in enumerate(self.lanelets):
            s0, s1 = self.s_range[j]
            k = max(1, int(np.ceil((s1 - s0) / piece_m)))
            edges = np.linspace(s0, s1, k + 1)
            for a, b in zip(edges[:-1], edges[1:], strict=False):
                ss = np.linspace(a, b, 5)
                dl, dr = self.bounds_at(j, ss)
                rows.append(
                    (
                        self.lane_of[int(ll.id)],
                        float(a),
                        float(b),
                        float(np.mean(0.5 * (dl + dr))),
                        float(np.mean(dl - dr)),
                        int(ll.id),
                    )
                )
        return pd.DataFrame(rows, columns=LANE_TABLE_COLUMNS)


def _mono(s, v):
    o = np.argsort(s, kind="stable")
    return s[o], v[o]


class RoadMap:
    """Road frames of a lanelet map: a seed line and up to two directions of travel.

    Parameters
    ----------
    lanelets : list of :class:`Lanelet`.
    source : name used in messages.

    Attributes
    ----------
    seed : :class:`~svo_infer.data.roadframe.ReferenceLine` — centreline of the longest
        chain of lanelets.
    directions : dict ``+1`` / ``-1`` -> :class:`DirectionRoad` (along / against the seed;
        absent when the map has no lanelet in that direction).
    ignored : list of lanelet ids that run across the seed (neither direction).
    """

    def __init__(self, lanelets, source: str = "<map>"):
        lanelets = [ll for ll in lanelets if len(ll.left) >= 2 and len(ll.right) >= 2]
        if not lanelets:
            raise DataError(f"{source}: no lanelets")
        self.source = source
        self.lanelets = lanelets
        length = [ll.length for ll in lanelets]
        succ = lanelet_successors(lanelets)
        chain = _longest_chain(range(len(lanelets)), succ, length)
        self.seed = ReferenceLine(_join([lanelets[i].centreline() for i in chain]))
        groups: dict = {1: [], -1: []}
        self.ignored = []
        for i, ll in enumerate(lanelets):
            c = ll.centreline()
            s, _ = self.seed.to_frenet(c)
            h = np.diff(c, axis=0)
            hd = np.arctan2(h[:, 1], h[:, 0])
            cos = float(np.mean(np.cos(hd - self.seed.heading(0.5 * (s[1:] + s[:-1])))))
            if cos > 0.5:
                groups[1].append(i)
            elif cos < -0.5:
                groups[-1].append(i)
            else:
                self.ignored.append(int(ll.id))
        self.directions = {}
        for sign, idx in groups.items():
            if not idx:
                continue
            self.directions[sign] = DirectionRoad(
                [lanelets[i] for i in idx], self._edge(idx, succ, length, sign)
            )

    def _edge(self, idx, succ, length, sign):
        """Left bound of the longest chain of leftmost lanelets of one direction."""
        ls = self.lanelets
        leftmost = []
        for i in idx:  # leftmost: most of its left bound is nobody's right bound
            pts = resample_polyline(ls[i].left, 5)
            near = np.zeros(5, bool)
            for k in idx:
                if k != i:
                    near |= _seg_dist(pts, ls[k].right) < _JOIN_TOL
            if near.sum() < 3:
                leftmost.append(i)
        if not leftmost:  # degenerate: the lanelet farthest to the left of the seed
            off = [sign * float(np.mean(self.seed.to_frenet(ls[i].left)[1])) for i in idx]
            leftmost = [idx[int(np.argmax(off))]]
        chain = _longest_chain(leftmost, succ, length)
        return ReferenceLine(_join([ls[i].left for i in chain]))


# ----------------------------------------------------------------------------------------------
# lane geometry for neighbour search

NO_LANE = -(10**9)  # lane number that matches nothing


def _lookup(table, x):
    """d_centre, width (n, J) of each lane of ``table`` at ``x`` (NaN where not covered) and
    the same with the nearest segment of the lane (never NaN)."""
    lane_ids = np.unique(table["lane_id"].to_numpy(np.int64))
    n, J = len(x), len(lane_ids)
    D, W = np.full((n, J), np.nan), np.full((n, J), np.nan)
    Dn, Wn = np.zeros((n, J)), np.zeros((n, J))
    for j, k in enumerate(lane_ids):
        t = table[table["lane_id"] == k].sort_values("s_start", kind="stable")
        a, b = t["s_start"].to_numpy(np.float64), t["s_end"].to_numpy(np.float64)
        dc, w = t["d_centre"].to_numpy(np.float64), t["width"].to_numpy(np.float64)
        i = np.searchsorted(a, x, side="right") - 1
        ic = np.clip(i, 0, len(a) - 1)
        cov = (i >= 0) & (x <= b[ic])
        D[:, j] = np.where(cov, dc[ic], np.nan)
        W[:, j] = np.where(cov, w[ic], np.nan)
        # nearest segment (by arc length) for rows outside the lane's extent
        nxt = np.clip(i + 1, 0, len(a) - 1)
        use_next = (i < 0) | ((x > b[ic]) & (np.abs(a[nxt] - x) < np.abs(x - b[ic])))
        inear = np.where(use_next, nxt, ic)
        Dn[:, j], Wn[:, j] = dc[inear], w[inear]
    return lane_ids, D, W, Dn, Wn


def lane_adjacency(tracks: pd.DataFrame, lane, lanes: pd.DataFrame, lane_width: float = 3.7):
    """Own, left and right lane numbers per row from a lane table.

    Parameters
    ----------
    tracks : canonical table (``recording``, ``x``, ``y`` used).
    lane : (n,) int — the rows' lanes (``<= 0``: unknown).
    lanes : lane table — columns :data:`LANE_TABLE_COLUMNS` (``lanelet_id`` optional) and
        optionally ``recording`` (rows then apply to that recording only).

    Returns
    -------
    lane, left, right : (n,) int. Unknown lanes become the lane present at ``x`` that holds
    ``y`` (``|y - d_centre| <= width / 2``), else the one whose centre is nearest
    (``1 + floor(-y / lane_width)`` where no lane is present).
    The left (right) lane is the lane present at ``x`` whose centre is the nearest to the
    left (right) of the own lane's centre, provided the two are adjacent (centres at most
    half their widths plus 1 m apart); :data:`NO_LANE` where there is none — e.g. right of a
    merging lane's right edge, or beside a lane that has ended.
    """
    lane = np.asarray(lane, np.int64).copy()
    x = tracks["x"].to_numpy(np.float64)
    y = tracks["y"].to_numpy(np.float64)
    rec = tracks["recording"].astype(str).to_numpy()
    left = np.full(len(lane), NO_LANE, np.int64)
    right = np.full(len(lane), NO_LANE, np.int64)
    has_rec = "recording" in lanes.columns
    groups = np.unique(rec) if has_rec else [None]
    for r in groups:
        rows = np.flatnonzero(rec == r) if r is not None else np.arange(len(lane))
        tab = lanes[lanes["recording"].astype(str) == r] if r is not None else lanes
        if not len(rows):
            continue
        if not len(tab):  # no geometry for this recording: the fixed-width rule
            lr = lane[rows]
            unk = lr <= 0
            lr[unk] = 1 + np.floor(-y[rows][unk] / lane_width).astype(np.int64)
            lane[rows] = lr
            left[rows], right[rows] = lr - 1, lr + 1
            continue
        ids, D, W, Dn, Wn = _lookup(tab, x[rows])
        lr = lane[rows]
        unk = lr <= 0
        if unk.any():
            dist = np.abs(D - y[rows][:, None])
            dist = np.where(dist <= 0.5 * W, dist - 1e6, dist)  # lanes holding y come first
            best = np.argmin(np.where(np.isnan(dist), np.inf, dist), axis=1)
            anyc = np.isfinite(dist).any(1)
            fallback = 1 + np.floor(-y[rows] / lane_width).astype(np.int64)
            lr = np.where(unk, np.where(anyc, ids[best], fallback), lr)
        pos = np.searchsorted(ids, lr)
        known = (pos < len(ids)) & (ids[np.clip(pos, 0, len(ids) - 1)] == lr)
        pc = np.clip(pos, 0, len(ids) - 1)
        ar = np.arange(len(rows))
        d0 = np.where(np.isnan(D[ar, pc]), Dn[ar, pc], D[ar, pc])
        w0 = np.where(np.isnan(W[ar, pc]), Wn[ar, pc], W[ar, pc])
        gap = D - d0[:, None]
        adj = np.abs(gap) <= 0.5 * (W + w0[:, None]) + 1.0
        own = np.zeros_like(adj)
        own[ar, pc] = True
        lcand = np.where((gap > 0) & adj & ~own, gap, np.inf)
        rcand = np.where((gap < 0) & adj & ~own, -gap, np.inf)
        li, ri = np.argmin(lcand, axis=1), np.argmin(rcand, axis=1)
        lft = np.where(np.isfinite(lcand[ar, li]), ids[li], NO_LANE)
        rgt = np.where(np.isfinite(rcand[ar, ri]), ids[ri], NO_LANE)
        # lanes not in the table: the fixed rule
        lft = np.where(known, lft, lr - 1)
        rgt = np.where(known, rgt, lr + 1)
        lane[rows], left[rows], right[rows] = lr, lft, rgt
    return lane, left, right
