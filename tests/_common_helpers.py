"""Hand-made OpenScene-format dataset for tests (navsim-interface.md §4.1-4.2); shared with other test files.

Ego motion is a closed-form constant-speed, constant-yaw-rate arc per log, so tests can hand-compute every
ego-frame transform: ``k`` frames after a frame, the ego is at ``((v/w) sin(w k dt), (v/w)(1 - cos(w k dt)))``
with relative heading ``w k dt`` in that frame's ego frame.
"""
from __future__ import annotations

import pathlib
import pickle
from typing import Any, Dict, List

import numpy as np

CAMERA_CHANNELS = ("CAM_F0", "CAM_L0", "CAM_L1", "CAM_L2", "CAM_R0", "CAM_R1", "CAM_R2", "CAM_B0")
CAMERA_YAWS = (0.0, 0.9, 1.6, 2.4, -0.9, -1.6, -2.4, np.pi)  # viewing direction per channel [rad]
FRAME_DT = 0.5  # [s] 2 Hz key frames
NO_ROUTE_PERIOD = 7  # every frame with index % 7 == 6 has empty roadblock_ids
NUM_AGENTS = 3


def yaw_quaternion(yaw: float) -> np.ndarray:
    """(w, x, y, z) of a rotation by ``yaw`` about +z."""
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def arc_pose(motion: Dict[str, float], time: float) -> np.ndarray:
    """Global (x, y, heading) at ``time`` on the log's constant speed / yaw-rate arc."""
    v, w, h0 = motion["speed"], motion["yaw_rate"], motion["heading0"]
    x = motion["x0"] + (v / w) * (np.sin(h0 + w * time) - np.sin(h0))
    y = motion["y0"] - (v / w) * (np.cos(h0 + w * time) - np.cos(h0))
    return np.array([x, y, h0 + w * time])


def _rot_z(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _write_jpeg(path: pathlib.Path, image: np.ndarray) -> None:
    import cv2

    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), image[:, :, ::-1]):  # RGB -> BGR for OpenCV
        raise OSError(f"could not write {path}")


def _annotations(pose: np.ndarray, agents: List[Dict[str, Any]]) -> Dict[str, Any]:
    """Boxes of fixed-velocity agents expressed in the ego frame, the way OpenScene wrote ``anns``."""
    rot_inv = _rot_z(pose[2]).T[:2, :2]
    boxes, velocities = [], []
    for agent in agents:
        centre = rot_inv @ (agent["xy"] - pose[:2])
        boxes.append([centre[0], centre[1], 0.8, 4.5, 2.0, 1.6, agent["heading"] - pose[2]])  # yaw not wrapped
        velocities.append(list(rot_inv @ agent["velocity"]) + [0.0])
    return {
        "gt_boxes": np.array(boxes, dtype=np.float32).reshape(-1, 7),
        "gt_names": np.array([a["name"] for a in agents]),
        "gt_velocity_3d": np.array(velocities, dtype=np.float32).reshape(-1, 3),
        "instance_tokens": [a["instance_token"] for a in agents],
        "track_tokens": [a["track_token"] for a in agents],
    }


def make_openscene_dataset(
    root: pathlib.Path,
    split: str = "mini",
    num_logs: int = 2,
    frames_per_log: int = 20,
    with_sensors: bool = True,
    image_size=(64, 128),
    seed: int = 0,
) -> dict:
    """Write ``navsim_logs/<split>/<log>.pkl`` (+ JPEGs and .pcd under ``sensor_blobs/<split>``) under ``root``.

    Returns ``data_path``, ``sensor_path``, ``log_names``, ``frames`` ({log: [frame dicts]}, exactly what was
    pickled), ``motion`` ({log: arc parameters, see :func:`arc_pose`}), ``no_route_indices`` ({log: [frame
    indices with empty roadblock_ids]}), ``lidar_points`` ({lidar_path: (6, N) float32}) and ``images``
    ({data_path: (H, W, 3) uint8 RGB as written, before JPEG compression}).
    """
    root = pathlib.Path(root)
    rng = np.random.default_rng(seed)
    data_path = root / "navsim_logs" / split
    sensor_path = root / "sensor_blobs" / split
    data_path.mkdir(parents=True, exist_ok=True)
    sensor_path.mkdir(parents=True, exist_ok=True)
    height, width = image_size
    result: Dict[str, Any] = {
        "data_path": data_path,
        "sensor_path": sensor_path,
        "log_names": [],
        "frames": {},
        "motion": {},
        "no_route_indices": {},
        "lidar_points": {},
        "images": {},
    }
    used_tokens = set()

    def new_token(length: int = 16) -> str:
        while True:
            token = "".join(rng.choice(list("0123456789abcdef"), size=length))
            if token not in used_tokens:
                used_tokens.add(token)
                return token

    for log_index in range(num_logs):
        log_name = f"2021.06.{log_index + 10:02d}.12.00.00_veh-{log_index:02d}_{log_index:05d}_{log_index + 1:05d}"
        turn = 1.0 if log_index % 2 == 0 else -1.0  # left turns on even logs, right turns on odd ones
        motion = {
            "speed": float(rng.uniform(4.0, 10.0)),
            "yaw_rate": float(turn * rng.uniform(0.15, 0.25)),
            "heading0": float(turn * rng.uniform(2.6, 2.8)),  # heading crosses +-pi between 1.3 s and 3.7 s
            "x0": float(rng.uniform(-500.0, 500.0)),
            "y0": float(rng.uniform(-500.0, 500.0)),
            "dt": FRAME_DT,
        }
        agents = [
            {
                "xy": np.array([motion["x0"], motion["y0"]]) + rng.uniform(-30.0, 30.0, size=2),
                "heading": float(rng.uniform(-np.pi, np.pi)),
                "velocity": rng.uniform(-3.0, 3.0, size=2),
                "name": ("vehicle", "pedestrian", "bicycle")[i % 3],
                "instance_token": new_token(),
                "track_token": new_token(),
            }
            for i in range(NUM_AGENTS)
        ]
        scene_token = new_token()
        command = [1, 0, 0, 0] if motion["yaw_rate"] > 0 else [0, 0, 1, 0]
        frames = []
        timestamp0 = 1_623_000_000_000_000 + log_index * 10_000_000_000
        for k in range(frames_per_log):
            time = k * FRAME_DT
            pose = arc_pose(motion, time)
            token = new_token()
            lidar_path = f"{log_name}/MergedPointCloud/{token}.pcd"
            cams = {}
            for channel, cam_yaw in zip(CAMERA_CHANNELS, CAMERA_YAWS):
                cams[channel] = {
                    "data_path": f"{log_name}/{channel}/{token}.jpg",
                    "sensor2lidar_rotation": _rot_z(cam_yaw),
                    "sensor2lidar_translation": np.array([1.5 * np.cos(cam_yaw), 0.5 * np.sin(cam_yaw), 1.6]),
                    "cam_intrinsic": np.array([[100.0, 0.0, width / 2], [0.0, 100.0, height / 2], [0.0, 0.0, 1.0]]),
                    "distortion": np.array([-0.3, 0.1, 0.0, 0.0, 0.0]),
                }
            frame = {
                "token": token,
                "timestamp": timestamp0 + k * int(FRAME_DT * 1e6),
                "log_name": log_name,
                "log_token": f"logtoken{log_index:08d}",
                "scene_token": scene_token,
                "scene_name": f"scene-{log_index:04d}",
                "vehicle_name": f"veh-{log_index:02d}",
                "frame_idx": k,
                "map_location": "us-nv-las-vegas-strip",
                "roadblock_ids": [] if k % NO_ROUTE_PERIOD == NO_ROUTE_PERIOD - 1 else [f"rb{log_index}{k % 3}", "rb9"],
                "traffic_lights": [(1000 + k, bool(k % 2))],
                "driving_command": np.array(command, dtype=np.int64),
                "ego2global_translation": np.array([pose[0], pose[1], 0.3]),
                "ego2global_rotation": yaw_quaternion(pose[2]),
                "ego_dynamic_state": [motion["speed"], 0.0, 0.0, motion["speed"] * motion["yaw_rate"]],
                "lidar_path": lidar_path,
                "cams": cams,
                "anns": _annotations(pose, agents),
                "sample_prev": frames[-1]["token"] if frames else None,
                "sample_next": None,
            }
            if frames:
                frames[-1]["sample_next"] = token
            if with_sensors:
                for channel in CAMERA_CHANNELS:
                    image = rng.integers(0, 256, size=(height, width, 3), dtype=np.uint8)
                    image[: height // 2] = (40 * CAMERA_CHANNELS.index(channel)) % 256  # flat band: survives JPEG
                    _write_jpeg(sensor_path / cams[channel]["data_path"], image)
                    result["images"][cams[channel]["data_path"]] = image
                points = rng.normal(size=(6, 50)).astype(np.float32)
                points[4] = rng.integers(0, 64, size=50)  # ring
                points[5] = rng.integers(0, 5, size=50)  # lidar id
                from navsim_ext.common.pcd import write_pcd

                write_pcd(sensor_path / lidar_path, points)
                result["lidar_points"][lidar_path] = points
            frames.append(frame)
        with open(data_path / f"{log_name}.pkl", "wb") as handle:
            pickle.dump(frames, handle)
        result["log_names"].append(log_name)
        result["frames"][log_name] = frames
        result["motion"][log_name] = motion
        result["no_route_indices"][log_name] = [k for k in range(frames_per_log) if not frames[k]["roadblock_ids"]]
    return result
