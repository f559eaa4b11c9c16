"""Constant-velocity baseline (``navsim.agents.constant_velocity_agent.ConstantVelocityAgent``).

Drives straight ahead along the current heading at the current speed: pose k is
``((k + 1) * dt * |v|, 0, 0)`` in the ego frame, ``|v|`` the norm of the current ego velocity.
"""

from __future__ import annotations

import numpy as np

from navsim_ext.agents.rule_based_agent import RuleBasedAgent
from navsim_ext.compat import AgentInput, Trajectory


def constant_velocity_poses(speed: float, num_poses: int, interval_length: float) -> np.ndarray:
    """Straight-line poses ``(num_poses, 3)`` float32 at ``speed`` [m/s], sampled every ``interval_length`` [s]."""
    times = interval_length * np.arange(1, num_poses + 1, dtype=np.float64)
    poses = np.zeros((num_poses, 3), dtype=np.float32)
    poses[:, 0] = times * speed
    return poses


class ConstantVelocityAgent(RuleBasedAgent):
    """Keeps the current speed and heading; needs no sensors and no training."""

    def compute_trajectory(self, agent_input: AgentInput) -> Trajectory:
        velocity = np.asarray(agent_input.ego_statuses[-1].ego_velocity, dtype=np.float64)
        speed = float(np.sqrt((velocity ** 2).sum()))
        sampling = self._trajectory_sampling
        return Trajectory(constant_velocity_poses(speed, sampling.num_poses, sampling.interval_length), sampling)
