"""Ego-status MLP baseline (``navsim.agents.ego_status_mlp_agent``): blind planner from ego state only.

Input: current velocity (2), acceleration (2) and one-hot driving command (4) -> 8 values; a 4-layer
ReLU MLP -> ``num_poses * 3`` (x, y, heading). Loss: L1 to the logged future poses. Adam, lr from config
(NAVSIM: hidden_layer_dim 512, lr 1e-4).
"""

from __future__ import annotations

from typing import Dict, List, Optional

import numpy as np
import torch

from navsim_ext.compat import (
    AbstractAgent,
    AbstractFeatureBuilder,
    AbstractTargetBuilder,
    AgentInput,
    Scene,
    SensorConfig,
    TrajectorySampling,
    abstract_agent_init_kwargs,
)
from navsim_ext.training.checkpoint import load_agent_weights

EGO_STATUS_DIM = 8  # vx, vy, ax, ay, command one-hot [left, straight, right, unknown]


class EgoStatusFeatureBuilder(AbstractFeatureBuilder):
    """``{"ego_status": float32 (8,)}`` = current velocity, acceleration, driving command."""

    def get_unique_name(self) -> str:
        return "ego_status_feature"

    def compute_features(self, agent_input: AgentInput) -> Dict[str, torch.Tensor]:
        status = agent_input.ego_statuses[-1]
        values = np.concatenate(
            [
                np.asarray(status.ego_velocity, dtype=np.float32).reshape(2),
                np.asarray(status.ego_acceleration, dtype=np.float32).reshape(2),
                np.asarray(status.driving_command, dtype=np.float32).reshape(4),
            ]
        )
        return {"ego_status": torch.from_numpy(values)}


class TrajectoryTargetBuilder(AbstractTargetBuilder):
    """``{"trajectory": float32 (num_poses, 3)}`` = logged future ego poses in the current ego frame."""

    def __init__(self, trajectory_sampling: TrajectorySampling):
        self._trajectory_sampling = trajectory_sampling

    def get_unique_name(self) -> str:
        return "trajectory_target"

    def compute_targets(self, scene: Scene) -> Dict[str, torch.Tensor]:
        future = scene.get_future_trajectory(num_trajectory_frames=self._trajectory_sampling.num_poses)
        return {"trajectory": torch.as_tensor(np.asarray(future.poses, dtype=np.float32))}


class EgoStatusMLPAgent(AbstractAgent):
    """Trainable baseline; ``initialize()`` loads ``checkpoint_path`` (Lightning or plain state dict)."""

    requires_scene = False

    def __init__(
        self,
        hidden_layer_dim: int = 512,
        lr: float = 1e-4,
        checkpoint_path: Optional[str] = None,
        trajectory_sampling: Optional[TrajectorySampling] = None,
    ):
        if trajectory_sampling is None:
            trajectory_sampling = TrajectorySampling(time_horizon=4, interval_length=0.5)
        super().__init__(**abstract_agent_init_kwargs(trajectory_sampling))
        self._trajectory_sampling = trajectory_sampling  # NAVSIM v1's base class does not store it
        self._checkpoint_path = checkpoint_path
        self._lr = lr
        num_outputs = self._trajectory_sampling.num_poses * 3
        self._mlp = torch.nn.Sequential(
            torch.nn.Linear(EGO_STATUS_DIM, hidden_layer_dim),
            torch.nn.ReLU(),
            torch.nn.Linear(hidden_layer_dim, hidden_layer_dim),
            torch.nn.ReLU(),
            torch.nn.Linear(hidden_layer_dim, hidden_layer_dim),
            torch.nn.ReLU(),
            torch.nn.Linear(hidden_layer_dim, num_outputs),
        )

    def name(self) -> str:
        return self.__class__.__name__

    def initialize(self) -> None:
        # NAVSIM fails on a missing checkpoint_path inside torch.load; an untrained MLP is a legitimate
        # (if poor) baseline, so None keeps the current weights and a bad path raises naming the file.
        if self._checkpoint_path is not None:
            load_agent_weights(self, self._checkpoint_path)

    def get_sensor_config(self) -> SensorConfig:
        return SensorConfig.build_no_sensors()

    def get_feature_builders(self) -> List[AbstractFeatureBuilder]:
        return [EgoStatusFeatureBuilder()]

    def get_target_builders(self) -> List[AbstractTargetBuilder]:
        return [TrajectoryTargetBuilder(trajectory_sampling=self._trajectory_sampling)]

    def forward(self, features: Dict[str, torch.Tensor]) -> Dict[str, torch.Tensor]:
        poses = self._mlp(features["ego_status"].to(torch.float32))
        return {"trajectory": poses.reshape(-1, self._trajectory_sampling.num_poses, 3)}

    def compute_loss(
        self,
        features: Dict[str, torch.Tensor],
        targets: Dict[str, torch.Tensor],
        predictions: Dict[str, torch.Tensor],
    ) -> torch.Tensor:
        target = targets["trajectory"].to(predictions["trajectory"].dtype)
        return torch.nn.functional.l1_loss(predictions["trajectory"], target)

    def get_optimizers(self) -> torch.optim.Optimizer:
        return torch.optim.Adam(self._mlp.parameters(), lr=self._lr)
