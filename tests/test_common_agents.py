"""AbstractAgent / builders with NAVSIM v2 semantics (navsim-interface.md §2.1, §2.3)."""
from __future__ import annotations

from typing import Dict

import numpy as np
import pytest
import torch

from navsim_ext.agents.abstract_agent import AbstractAgent
from navsim_ext.agents.abstract_builders import AbstractFeatureBuilder, AbstractTargetBuilder
from navsim_ext.common import AgentInput, EgoStatus, SensorConfig, Trajectory, TrajectorySampling


class _SpeedFeature(AbstractFeatureBuilder):
    def get_unique_name(self) -> str:
        return "speed_feature"

    def compute_features(self, agent_input: AgentInput) -> Dict[str, torch.Tensor]:
        return {"speed": torch.tensor(agent_input.ego_statuses[-1].ego_velocity[:1])}


class _ConstantSpeedAgent(AbstractAgent):
    """x_k = v * (k + 1) * dt, y = heading = 0; one learnable scale so eval()/no_grad matter."""

    def __init__(self, sampling: TrajectorySampling):
        super().__init__(sampling)
        self.scale = torch.nn.Parameter(torch.ones(1))

    def name(self) -> str:
        return "constant_speed"

    def get_sensor_config(self) -> SensorConfig:
        return SensorConfig.build_no_sensors()

    def initialize(self) -> None:
        pass

    def get_feature_builders(self):
        return [_SpeedFeature()]

    def forward(self, features):
        times = torch.arange(1, self._trajectory_sampling.num_poses + 1) * self._trajectory_sampling.interval_length
        x = features["speed"] * self.scale * times[None, :]  # [B, T]
        return {"trajectory": torch.stack([x, torch.zeros_like(x), torch.zeros_like(x)], dim=-1)}


def _agent_input(speed: float) -> AgentInput:
    status = EgoStatus(np.zeros(3, np.float32), np.array([speed, 0.0], np.float32), np.zeros(2, np.float32),
                       np.array([0, 1, 0, 0]))
    return AgentInput([status] * 4, [None] * 4, [None] * 4)


def test_default_compute_trajectory():
    sampling = TrajectorySampling(num_poses=4, interval_length=0.5)
    agent = _ConstantSpeedAgent(sampling)
    agent.train()
    trajectory = agent.compute_trajectory(_agent_input(6.0))
    assert isinstance(trajectory, Trajectory) and trajectory.trajectory_sampling is sampling
    np.testing.assert_allclose(trajectory.poses, [[3, 0, 0], [6, 0, 0], [9, 0, 0], [12, 0, 0]])
    assert agent.training is False  # compute_trajectory switches to eval mode
    assert agent.requires_scene is False and agent.get_training_callbacks() == []


def test_default_methods_raise_and_abstracts_are_enforced():
    agent = _ConstantSpeedAgent(TrajectorySampling(num_poses=8, interval_length=0.5))
    with pytest.raises(NotImplementedError):
        agent.get_target_builders()
    with pytest.raises(NotImplementedError):
        agent.compute_loss({}, {}, {})
    with pytest.raises(NotImplementedError):
        agent.get_optimizers()
    with pytest.raises(TypeError):
        AbstractAgent(TrajectorySampling(num_poses=8, interval_length=0.5))
    with pytest.raises(TypeError):  # v2: trajectory_sampling is required
        _ConstantSpeedAgent.__bases__[0].__init__(agent)
    with pytest.raises(TypeError):
        AbstractFeatureBuilder()
    with pytest.raises(TypeError):
        AbstractTargetBuilder()


def test_requires_scene_flag_and_module_registration():
    class _SceneAgent(_ConstantSpeedAgent):
        def __init__(self):
            AbstractAgent.__init__(self, TrajectorySampling(num_poses=2, interval_length=0.5), requires_scene=True)
            self.scale = torch.nn.Parameter(torch.ones(1))

    agent = _SceneAgent()
    assert agent.requires_scene is True
    assert [name for name, _ in agent.named_parameters()] == ["scale"]  # it is a torch.nn.Module
