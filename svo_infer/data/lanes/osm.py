"""Lanelet2 ``.osm`` maps: reading (lanelet2 or the standard library), writing, and the UTM
projection of lanelet2's ``UtmProjector``."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from svo_infer.data.lanes.geometry import Lanelet, orient_lanelet
from svo_infer.data.schema import DataError

_SKIP_SUBTYPES = {"crosswalk", "walkway", "stairs", "bicycle_lane"}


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
    following = _routing_successors(lmap)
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
        L0 = L[0].copy()
        L, R = orient_lanelet(L, R)
        # the graph's successors hold for lanelet2's orientation only
        nxt = following.get(int(ll.id)) if np.array_equal(L[0], L0) else None
        out.append(Lanelet(int(ll.id), L, R, attrs.get("subtype", "road"), attrs, nxt))
    out.sort(key=lambda a: a.id)
    return out, skipped, [str(e) for e in errors]


def _routing_successors(lmap) -> dict:
    """lanelet id -> ids of the lanelets following it in lanelet2's routing graph (German
    vehicle traffic rules); empty when the graph cannot be built."""
    try:
        import lanelet2

        rules = lanelet2.traffic_rules.create(
            lanelet2.traffic_rules.Locations.Germany,
            lanelet2.traffic_rules.Participants.Vehicle,
        )
        graph = lanelet2.routing.RoutingGraph(lmap, rules)
        return {int(ll.id): [int(f.id) for f in graph.following(ll)] for ll in lmap.laneletLayer}
    except Exception:  # no routing module, or a map the graph refuses: the geometry decides
        return {}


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

