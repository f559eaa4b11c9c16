"""Merged LiDAR cloud by ray casting from a roof sensor against the ground plane (z = 0) and 3D boxes.

Output layout is NAVSIM's ``(6, N)`` float32: x, y, z (ego frame), intensity, ring, lidar_id. Rays are
a ring x azimuth grid; a box only tests the azimuth columns it subtends (slab method in the box frame).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

SENSOR_POSITION = np.array([1.0, 0.0, 1.95])  # roof, ego frame
MAX_RANGE_M = 80.0
INTENSITY_BY_NAME = {"vehicle": 35.0, "pedestrian": 20.0, "bicycle": 25.0, "traffic_cone": 90.0, "barrier": 70.0,
                     "czone_sign": 80.0, "generic_object": 30.0, "scenery": 40.0}


@dataclass(frozen=True)
class LidarPattern:
    rings: int = 32
    azimuths: int = 1024
    min_elevation_deg: float = -25.0
    max_elevation_deg: float = 10.0

    def directions(self) -> np.ndarray:
        """Unit ray directions ``(rings, azimuths, 3)``; azimuth 0 = +x, counter-clockwise."""
        el = np.deg2rad(np.linspace(self.min_elevation_deg, self.max_elevation_deg, self.rings))
        az = (np.arange(self.azimuths) + 0.5) * (2 * np.pi / self.azimuths) - np.pi
        ce, se = np.cos(el)[:, None], np.sin(el)[:, None]
        return np.stack([ce * np.cos(az)[None], ce * np.sin(az)[None], np.broadcast_to(se, (self.rings, self.azimuths))], axis=-1)


def _slab(origin_local: np.ndarray, dirs_local: np.ndarray, half: np.ndarray) -> np.ndarray:
    """Entry distance ``(R,)`` of rays into an axis-aligned box centred at 0 (inf when missed)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / dirs_local
        t1 = (-half - origin_local) * inv
        t2 = (half - origin_local) * inv
    t_near = np.nanmax(np.minimum(t1, t2), axis=1)
    t_far = np.nanmin(np.maximum(t1, t2), axis=1)
    hit = (t_far >= t_near) & (t_far > 0) & (t_near > 0)
    return np.where(hit, t_near, np.inf)


def cast_lidar(boxes: np.ndarray, names: Sequence[str], pattern: LidarPattern = LidarPattern(),
               sensor: np.ndarray = SENSOR_POSITION, max_range: float = MAX_RANGE_M) -> np.ndarray:
    """Cloud ``(6, N)`` float32 for ``(n, 7)`` ego-frame boxes [x, y, z, l, w, h, yaw] (z = box centre)."""
    dirs = pattern.directions()
    rings, n_az = dirs.shape[:2]
    t_best = np.full((rings, n_az), np.inf)
    intensity = np.zeros((rings, n_az))
    down = dirs[..., 2] < -1e-6
    t_ground = np.where(down, -sensor[2] / np.where(down, dirs[..., 2], -1.0), np.inf)
    t_best[:] = t_ground
    intensity[:] = 8.0
    az_step = 2 * np.pi / n_az
    for i in range(len(boxes)):
        x, y, z, length, width, height, yaw = boxes[i]
        rel = np.array([x, y]) - sensor[:2]
        dist = float(np.hypot(*rel))
        radius = 0.5 * float(np.hypot(length, width))
        if dist - radius > max_range:
            continue
        center_az = float(np.arctan2(rel[1], rel[0]))
        half_span = np.pi if dist <= radius + 0.05 else float(np.arcsin(min(radius / dist, 1.0)))
        lo = int(np.floor((center_az - half_span + np.pi) / az_step)) - 1
        hi = int(np.ceil((center_az + half_span + np.pi) / az_step)) + 1
        cols = np.arange(lo, hi + 1) % n_az
        if half_span >= np.pi - 1e-9:
            cols = np.arange(n_az)
        cols = np.unique(cols)
        d = dirs[:, cols].reshape(-1, 3)
        c, s = np.cos(yaw), np.sin(yaw)
        rot_t = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])  # world -> box
        o_local = rot_t @ (sensor - np.array([x, y, z]))
        t = _slab(o_local[None], d @ rot_t.T, np.array([length, width, height]) / 2.0).reshape(rings, len(cols))
        sub = t_best[:, cols]
        better = t < sub
        sub = np.where(better, t, sub)
        t_best[:, cols] = sub
        inten = intensity[:, cols]
        inten[better] = INTENSITY_BY_NAME.get(names[i], 30.0)
        intensity[:, cols] = inten
    valid = np.isfinite(t_best) & (t_best <= max_range)
    pts = sensor + dirs * np.where(valid, t_best, 0.0)[..., None]
    ring_idx = np.broadcast_to(np.arange(rings)[:, None], (rings, n_az))
    out = np.stack([pts[..., 0][valid], pts[..., 1][valid], pts[..., 2][valid], intensity[valid],
                    ring_idx[valid].astype(np.float64), np.zeros(int(valid.sum()))], axis=0)
    return out.astype(np.float32)
