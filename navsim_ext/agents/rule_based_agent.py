"""Shared base of the agents that need no sensors, no weights and no training (constant velocity, human, PDM-Closed).

It only holds what NAVSIM's rule-based agents repeat: the default 8 x 0.5 s sampling, the v1/v2 base-class call,
an empty ``initialize`` and a no-sensor config. Subclasses set ``requires_scene`` and write ``compute_trajectory``.
"""

from __future__ import annotations

from typing import Optional

from navsim_ext.compat import AbstractAgent, SensorConfig, TrajectorySampling, abstract_agent_init_kwargs


class RuleBasedAgent(AbstractAgent):
    """Base for sensor-free, untrained agents; ``requires_scene`` is read from the subclass."""

    requires_scene = False

    def __init__(self, trajectory_sampling: Optional[TrajectorySampling] = None):
        if trajectory_sampling is None:
            trajectory_sampling = TrajectorySampling(time_horizon=4, interval_length=0.5)
        requires_scene = type(self).requires_scene
        super().__init__(**abstract_agent_init_kwargs(trajectory_sampling, requires_scene=requires_scene))
        self._trajectory_sampling = trajectory_sampling  # NAVSIM v1's base class does not store it

    def name(self) -> str:
        return self.__class__.__name__

    def initialize(self) -> None:
        """Nothing to load."""

    def get_sensor_config(self) -> SensorConfig:
        return SensorConfig.build_no_sensors()
