"""Pedestrian placement helpers: sidewalk offsets, walking paths, and a pedestrian crossing the ego's path
(on a crosswalk at junctions, jay-walking elsewhere), timed to meet the ego inside the scene."""
from __future__ import annotations

from typing import Optional

import numpy as np

from navsim_ext.maps.geometry import arc_length, headings
from navsim_ext.maps.queries import VectorMapAPI
from navsim_ext.synthetic.actors import make_pedestrian
from navsim_ext.synthetic.paths import Path
from navsim_ext.synthetic.traffic import Agent


def right_edge_offset(api: VectorMapAPI, lane, lane_w: float) -> float:
    """Lateral offset (negative) of the road's right edge from the centre line of ``lane``."""
    n = 0
    while lane.right_neighbor_id:
        lane = api.get_lane(lane.right_neighbor_id)
        n += 1
    return -(n + 0.5) * lane_w - 0.3


def offset_samples(path: Path, s: np.ndarray, lateral: float) -> np.ndarray:
    p = path.pose(s)
    return p[:, :2] + lateral * np.stack([-np.sin(p[:, 2]), np.cos(p[:, 2])], axis=1)


def walk_path(points: np.ndarray) -> Path:
    pts = np.asarray(points, dtype=np.float64)
    s = arc_length(pts)
    h = np.unwrap(headings(pts))
    return Path(pts, s, h, np.zeros(len(s)), np.full(len(s), 1.5), [], [])


def crossing_pedestrian(api, site, ego_path: Path, s_now: float, conn_s, right_edge: float, lane_w: float,
                         rng, track_id: int, now_s: float, ego_speed: float = 8.0) -> Optional[Agent]:
    """A pedestrian crossing the ego's path: on a crosswalk at junctions, jay-walking elsewhere.

    ``ego_speed`` (m/s) estimates when the ego gets there; the pedestrian starts walking early enough for the ego
    to see it coming and yield with a comfortable stop (a late estimate would make it step out in front)."""
    if site["kind"].startswith("intersection") and conn_s is not None:
        cws = [api.get_map_object(c, "CROSSWALK") for c in site.get("crosswalk_ids", [])]
        best, best_d = None, np.inf
        for cw in cws:
            s_c, lat = ego_path.project(cw.polygon.mean(axis=0)[None], conn_s - 10.0, conn_s + 60.0)
            if abs(lat[0]) < 4.0 and s_c[0] > conn_s - 8.0 and s_c[0] - conn_s < best_d:
                best, best_d = cw, s_c[0] - conn_s
        if best is None:
            return None
        poly = best.polygon
        # crosswalk long axis: mid points of the two short edges
        edges = [(poly[i], poly[(i + 1) % 4]) for i in range(4)]
        short = sorted(edges, key=lambda e: np.linalg.norm(e[1] - e[0]))[:2]
        a, b = (short[0][0] + short[0][1]) / 2, (short[1][0] + short[1][1]) / 2
        d = (b - a) / np.linalg.norm(b - a)
        a, b = a - d * 1.0, b + d * 1.0
        if rng.random() < 0.5:
            a, b = b, a
        s_cross = conn_s + best_d
    else:
        s_cross = s_now + float(rng.uniform(25.0, 50.0))
        if s_cross > ego_path.length - 5:
            return None
        p = ego_path.pose(s_cross)
        n = np.array([-np.sin(p[2]), np.cos(p[2])])
        a = p[:2] + n * (right_edge - 1.5)
        b = p[:2] + n * (left_road_extent(api, p[:2], n) + 1.8)
        if rng.random() < 0.4:
            a, b = b, a
    walk = walk_path(np.linspace(a, b, 20))
    speed = float(rng.uniform(1.1, 1.6))
    # reach the ego's path about when the ego would, +/- a few seconds
    eta = now_s + max(s_cross - s_now, 0.0) / max(ego_speed, 1.0)
    t_start = max(0.0, eta - walk.length / (2.0 * speed) + float(rng.uniform(-2.0, 1.0)))
    return make_pedestrian(track_id, "crossing", walk, rng, start_time=t_start, speed=speed)


def left_road_extent(api: VectorMapAPI, origin: np.ndarray, normal: np.ndarray) -> float:
    """Distance from ``origin`` along ``normal`` to the far edge of the drivable road (medians < 2 m bridged)."""
    last, gap = 0.0, 0.0
    for d in np.arange(0.0, 30.0, 0.5):
        if api.is_in_layer(origin + normal * d, "ROADBLOCK"):
            last, gap = d, 0.0
        else:
            gap += 0.5
            if gap > 2.0:
                break
    return last
