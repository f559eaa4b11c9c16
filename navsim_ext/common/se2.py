"""Small SE(2) helpers used by the data layer (numpy only, no pyquaternion / nuplan)."""
from __future__ import annotations

import math

import numpy as np


def quaternion_yaw(quaternion) -> float:
    """Yaw [rad] of a (w, x, y, z) quaternion, bit-identical to ``pyquaternion.Quaternion(*q).yaw_pitch_roll[0]``.

    pyquaternion normalises only when ``|1 - |q|^2| >= 1e-14`` and uses the intrinsic z-y'-x'' convention:
    ``yaw = atan2(2 (w z - x y), 1 - 2 (y^2 + z^2))``.
    """
    q = np.asarray(quaternion, dtype=np.float64).reshape(-1)
    if q.shape != (4,):
        raise ValueError(f"quaternion must have 4 entries (w, x, y, z), got shape {np.shape(quaternion)}")
    sum_of_squares = float(np.dot(q, q))
    if not np.isfinite(sum_of_squares) or sum_of_squares == 0.0:
        raise ValueError(f"quaternion {q.tolist()} has zero or non-finite norm")
    if abs(1.0 - sum_of_squares) >= 1e-14:
        q = q / math.sqrt(sum_of_squares)
    w, x, y, z = q
    return float(np.arctan2(2 * (w * z - x * y), 1 - 2 * (y**2 + z**2)))


def yaw_to_quaternion(yaw: float) -> np.ndarray:
    """(4,) (w, x, y, z) quaternion of a pure rotation by ``yaw`` about +z."""
    return np.array([np.cos(yaw / 2.0), 0.0, 0.0, np.sin(yaw / 2.0)], dtype=np.float64)


def normalize_angle(angle: np.ndarray) -> np.ndarray:
    """Wrap angles to (-pi, pi] (nuPlan's ``normalize_angle``)."""
    return np.arctan2(np.sin(angle), np.cos(angle))


def absolute_to_relative_poses(origin: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """Express global poses in the frame of ``origin`` (nuPlan ``convert_absolute_to_relative_se2_array``).

    origin: (3,) x, y, heading.  poses: (N, 3).  Returns (N, 3) float64, heading wrapped to (-pi, pi].
    """
    origin = np.asarray(origin, dtype=np.float64)
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 2 or poses.shape[-1] != 3:
        raise ValueError(f"poses must have shape (N, 3), got {poses.shape}")
    cos_h, sin_h = np.cos(origin[2]), np.sin(origin[2])
    delta = poses - origin[None, :]
    relative = np.empty_like(delta)
    # rotate by -heading: R(-h) = [[c, s], [-s, c]]
    relative[:, 0] = cos_h * delta[:, 0] + sin_h * delta[:, 1]
    relative[:, 1] = -sin_h * delta[:, 0] + cos_h * delta[:, 1]
    relative[:, 2] = normalize_angle(delta[:, 2])
    return relative


def relative_to_absolute_poses(origin: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """Inverse of :func:`absolute_to_relative_poses`. origin (3,), poses (N, 3) -> (N, 3) float64."""
    origin = np.asarray(origin, dtype=np.float64)
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 2 or poses.shape[-1] != 3:
        raise ValueError(f"poses must have shape (N, 3), got {poses.shape}")
    cos_h, sin_h = np.cos(origin[2]), np.sin(origin[2])
    absolute = np.empty_like(poses)
    absolute[:, 0] = origin[0] + cos_h * poses[:, 0] - sin_h * poses[:, 1]
    absolute[:, 1] = origin[1] + sin_h * poses[:, 0] + cos_h * poses[:, 1]
    absolute[:, 2] = normalize_angle(poses[:, 2] + origin[2])
    return absolute
