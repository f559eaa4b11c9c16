"""PIE target builder: Transfuser's targets (pie-reference-facts.md §2.3) plus agent velocities and the action.

``trajectory`` (P, 3) float32: logged future poses (``scene.get_future_trajectory``). ``agent_states`` (N, 5)
float32 ``[x, y, heading, length, width]`` of the current frame's ``vehicle`` boxes with centre inside
``[-bev_radius, bev_radius]^2``, nearest N first, zero padded; ``agent_labels`` (N,) bool marks filled rows;
``agent_velocities`` (N, 2) float32 = ``velocity_3d[:, :2]`` of the same rows (PIE's velocity head target).
``bev_semantic_map`` (H, W) int64, see :mod:`pie_agent.bev_semantic`. ``action_label`` () int64: index of the
driving command in (left, straight, right), -1 for an unknown command (masked in the A-Head loss).
"""
from __future__ import annotations

import warnings
from typing import Dict, Optional, Tuple

import numpy as np
import torch

from navsim_ext.common.map_api import require_map_api
from navsim_ext.compat import AbstractTargetBuilder, Scene, TrajectorySampling
from pie_agent.bev_semantic import bev_semantic_map
from pie_agent.config import PIEConfig


def select_vehicles(boxes: np.ndarray, names, velocities: np.ndarray, max_agents: int,
                    radius: float) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(n, 7) boxes, names, (n, >=2) velocities -> states (N, 5), labels (N,) bool, velocities (N, 2).

    Vehicles whose centre lies in the square of half-size ``radius``, sorted by distance to the ego.
    """
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    velocities = np.asarray(velocities, dtype=np.float64)
    # A frame without annotations may store its velocities as (0,): reshape(0, -1) is ambiguous.
    velocities = velocities.reshape(len(boxes), -1) if len(boxes) else np.zeros((0, 3))
    is_vehicle = np.asarray([str(n) == "vehicle" for n in names], dtype=bool)
    inside = (np.abs(boxes[:, 0]) <= radius) & (np.abs(boxes[:, 1]) <= radius)
    keep = np.flatnonzero(is_vehicle & inside)
    keep = keep[np.argsort(np.hypot(boxes[keep, 0], boxes[keep, 1]), kind="stable")][:max_agents]
    states = np.zeros((max_agents, 5), dtype=np.float32)
    labels = np.zeros(max_agents, dtype=bool)
    agent_velocities = np.zeros((max_agents, 2), dtype=np.float32)
    count = len(keep)
    states[:count] = boxes[keep][:, [0, 1, 6, 3, 4]]
    labels[:count] = True
    agent_velocities[:count] = velocities[keep, :2]
    return states, labels, agent_velocities


def action_label(driving_command) -> int:
    """One-hot [left, straight, right, unknown] -> 0 / 1 / 2, or -1 when the command is unknown or empty."""
    command = np.asarray(driving_command, dtype=np.float64).reshape(-1)
    index = int(np.argmax(command))
    return index if index < 3 and command[index] > 0.5 else -1


class PIETargetBuilder(AbstractTargetBuilder):
    """``Scene`` -> PIE training targets sized by a :class:`PIEConfig`.

    ``require_map=True`` raises ``MapUnavailableError`` (naming the token and map) when the scene has no map;
    with False the BEV map holds only the annotation boxes (a warning is issued once).
    """

    def __init__(self, trajectory_sampling: Optional[TrajectorySampling] = None, config: Optional[PIEConfig] = None,
                 require_map: bool = True):
        self._trajectory_sampling = trajectory_sampling or TrajectorySampling(time_horizon=4, interval_length=0.5)
        self._config = PIEConfig.paper() if config is None else config
        self._require_map = require_map
        self._warned = False
        if self._trajectory_sampling.num_poses != self._config.num_poses:
            raise ValueError(f"PIE target builder: trajectory sampling has {self._trajectory_sampling.num_poses} "
                             f"poses but PIEConfig.num_poses={self._config.num_poses}")

    def get_unique_name(self) -> str:
        c = self._config
        road = "" if c.bev_road_target == "transfuser" else f"_{c.bev_road_target}"
        # "_v2": map objects queried over the whole turned frame (caches written before missed the frame's corners)
        return (f"pie_target_p{c.num_poses}_n{c.num_bounding_boxes}_bev{c.bev_semantic_height}x"
                f"{c.bev_semantic_width}r{c.bev_radius:g}_v2{road}")

    def _map_api(self, scene: Scene):
        if self._require_map:
            return require_map_api(scene)
        if scene.map_api is None and not self._warned:
            warnings.warn(f"PIE target builder: scene {scene.scene_metadata.initial_token} has no map; "
                          "BEV semantic targets hold only boxes")
            self._warned = True
        return scene.map_api

    def compute_targets(self, scene: Scene) -> Dict[str, torch.Tensor]:
        c = self._config
        token = scene.scene_metadata.initial_token
        current = scene.frames[scene.scene_metadata.num_history_frames - 1]
        annotations = current.annotations
        future = scene.get_future_trajectory(num_trajectory_frames=self._trajectory_sampling.num_poses)
        poses = np.asarray(future.poses, dtype=np.float32)
        if not np.all(np.isfinite(poses)):
            raise ValueError(f"scene {token}: future trajectory contains non-finite poses")
        states, labels, velocities = select_vehicles(annotations.boxes, annotations.names, annotations.velocity_3d,
                                                     c.num_bounding_boxes, c.bev_radius)
        semantic = bev_semantic_map(self._map_api(scene), current.ego_status.ego_pose, annotations.boxes,
                                    annotations.names, c.bev_semantic_frame, c.bev_radius, c.bev_road_target)
        return {
            "trajectory": torch.from_numpy(poses),
            "agent_states": torch.from_numpy(states),
            "agent_labels": torch.from_numpy(labels),
            "agent_velocities": torch.from_numpy(velocities),
            "bev_semantic_map": torch.from_numpy(semantic),
            "action_label": torch.tensor(action_label(current.ego_status.driving_command), dtype=torch.long),
        }


__all__ = ["PIETargetBuilder", "select_vehicles", "action_label"]
