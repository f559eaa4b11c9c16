"""PDM-Closed as a baseline agent (the rule-based planner of NAVSIM's tables; Dauner et al. 2023).

Privileged (``requires_scene=True``): it plans on the scene's map and current objects, so it is scored with
``compute_trajectory(agent_input, scene)`` and refused by the submission script. The plan is exactly the
metric cache's reference trajectory: ``navsim_ext.pdm.caching.build_metric_cache`` runs our PDM-Closed
(``navsim_ext.pdm.pdm_closed``) and this agent samples its result at the output poses.
"""
from __future__ import annotations

from typing import Any, Optional

import numpy as np

from navsim_ext.common.se2 import absolute_to_relative_poses
from navsim_ext.agents.rule_based_agent import RuleBasedAgent
from navsim_ext.compat import AgentInput, Trajectory


class PDMClosedAgent(RuleBasedAgent):
    """Runs PDM-Closed once per scene at t0 and returns its plan at ``trajectory_sampling`` (default 8 x 0.5 s)."""

    requires_scene = True

    def compute_trajectory(self, agent_input: AgentInput, scene: Optional[Any] = None) -> Trajectory:
        if scene is None:
            raise ValueError("PDMClosedAgent is privileged and needs the scene: call compute_trajectory(agent_input, scene)")
        from navsim_ext.pdm.caching import build_metric_cache
        from navsim_ext.pdm.trajectory import interpolate_angle, interpolate_linear

        cache = build_metric_cache(scene)
        sampling = self._trajectory_sampling
        times = cache.t0_us + np.round(np.arange(1, sampling.num_poses + 1) * sampling.interval_length * 1e6)
        knots = cache.reference_times_us.astype(np.float64)
        if times[-1] > knots[-1]:
            raise ValueError(f"scene {cache.token}: PDM-Closed plan ends before {sampling.time_horizon} s")
        xy = interpolate_linear(knots, cache.reference_poses[:, :2], times)
        heading = interpolate_angle(knots, cache.reference_poses[:, 2], times)
        global_poses = np.concatenate([xy, np.asarray(heading).reshape(-1, 1)], axis=1)
        local = absolute_to_relative_poses(cache.ego_state[:3], global_poses)
        return Trajectory(local.astype(np.float32), sampling)
