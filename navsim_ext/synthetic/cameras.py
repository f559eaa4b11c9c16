"""The 8-camera rig (NAVSIM channel names, nuPlan-like intrinsics/extrinsics) and pinhole projection.

Camera frame: OpenCV (x right, y down, z forward). ``sensor2lidar_rotation`` R maps camera to ego
(= lidar) coordinates, ``p_ego = R @ p_cam + t``; the merged cloud is stored in the ego frame, so the
lidar frame used by OpenScene's sensor2lidar coincides with the ego frame here.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, List, Tuple

import numpy as np

CAMERA_NAMES = ("CAM_F0", "CAM_L0", "CAM_L1", "CAM_L2", "CAM_R0", "CAM_R1", "CAM_R2", "CAM_B0")
FULL_SIZE = (1920, 1080)
FULL_FOCAL = 1545.0  # px at 1920x1080: ~64 deg horizontal field of view, as nuPlan's cameras
FULL_CY = 560.0
# (yaw deg, x, y, z) of each camera in the ego (rear-axle) frame
RIG = {
    "CAM_F0": (0.0, 1.80, 0.00, 1.55), "CAM_L0": (55.0, 1.60, 0.55, 1.55), "CAM_L1": (110.0, 0.90, 0.90, 1.55),
    "CAM_L2": (150.0, 0.00, 0.85, 1.55), "CAM_R0": (-55.0, 1.60, -0.55, 1.55), "CAM_R1": (-110.0, 0.90, -0.90, 1.55),
    "CAM_R2": (-150.0, 0.00, -0.85, 1.55), "CAM_B0": (180.0, -0.95, 0.00, 1.60),
}
NEAR_PLANE_M = 0.3


@dataclass(frozen=True)
class PinholeCamera:
    name: str
    width: int
    height: int
    intrinsics: np.ndarray  # (3, 3)
    rotation: np.ndarray  # (3, 3) camera -> ego
    translation: np.ndarray  # (3,) camera position in the ego frame

    def ego_to_camera(self, points: np.ndarray) -> np.ndarray:
        """``(..., 3)`` ego-frame points -> camera frame."""
        return (points - self.translation) @ self.rotation

    def project(self, points_cam: np.ndarray) -> np.ndarray:
        """``(..., 3)`` camera-frame points (z > 0) -> ``(..., 2)`` pixel coordinates (u right, v down)."""
        k = self.intrinsics
        z = np.maximum(points_cam[..., 2], 1e-6)
        u = k[0, 0] * points_cam[..., 0] / z + k[0, 2]
        v = k[1, 1] * points_cam[..., 1] / z + k[1, 2]
        return np.stack([u, v], axis=-1)

    def log_dict(self, data_path: str) -> dict:
        """The per-camera entry of a frame's ``cams`` dict (OpenScene keys)."""
        return {"data_path": data_path, "sensor2lidar_rotation": self.rotation.copy(),
                "sensor2lidar_translation": self.translation.copy(), "cam_intrinsic": self.intrinsics.copy(),
                "distortion": np.zeros(5, dtype=np.float64)}


def camera_rotation(yaw: float) -> np.ndarray:
    """Columns = camera x (right), y (down), z (forward) axes in the ego frame for a level camera."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[s, 0.0, c], [-c, 0.0, s], [0.0, -1.0, 0.0]])


def build_rig(image_size: Tuple[int, int] = FULL_SIZE) -> List[PinholeCamera]:
    """The eight cameras for an image size (intrinsics scaled from the 1920x1080 rig)."""
    width, height = int(image_size[0]), int(image_size[1])
    if width < 16 or height < 16:
        raise ValueError(f"image size {width}x{height} is too small (need at least 16x16)")
    scale_x, scale_y = width / FULL_SIZE[0], height / FULL_SIZE[1]
    k = np.array([[FULL_FOCAL * scale_x, 0.0, FULL_SIZE[0] / 2.0 * scale_x],
                  [0.0, FULL_FOCAL * scale_y, FULL_CY * scale_y], [0.0, 0.0, 1.0]])
    rig = []
    for name in CAMERA_NAMES:
        yaw, x, y, z = RIG[name]
        rig.append(PinholeCamera(name, width, height, k.copy(), camera_rotation(np.deg2rad(yaw)),
                                 np.array([x, y, z], dtype=np.float64)))
    return rig


def rig_by_name(rig: List[PinholeCamera]) -> Dict[str, PinholeCamera]:
    return {c.name: c for c in rig}


def clip_polygon_near(poly_cam: np.ndarray, near: float = NEAR_PLANE_M) -> np.ndarray:
    """Sutherland-Hodgman clip of one ``(K, 3)`` camera-frame polygon against the plane z = near."""
    out = []
    n = len(poly_cam)
    for i in range(n):
        a, b = poly_cam[i], poly_cam[(i + 1) % n]
        a_in, b_in = a[2] >= near, b[2] >= near
        if a_in:
            out.append(a)
        if a_in != b_in:
            t = (near - a[2]) / (b[2] - a[2])
            out.append(a + t * (b - a))
    return np.array(out) if out else np.zeros((0, 3))


def parse_image_size(text: str) -> Tuple[int, int]:
    """``"WxH"`` -> (W, H); ValueError naming the text otherwise."""
    try:
        w, h = text.lower().split("x")
        return int(w), int(h)
    except ValueError:
        raise ValueError(f"image size must look like 1920x1080, got {text!r}") from None
