"""``AbstractAgent`` with NAVSIM v2 semantics (``navsim.agents.abstract_agent``; navsim-interface.md §2.1)."""
from __future__ import annotations

import abc
from typing import Dict, List, Union

import torch

from navsim_ext.agents.abstract_builders import AbstractFeatureBuilder, AbstractTargetBuilder
from navsim_ext.common.scene import AgentInput
from navsim_ext.common.sensors import SensorConfig
from navsim_ext.common.trajectory import Trajectory, TrajectorySampling


class AbstractAgent(torch.nn.Module, abc.ABC):
    """Base of every agent: sensor needs, builders, ``forward``, loss, optimisers, trajectory inference.

    ``trajectory_sampling`` is required (v2); ``requires_scene=True`` agents are called with
    ``compute_trajectory(agent_input, scene)`` and cannot make submissions.
    """

    def __init__(self, trajectory_sampling: TrajectorySampling, requires_scene: bool = False):
        super().__init__()
        self.requires_scene = requires_scene
        self._trajectory_sampling = trajectory_sampling

    @abc.abstractmethod
    def name(self) -> str:
        """Name of the agent (used for output naming only)."""

    @abc.abstractmethod
    def get_sensor_config(self) -> SensorConfig:
        """Sensors the scene loader must load for this agent."""

    @abc.abstractmethod
    def initialize(self) -> None:
        """Load weights etc. before inference (never called during training)."""

    def forward(self, features: Dict[str, torch.Tensor]) -> Dict[str, torch.Tensor]:
        """Batched features -> predictions; must contain ``"trajectory"`` of shape [B, T, 3]."""
        raise NotImplementedError

    def get_feature_builders(self) -> List[AbstractFeatureBuilder]:
        raise NotImplementedError

    def get_target_builders(self) -> List[AbstractTargetBuilder]:
        raise NotImplementedError

    def compute_trajectory(self, agent_input: AgentInput) -> Trajectory:
        """Default inference: build features, add a batch axis, ``forward`` without grad, drop the batch axis."""
        self.eval()
        features: Dict[str, torch.Tensor] = {}
        for builder in self.get_feature_builders():
            features.update(builder.compute_features(agent_input))
        features = {key: value.unsqueeze(0) for key, value in features.items()}
        with torch.no_grad():
            predictions = self.forward(features)
            poses = predictions["trajectory"].squeeze(0).numpy()
        return Trajectory(poses, self._trajectory_sampling)

    def compute_loss(
        self,
        features: Dict[str, torch.Tensor],
        targets: Dict[str, torch.Tensor],
        predictions: Dict[str, torch.Tensor],
    ) -> torch.Tensor:
        raise NotImplementedError("No loss computation implemented")

    def get_optimizers(
        self,
    ) -> Union[torch.optim.Optimizer, Dict[str, Union[torch.optim.Optimizer, torch.optim.lr_scheduler.LRScheduler]]]:
        raise NotImplementedError("No optimizers implemented")

    def get_training_callbacks(self) -> List["object"]:
        """Lightning callbacks (``List[pl.Callback]``) passed to the trainer; none by default."""
        return []
