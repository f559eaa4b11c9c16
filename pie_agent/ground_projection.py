"""Camera colours projected onto the ground plane, on the LiDAR histogram's BEV grid (inverse perspective
mapping) - an optional extra input of the LiDAR branch (``PIEConfig.ground_projection``), not in the paper.

Why: Transfuser-style fusion has to learn the camera-to-BEV lift through attention over a few pooled tokens, and the
BEV head's road edges come out blurred (drivable IoU 0.88, docs/pie_agent.md), which is what the candidate re-ranker
fails on. The cameras' calibration is known, so where the ground is flat the lift is geometry, not learning: each
BEV cell is a point on the plane ``z = ground_height`` of the ego frame, and its colour is read from the camera
that sees it closest to its optical axis. Cells no camera sees are 0 with a 0 visibility channel. What stands above
the ground (vehicles, poles) is smeared away from the camera, as in any IPM; the LiDAR channel shows those.

Layout (:func:`ground_feature`): (4, R, R) uint8 - the image's three channels, then visibility (255 seen, 0 not);
rows = x bins and columns = y bins over [-bev_radius, bev_radius], exactly as
:func:`pie_agent.features.lidar_bev_histogram`.
"""
from __future__ import annotations

from collections import OrderedDict
from typing import Sequence, Tuple

import cv2
import numpy as np

GROUND_KEY = "ground_feature"  # the feature-dict key of the projection
GROUND_CHANNELS = 4  # the image's three channels, then visibility
NEAR_PLANE_M = 0.5  # ground points closer to a camera's image plane than this are not sampled
_MAP_CACHE: "OrderedDict[bytes, Tuple[np.ndarray, np.ndarray]]" = OrderedDict()
_MAP_CACHE_SIZE = 8  # calibrations are fixed per vehicle; a few entries cover a dataset


def ground_points(resolution: int, radius: float, ground_height: float = 0.0) -> np.ndarray:
    """(R, R, 3) float64 ego-frame centres of the BEV cells on the ground plane (rows = x, columns = y)."""
    centres = -radius + (np.arange(resolution) + 0.5) * (2.0 * radius / resolution)
    x, y = np.meshgrid(centres, centres, indexing="ij")
    return np.stack([x, y, np.full_like(x, ground_height)], axis=-1)


def camera_sampling_map(points: np.ndarray, rotation: np.ndarray, translation: np.ndarray, intrinsics: np.ndarray,
                        distortion: np.ndarray, image_size: Tuple[int, int]) -> Tuple[np.ndarray, np.ndarray]:
    """Where one camera sees each ground point.

    points (R, R, 3) ego frame; rotation (3, 3) camera -> ego and translation (3,) (NAVSIM's ``sensor2lidar_*``);
    intrinsics (3, 3); distortion (5,) OpenCV k1 k2 p1 p2 k3; image_size (width, height).
    Returns pixel coordinates (R, R, 2) float32 for ``cv2.remap`` and a score (R, R) float64: the cosine between the
    ray and the optical axis where the point is in front of the camera and inside the image, -inf elsewhere.
    """
    width, height = image_size
    rotation = np.asarray(rotation, dtype=np.float64)
    cam = (points.reshape(-1, 3) - np.asarray(translation, dtype=np.float64)) @ rotation  # ego -> camera (OpenCV)
    depth = cam[:, 2]
    in_front = depth > NEAR_PLANE_M
    # visibility from the undistorted pinhole projection: distortion polynomials fold far off-axis points back
    # into the image, so they would otherwise be sampled at a wrong place
    k = np.asarray(intrinsics, dtype=np.float64)
    safe = np.where(in_front, depth, 1.0)
    u0 = k[0, 0] * cam[:, 0] / safe + k[0, 2]
    v0 = k[1, 1] * cam[:, 1] / safe + k[1, 2]
    inside = in_front & (u0 >= 0) & (u0 <= width - 1) & (v0 >= 0) & (v0 <= height - 1)
    pixels = np.stack([u0, v0], axis=-1)
    dist = np.zeros(5) if distortion is None else np.asarray(distortion, dtype=np.float64).reshape(-1)
    if np.any(dist != 0) and inside.any():
        projected, _ = cv2.projectPoints(cam[inside][:, None, :], np.zeros(3), np.zeros(3), k, dist)
        pixels[inside] = projected.reshape(-1, 2)
    score = np.where(inside, depth / np.maximum(np.linalg.norm(cam, axis=1), 1e-9), -np.inf)
    shape = points.shape[:2]
    return np.where(inside[:, None], pixels, -1.0).astype(np.float32).reshape(*shape, 2), score.reshape(shape)


def _calibration_key(cameras: Sequence, resolution: int, radius: float, ground_height: float) -> bytes:
    parts = [np.asarray([resolution, radius, ground_height], dtype=np.float64).tobytes()]
    for camera in cameras:
        parts.append(np.asarray(camera.image.shape[:2], dtype=np.int64).tobytes())
        for field in (camera.sensor2lidar_rotation, camera.sensor2lidar_translation, camera.intrinsics,
                      camera.distortion):
            parts.append(b"-" if field is None else np.asarray(field, dtype=np.float64).tobytes())
    return b"|".join(parts)


def sampling_maps(cameras: Sequence, resolution: int, radius: float,
                  ground_height: float = 0.0) -> Tuple[np.ndarray, np.ndarray]:
    """Per camera pixel maps (C, R, R, 2) float32 and the index (R, R) int of the camera chosen for each cell
    (-1: no camera sees it). ``cameras`` are NAVSIM ``Camera`` objects with image and calibration. Cached per
    calibration, so a dataset pays for it once."""
    for camera in cameras:
        missing = [name for name in ("image", "sensor2lidar_rotation", "sensor2lidar_translation", "intrinsics")
                   if getattr(camera, name, None) is None]
        if missing:
            raise ValueError(f"ground projection: a camera lacks {missing}; the sensor config must load the "
                             "image and its calibration")
    key = _calibration_key(cameras, resolution, radius, ground_height)
    if key in _MAP_CACHE:
        _MAP_CACHE.move_to_end(key)
        return _MAP_CACHE[key]
    points = ground_points(resolution, radius, ground_height)
    maps, scores = [], []
    for camera in cameras:
        height, width = camera.image.shape[:2]
        pixel_map, score = camera_sampling_map(points, camera.sensor2lidar_rotation, camera.sensor2lidar_translation,
                                               camera.intrinsics, camera.distortion, (width, height))
        maps.append(pixel_map)
        scores.append(score)
    scores = np.stack(scores)
    chosen = np.where(np.isfinite(scores.max(axis=0)), scores.argmax(axis=0), -1)
    result = (np.stack(maps), chosen)
    _MAP_CACHE[key] = result
    if len(_MAP_CACHE) > _MAP_CACHE_SIZE:
        _MAP_CACHE.popitem(last=False)
    return result


def ground_feature(cameras: Sequence, resolution: int, radius: float, ground_height: float = 0.0) -> np.ndarray:
    """NAVSIM ``Camera`` objects (image (H, W, 3) uint8 + calibration) -> (4, R, R) uint8 ground projection."""
    maps, chosen = sampling_maps(cameras, resolution, radius, ground_height)
    out = np.zeros((resolution, resolution, 3), dtype=np.uint8)
    for index, camera in enumerate(cameras):
        mask = chosen == index
        if not mask.any():
            continue
        sampled = cv2.remap(np.ascontiguousarray(camera.image, dtype=np.uint8), maps[index][..., 0],
                            maps[index][..., 1], interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        out[mask] = sampled[mask]
    visible = np.where(chosen >= 0, 255, 0).astype(np.uint8)
    return np.concatenate([out.transpose(2, 0, 1), visible[None]], axis=0)


__all__ = ["ground_points", "camera_sampling_map", "sampling_maps", "ground_feature", "GROUND_KEY", "GROUND_CHANNELS",
           "NEAR_PLANE_M"]
