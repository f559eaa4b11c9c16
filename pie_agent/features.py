"""PIE feature builder: the inputs of navsim's ``TransfuserFeatureBuilder`` (pie-reference-facts.md §2.2).

``camera_feature`` (3, H, W) float32 in [0, 1]: current ``cam_l0``/``cam_f0``/``cam_r0`` with Transfuser's crops
(top/bottom 28 of 1080 rows; left/right 416 of 1920 columns of the side cameras, same fractions for other image
sizes), stitched left to right and resized to ``config.camera_height x config.camera_width`` (256 x 1024 in the
paper), no mean/std normalisation. ``lidar_feature`` (1, R, R) float32: 2-D histogram of the current points with
0.2 < z < 100 m over x (rows) and y (columns) in [-bev_radius, bev_radius], counts clipped at 5, divided by 5.
``status_feature`` (8,) float32: driving command one-hot (4), velocity (2), acceleration (2).
With ``config.ground_projection`` also ``ground_feature`` (4, R, R) uint8: the three cameras' colours on the ground
plane over the LiDAR grid, plus visibility (:mod:`pie_agent.ground_projection`). With
``config.earlier_lidar_frames_back`` = n > 0 also ``previous_lidar_feature`` (1, R, R) float32: the same histogram
of the LiDAR n frames earlier, moved into the current ego frame (:func:`previous_lidar_histogram`), read by the
re-ranker's motion features (``motion_lidar_frames_back``, :mod:`pie_agent.lidar_motion`) and/or the network's LiDAR
branch (``earlier_lidar_input``).
"""
from __future__ import annotations

from typing import Dict, Optional

import cv2
import numpy as np
import torch

from navsim_ext.common.se2 import relative_to_absolute_poses
from navsim_ext.compat import AbstractFeatureBuilder, AgentInput
from pie_agent.candidate_comfort import EGO_HISTORY_KEY, ego_history_feature
from pie_agent.config import PIEConfig
from pie_agent.ground_projection import GROUND_KEY, ground_feature

CAMERA_ORDER = ("cam_l0", "cam_f0", "cam_r0")  # left to right in the stitched strip
# Transfuser's crops of 1920x1080 images, as fractions so other image sizes are cropped alike.
CROP_ROWS_FRACTION = 28.0 / 1080.0
CROP_SIDE_COLUMNS_FRACTION = 416.0 / 1920.0
PREVIOUS_LIDAR_KEY = "previous_lidar_feature"  # with PIEConfig.earlier_lidar_frames_back > 0
VELOCITY_LIDAR_KEY = "velocity_lidar_feature"  # with PIEConfig.dense_velocity_lidar_refine_frames_back > 0
HISTORY_INTERVAL_S = 0.5  # NAVSIM's history frames are 2 Hz: frames_back n is n / 2 s before the current one
LIDAR_BANDS_KEY = "lidar_band_feature"  # with PIEConfig.lidar_height_bands
LIDAR_MIN_HEIGHT, LIDAR_MAX_HEIGHT = 0.2, 100.0  # metres: ground split height, maximum height
LIDAR_HIST_MAX_PER_PIXEL = 5


def crop_transfuser(image: np.ndarray, side_camera: bool) -> np.ndarray:
    """(H, W, 3) uint8 -> Transfuser crop: rows 28/1080 off top and bottom, side cameras also 416/1920 columns."""
    height, width = image.shape[:2]
    rows = int(round(height * CROP_ROWS_FRACTION))
    columns = int(round(width * CROP_SIDE_COLUMNS_FRACTION)) if side_camera else 0
    return image[rows:height - rows, columns:width - columns]


def stitch_cameras(left: np.ndarray, front: np.ndarray, right: np.ndarray, height: int, width: int) -> np.ndarray:
    """Three (H_i, W_i, 3) uint8 images -> (3, height, width) float32 in [0, 1] (cropped, concatenated, resized)."""
    crops = [crop_transfuser(left, True), crop_transfuser(front, False), crop_transfuser(right, True)]
    common_height = crops[1].shape[0]
    crops = [c if c.shape[0] == common_height else
             cv2.resize(c, (max(1, int(round(c.shape[1] * common_height / c.shape[0]))), common_height))
             for c in crops]
    strip = np.concatenate(crops, axis=1)
    resized = cv2.resize(strip, (width, height), interpolation=cv2.INTER_LINEAR)
    return np.ascontiguousarray(resized.transpose(2, 0, 1), dtype=np.float32) / 255.0


def lidar_bev_histogram(points: np.ndarray, resolution: int, radius: float) -> np.ndarray:
    """(>=3, N) ego-frame cloud -> (1, resolution, resolution) float32; rows = x bins, columns = y bins."""
    xyz = np.asarray(points, dtype=np.float64)[:3].T
    keep = (xyz[:, 2] < LIDAR_MAX_HEIGHT) & (xyz[:, 2] > LIDAR_MIN_HEIGHT)
    edges = np.linspace(-radius, radius, resolution + 1)
    hist, _, _ = np.histogram2d(xyz[keep, 0], xyz[keep, 1], bins=(edges, edges))
    hist = np.minimum(hist, LIDAR_HIST_MAX_PER_PIXEL) / LIDAR_HIST_MAX_PER_PIXEL
    return hist[None].astype(np.float32)


def lidar_band_histograms(points: np.ndarray, resolution: int, radius: float, edges) -> np.ndarray:
    """(>=3, N) ego-frame cloud -> (len(edges) - 1, R, R) float32: :func:`lidar_bev_histogram`'s clipped counts, one
    channel per height band [edges[i], edges[i + 1]) m."""
    xyz = np.asarray(points, dtype=np.float64)[:3].T
    grid = np.linspace(-radius, radius, resolution + 1)
    bands = []
    for low, high in zip(edges[:-1], edges[1:]):
        keep = (xyz[:, 2] >= low) & (xyz[:, 2] < high)
        hist, _, _ = np.histogram2d(xyz[keep, 0], xyz[keep, 1], bins=(grid, grid))
        bands.append(np.minimum(hist, LIDAR_HIST_MAX_PER_PIXEL) / LIDAR_HIST_MAX_PER_PIXEL)
    return np.stack(bands).astype(np.float32)


def to_current_frame(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """(>=3, N) cloud in an earlier frame's ego frame and that frame's (3,) ego pose (x, y, heading) in the current
    ego frame (``AgentInput.ego_statuses[i].ego_pose``) -> (3, N) the same points in the current ego frame."""
    points = np.asarray(points, dtype=np.float64)
    planar = np.stack([points[0], points[1], np.zeros_like(points[0])], axis=-1)  # as (N, 3) poses of heading 0
    moved = relative_to_absolute_poses(np.asarray(pose, dtype=np.float64).reshape(3), planar)
    return np.stack([moved[:, 0], moved[:, 1], points[2]])


def previous_lidar_histogram(agent_input, frames_back: int, resolution: int, radius: float) -> np.ndarray:
    """The LiDAR histogram (:func:`lidar_bev_histogram`, (1, R, R) float32) of the history frame
    ``frames_back`` steps before the current one, its points moved into the current ego frame. ValueError if that
    frame is not in the input or has no cloud (the agent's sensor config must request it)."""
    frames = len(agent_input.lidars)
    if not 1 <= frames_back < frames:
        raise ValueError(f"motion LiDAR: frames_back={frames_back}, the agent input has {frames} history frames "
                         f"(need 1 <= frames_back <= {frames - 1})")
    lidar = agent_input.lidars[-1 - frames_back]
    if lidar is None or getattr(lidar, "lidar_pc", None) is None:
        raise ValueError(f"motion LiDAR: history frame {frames - 1 - frames_back} has no lidar_pc; the agent's "
                         f"get_sensor_config() must request lidar_pc there (motion_lidar_frames_back={frames_back})")
    points = to_current_frame(lidar.lidar_pc, agent_input.ego_statuses[-1 - frames_back].ego_pose)
    return lidar_bev_histogram(points, resolution, radius)


def status_vector(ego_status) -> np.ndarray:
    """EgoStatus -> (8,) float32 = [driving_command (4), ego_velocity (2), ego_acceleration (2)]."""
    return np.concatenate([
        np.asarray(ego_status.driving_command, dtype=np.float32).reshape(4),
        np.asarray(ego_status.ego_velocity, dtype=np.float32).reshape(-1)[:2],
        np.asarray(ego_status.ego_acceleration, dtype=np.float32).reshape(-1)[:2],
    ])


def _camera(agent_input: AgentInput, name: str):
    camera = getattr(agent_input.cameras[-1], name, None)
    image = None if camera is None else camera.image
    if image is None:
        raise ValueError(f"PIE feature builder: the current frame has no {name} image; the agent's "
                         "get_sensor_config() must request cam_f0/cam_l0/cam_r0 at the current frame")
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"PIE feature builder: {name} image has shape {image.shape}, expected (H, W, 3)")
    return camera


class PIEFeatureBuilder(AbstractFeatureBuilder):
    """``AgentInput`` -> ``{camera_feature, lidar_feature, status_feature, ego_history_feature}`` sized by a
    :class:`PIEConfig` (the last is for the re-ranker, :mod:`pie_agent.candidate_comfort`)."""

    def __init__(self, config: Optional[PIEConfig] = None):
        self._config = PIEConfig.paper() if config is None else config

    def get_unique_name(self) -> str:
        # The sizes are in the name so caches of different presets never mix (the cache key is only this name).
        c = self._config
        name = f"pie_feature_cam{c.camera_height}x{c.camera_width}_lidar{c.lidar_resolution}r{c.bev_radius:g}"
        return name + (f"_ground{c.ground_height:g}" if c.ground_projection else "") + \
            (f"_motion{c.earlier_lidar_frames_back}" if c.earlier_lidar_frames_back else "") + \
            ("_bands" + "-".join(f"{edge:g}" for edge in c.lidar_height_bands) if c.lidar_height_bands else "") + \
            (f"_vel{c.dense_velocity_lidar_refine_frames_back}" if c.dense_velocity_lidar_refine_frames_back else "")

    def compute_features(self, agent_input: AgentInput) -> Dict[str, torch.Tensor]:
        c = self._config
        cameras = [_camera(agent_input, name) for name in CAMERA_ORDER]
        left, front, right = (np.asarray(camera.image) for camera in cameras)
        lidar = agent_input.lidars[-1]
        if lidar is None or getattr(lidar, "lidar_pc", None) is None:
            raise ValueError("PIE feature builder: the current frame has no lidar_pc; the agent's "
                             "get_sensor_config() must request lidar_pc at the current frame")
        features = {
            "camera_feature": torch.from_numpy(stitch_cameras(left, front, right, c.camera_height, c.camera_width)),
            "lidar_feature": torch.from_numpy(lidar_bev_histogram(lidar.lidar_pc, c.lidar_resolution, c.bev_radius)),
            "status_feature": torch.from_numpy(status_vector(agent_input.ego_statuses[-1])),
            # not a network input: the re-ranker's exact history comfort of each candidate (pie_agent.candidate_comfort)
            EGO_HISTORY_KEY: ego_history_feature(agent_input.ego_statuses),
        }
        if c.ground_projection:
            features[GROUND_KEY] = torch.from_numpy(
                ground_feature(cameras, c.lidar_resolution, c.bev_radius, c.ground_height))
        if c.lidar_height_bands:
            features[LIDAR_BANDS_KEY] = torch.from_numpy(lidar_band_histograms(
                lidar.lidar_pc, c.lidar_resolution, c.bev_radius, c.lidar_height_bands))
        if c.earlier_lidar_frames_back:
            features[PREVIOUS_LIDAR_KEY] = torch.from_numpy(previous_lidar_histogram(
                agent_input, c.earlier_lidar_frames_back, c.lidar_resolution, c.bev_radius))
        if c.dense_velocity_lidar_refine_frames_back:
            features[VELOCITY_LIDAR_KEY] = torch.from_numpy(previous_lidar_histogram(
                agent_input, c.dense_velocity_lidar_refine_frames_back, c.lidar_resolution, c.bev_radius))
        return features


__all__ = ["PIEFeatureBuilder", "stitch_cameras", "crop_transfuser", "lidar_bev_histogram", "lidar_band_histograms",
           "previous_lidar_histogram", "to_current_frame", "PREVIOUS_LIDAR_KEY", "VELOCITY_LIDAR_KEY",
           "HISTORY_INTERVAL_S", "LIDAR_BANDS_KEY", "status_vector", "CAMERA_ORDER"]
