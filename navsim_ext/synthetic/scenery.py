"""What the sensors see of the map: ground polygons (asphalt, sidewalks, carpark, paint) tessellated
into small pieces, and traffic-light poles/heads as boxes. Built once per map location."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, List

import numpy as np
import shapely
from shapely.geometry import Polygon
from shapely.ops import unary_union

from navsim_ext.maps.geometry import arc_length, offset, resample
from navsim_ext.maps.queries import VectorMapAPI
from navsim_ext.maps.vector_map import CARPARK_AREA, CROSSWALK, INTERSECTION, LANE, STOP_LINE, WALKWAYS

# layer name -> BGR colour, in painting order (later layers are painted over earlier ones)
# Each layer is filled with one cv2.fillPoly call, which XORs overlapping polygons: a layer's pieces must
# not overlap (walkways are merged first; junction cells and lane quads are separate layers).
GROUND_COLORS = {
    "walkway": (150, 156, 160), "carpark": (82, 84, 88), "junction": (72, 72, 74), "asphalt": (72, 72, 74),
    "crosswalk": (225, 225, 225),
    "marking_white": (215, 215, 215), "marking_yellow": (40, 190, 225), "stop_line": (235, 235, 235),
}
CELL_M = 3.0
MARK_W = 0.15


@dataclass
class GroundLayer:
    name: str
    polygons: np.ndarray  # (P, K, 2) global vertices; shorter polygons repeat their last vertex
    centers: np.ndarray  # (P, 2)
    radii: np.ndarray  # (P,) max vertex distance from the centre


@dataclass
class Scenery:
    layers: List[GroundLayer]
    light_boxes: np.ndarray  # (L, 7) pole+head boxes: x, y, z, length, width, height, heading (global)
    light_ids: List[str]  # (L,) light id per box ("" for poles)


def _pack(name: str, polys: List[np.ndarray]) -> GroundLayer:
    polys = [np.asarray(p, dtype=np.float64) for p in polys if len(p) >= 3]
    if not polys:
        return GroundLayer(name, np.zeros((0, 3, 2)), np.zeros((0, 2)), np.zeros(0))
    k = max(len(p) for p in polys)
    # padding with the last vertex adds no area, and lets every layer be one (P, K, 2) array
    packed = np.stack([np.concatenate([p, np.repeat(p[-1:], k - len(p), axis=0)]) for p in polys])
    centers = np.array([p.mean(axis=0) for p in polys])
    radii = np.max(np.linalg.norm(packed - centers[:, None], axis=2), axis=1)
    return GroundLayer(name, packed, centers, radii)


def _cells(poly: Polygon, cell: float = CELL_M) -> List[np.ndarray]:
    """Cut a polygon along a square grid so no piece spans far (pieces crossing the camera plane stay small)."""
    x0, y0, x1, y1 = poly.bounds
    xs = np.arange(np.floor(x0 / cell) * cell, x1, cell)
    ys = np.arange(np.floor(y0 / cell) * cell, y1, cell)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    grid = shapely.box(gx.ravel(), gy.ravel(), gx.ravel() + cell, gy.ravel() + cell)
    poly = shapely.Polygon(poly)  # a private copy we may prepare (speeds up the many tests below)
    shapely.prepare(poly)
    grid = grid[shapely.intersects(poly, grid)]
    pieces = shapely.get_parts(shapely.intersection(poly, grid))
    pieces = pieces[(shapely.get_type_id(pieces) == 3)]
    pieces = pieces[shapely.area(pieces) > 1e-3]
    return [np.asarray(shapely.get_coordinates(shapely.get_exterior_ring(p)))[:-1] for p in pieces]


def _strip_quads(line: np.ndarray, width: float, dash: float = 0.0, gap: float = 0.0) -> List[np.ndarray]:
    """Quads of a painted line along ``line`` (solid, or dashes of ``dash`` m every ``dash + gap`` m)."""
    pts = resample(line, 1.5)
    left, right = offset(pts, width / 2.0), offset(pts, -width / 2.0)
    s = arc_length(pts)
    quads = []
    for i in range(len(pts) - 1):
        if dash > 0 and ((s[i] + s[i + 1]) / 2.0) % (dash + gap) > dash:
            continue
        quads.append(np.array([left[i], left[i + 1], right[i + 1], right[i]]))
    return quads


def _lane_quads(lane) -> List[np.ndarray]:
    lb, rb = lane.left_boundary, lane.right_boundary
    n = min(len(lb), len(rb))
    return [np.array([lb[i], lb[i + 1], rb[i + 1], rb[i]]) for i in range(n - 1)]


def _zebra(area) -> List[np.ndarray]:
    poly = area.polygon
    edges = [(poly[i], poly[(i + 1) % len(poly)]) for i in range(len(poly))]
    long_edge = max(edges, key=lambda e: np.linalg.norm(e[1] - e[0]))
    short_len = min(np.linalg.norm(e[1] - e[0]) for e in edges)
    a, b = long_edge
    d = (b - a) / np.linalg.norm(b - a)
    n = np.array([-d[1], d[0]])
    if np.dot(poly.mean(axis=0) - a, n) < 0:
        n = -n
    stripes = []
    for t in np.arange(0.3, np.linalg.norm(b - a) - 0.3, 1.0):
        p = a + d * t
        stripes.append(np.array([p, p + d * 0.5, p + d * 0.5 + n * short_len, p + n * short_len]))
    return stripes


def build_scenery(api: VectorMapAPI) -> Scenery:
    vmap = api.vector_map
    layers: Dict[str, List[np.ndarray]] = {k: [] for k in GROUND_COLORS}
    walkways = unary_union([a.shape for a in vmap.areas.values() if a.layer == WALKWAYS])
    for part in getattr(walkways, "geoms", [walkways]):
        if isinstance(part, Polygon) and not part.is_empty:
            layers["walkway"] += _cells(part)
    for area in vmap.areas.values():
        if area.layer == CARPARK_AREA:
            layers["carpark"] += _cells(area.shape)
        elif area.layer == INTERSECTION:
            # the junction polygon is the hull of its connectors, so connector quads need no painting
            layers["junction"] += _cells(area.shape)
        elif area.layer == CROSSWALK:
            layers["crosswalk"] += _zebra(area)
        elif area.layer == STOP_LINE:
            layers["stop_line"] += _cells(area.shape, 1.5)
    for lane in sorted(vmap.lanes.values(), key=lambda l: l.id):
        if lane.layer != LANE:
            continue
        layers["asphalt"] += _lane_quads(lane)
        if lane.left_neighbor_id is not None:
            layers["marking_white"] += _strip_quads(lane.left_boundary, MARK_W, dash=3.0, gap=6.0)
        else:
            layers["marking_yellow"] += _strip_quads(lane.left_boundary, MARK_W)
        if lane.right_neighbor_id is None:
            layers["marking_white"] += _strip_quads(lane.right_boundary, MARK_W)
    boxes, ids = [], []
    for tl in sorted(vmap.traffic_lights.values(), key=lambda t: t.id):
        x, y = tl.position
        boxes.append((x, y, 2.25, 0.2, 0.2, 4.5, tl.heading))
        ids.append("")
        boxes.append((x, y, 4.4, 0.35, 0.45, 1.1, tl.heading))
        ids.append(tl.id)
    return Scenery([_pack(k, v) for k, v in layers.items()], np.array(boxes, dtype=np.float64).reshape(-1, 7), ids)


_SCENERY: Dict[int, Scenery] = {}


def scenery_for(api: VectorMapAPI) -> Scenery:
    """Cached :func:`build_scenery` per map object."""
    if id(api) not in _SCENERY:
        _SCENERY[id(api)] = build_scenery(api)
    return _SCENERY[id(api)]
