"""Human log replay (``navsim.agents.human_agent.HumanAgent``): the logged future ego poses.

Privileged (``requires_scene=True``): the scoring scripts call ``compute_trajectory(agent_input, scene)``;
the submission script refuses it. Its score is the reference a learned planner is compared against.
"""

from __future__ import annotations

from typing import Any, Optional

from navsim_ext.agents.rule_based_agent import RuleBasedAgent
from navsim_ext.compat import AgentInput, Trajectory


class HumanAgent(RuleBasedAgent):
    """Returns ``scene.get_future_trajectory(num_poses)`` of the scene being scored."""

    requires_scene = True

    def compute_trajectory(self, agent_input: AgentInput, scene: Optional[Any] = None) -> Trajectory:
        if scene is None:
            raise ValueError("HumanAgent replays the log and needs the scene: call compute_trajectory(agent_input, scene)")
        num_poses = self._trajectory_sampling.num_poses
        future = scene.get_future_trajectory(num_poses)
        if abs(future.trajectory_sampling.interval_length - self._trajectory_sampling.interval_length) > 1e-9:
            raise ValueError(
                f"scene {scene.scene_metadata.initial_token}: log poses are {future.trajectory_sampling.interval_length} s "
                f"apart but HumanAgent was configured for {self._trajectory_sampling.interval_length} s"
            )
        return Trajectory(future.poses, self._trajectory_sampling)
