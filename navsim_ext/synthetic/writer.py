"""OpenScene writers: per-frame log dicts (navsim-interface.md §4.2, including OpenScene's extra keys),
camera JPEGs and merged-LiDAR PCDs, all byte-deterministic."""
from __future__ import annotations

import hashlib
import os
import pickle
from typing import Dict, List, Optional, Sequence

import cv2
import numpy as np

from navsim_ext.common.pcd import write_pcd
from navsim_ext.synthetic.cameras import PinholeCamera

JPEG_QUALITY = 90
PICKLE_PROTOCOL = 4  # readable by Python 3.9 (stock NAVSIM) and stable across 3.x


def hex_token(*parts) -> str:
    """16 lowercase hex characters, a pure function of ``parts`` (nuPlan-like tokens)."""
    return hashlib.sha256(":".join(str(p) for p in parts).encode()).hexdigest()[:16]


def yaw_quaternion(yaw: float) -> np.ndarray:
    """(w, x, y, z) of a rotation by ``yaw`` about +z."""
    return np.array([np.cos(yaw / 2.0), 0.0, 0.0, np.sin(yaw / 2.0)])


def pose_matrix(x: float, y: float, yaw: float) -> np.ndarray:
    m = np.eye(4)
    m[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
    m[0, 3], m[1, 3] = x, y
    return m


def global_to_ego(xy: np.ndarray, ego_pose: Sequence[float]) -> np.ndarray:
    """``(n, 2)`` global points -> ego frame of ``ego_pose`` (x, y, yaw)."""
    c, s = np.cos(ego_pose[2]), np.sin(ego_pose[2])
    d = np.asarray(xy, dtype=np.float64) - np.asarray(ego_pose[:2])
    return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=1)


def frame_dict(*, token: str, timestamp_us: int, log_name: str, log_token: str, scene_token: str, scene_name: str,
               map_location: str, frame_idx: int, roadblock_ids: List[str], traffic_lights, driving_command: np.ndarray,
               ego_pose: Sequence[float], ego_dynamic_state: Sequence[float], yaw_rate: float,
               cams: Dict[str, dict], lidar_path: str, anns: dict, prev_token: Optional[str],
               next_token: Optional[str]) -> dict:
    """One OpenScene frame dict; keys in the order OpenScene writes the ones NAVSIM reads."""
    x, y, yaw = (float(v) for v in ego_pose)
    quat = yaw_quaternion(yaw)
    vx, vy, ax, ay = (float(v) for v in ego_dynamic_state)
    ego2global = pose_matrix(x, y, yaw)
    return {
        "token": token, "frame_idx": frame_idx, "timestamp": int(timestamp_us), "log_name": log_name,
        "log_token": log_token, "scene_name": scene_name, "scene_token": scene_token,
        "map_location": map_location, "vehicle_name": "synthetic-pacifica",
        "roadblock_ids": list(roadblock_ids), "traffic_lights": [(str(a), bool(b)) for a, b in traffic_lights],
        "driving_command": np.asarray(driving_command, dtype=np.int64),
        "ego2global_translation": np.array([x, y, 0.0]), "ego2global_rotation": quat,
        "ego2global": ego2global, "ego_dynamic_state": [vx, vy, ax, ay],
        "can_bus": np.array([x, y, 0.0, *quat, ax, ay, 0.0, vx, vy, 0.0, 0.0, 0.0, float(yaw_rate), 0.0, 0.0]),
        "lidar2ego_translation": np.zeros(3), "lidar2ego_rotation": np.array([1.0, 0.0, 0.0, 0.0]),
        "lidar2ego": np.eye(4), "lidar2global": ego2global.copy(),
        "lidar_path": lidar_path, "cams": cams, "anns": anns,
        "sample_prev": prev_token, "sample_next": next_token,
    }


def annotations(boxes_global: np.ndarray, velocities_global: np.ndarray, names: Sequence[str],
                track_tokens: Sequence[str], instance_tokens: Sequence[str], ego_pose: Sequence[float]) -> dict:
    """``anns`` dict in the ego frame as OpenScene builds it (heading = global yaw - ego yaw, not wrapped)."""
    n = len(boxes_global)
    boxes = np.zeros((n, 7), dtype=np.float32)
    vel = np.zeros((n, 3), dtype=np.float32)
    if n:
        boxes[:, :2] = global_to_ego(boxes_global[:, :2], ego_pose)
        boxes[:, 2:6] = boxes_global[:, 2:6]
        boxes[:, 6] = boxes_global[:, 6] - ego_pose[2]
        c, s = np.cos(ego_pose[2]), np.sin(ego_pose[2])
        vel[:, 0] = c * velocities_global[:, 0] + s * velocities_global[:, 1]
        vel[:, 1] = -s * velocities_global[:, 0] + c * velocities_global[:, 1]
    return {"gt_boxes": boxes, "gt_names": np.array(list(names), dtype="<U16"), "gt_velocity_3d": vel,
            "instance_tokens": list(instance_tokens), "track_tokens": list(track_tokens)}


def write_jpeg(path: str, image_bgr: np.ndarray) -> None:
    ok, buf = cv2.imencode(".jpg", image_bgr, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY, cv2.IMWRITE_JPEG_OPTIMIZE, 0])
    if not ok:
        raise RuntimeError(f"JPEG encoding failed for {path}")
    with open(path, "wb") as f:
        f.write(buf.tobytes())


def camera_entries(rig: List[PinholeCamera], log_name: str, token: str) -> Dict[str, dict]:
    return {cam.name: cam.log_dict(f"{log_name}/{cam.name}/{token}.jpg") for cam in rig}


def write_sensors(blob_root: str, log_name: str, token: str, images: Dict[str, np.ndarray],
                  cloud: Optional[np.ndarray]) -> None:
    """Write ``<blob_root>/<log>/<CAM>/<token>.jpg`` and ``<blob_root>/<log>/MergedPointCloud/<token>.pcd``."""
    for name, img in images.items():
        folder = os.path.join(blob_root, log_name, name)
        os.makedirs(folder, exist_ok=True)
        write_jpeg(os.path.join(folder, token + ".jpg"), img)
    if cloud is not None:
        write_pcd(os.path.join(blob_root, log_name, "MergedPointCloud", token + ".pcd"), cloud)


def write_log(log_root: str, log_name: str, frames: List[dict]) -> str:
    os.makedirs(log_root, exist_ok=True)
    path = os.path.join(log_root, log_name + ".pkl")
    with open(path, "wb") as f:
        pickle.dump(frames, f, protocol=PICKLE_PROTOCOL)
    return path
