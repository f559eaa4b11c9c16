"""Fixtures for the evaluation tests: test agents (good, failing in each way, crashing, off-road) and a small
synthetic world with its metric caches, built once per test process."""
from __future__ import annotations

import os
from typing import Dict, Optional

import numpy as np

from navsim_ext.common.trajectory import Trajectory, TrajectorySampling
from navsim_ext.compat import AbstractAgent, SensorConfig, abstract_agent_init_kwargs

SAMPLING = TrajectorySampling(time_horizon=4, interval_length=0.5)


class SimulatedCrash(BaseException):
    """Not an Exception: escapes the per-token handler like a kill would end the process."""


class ScriptedAgent(AbstractAgent):
    """Plans ``speed`` m/s straight ahead; misbehaves on the tokens listed in ``modes`` ({token: mode}).

    Modes: ``raise``, ``nan``, ``inf``, ``short`` (6 poses), ``wrong_shape`` ((8, 2) poses), ``crash``
    (``SimulatedCrash``). The env var ``EVAL_TEST_CRASH_TOKEN`` names one more token that crashes.
    """

    requires_scene = True  # privileged only so that it knows which token it plans for

    def __init__(self, speed: float = 5.0, modes: Optional[Dict[str, str]] = None):
        super().__init__(**abstract_agent_init_kwargs(SAMPLING, requires_scene=True))
        self._trajectory_sampling = SAMPLING
        self.speed = float(speed)
        self.modes = dict(modes or {})

    def name(self) -> str:
        return "scripted"

    def initialize(self) -> None:
        pass

    def get_sensor_config(self):
        return SensorConfig.build_no_sensors()

    def compute_trajectory(self, agent_input, scene=None):
        token = scene.scene_metadata.initial_token
        mode = self.modes.get(token, "")
        if token and token == os.environ.get("EVAL_TEST_CRASH_TOKEN"):
            mode = "crash"
        t = np.arange(1, 9) * 0.5
        poses = np.stack([self.speed * t, np.zeros(8), np.zeros(8)], axis=1)
        if mode == "raise":
            raise RuntimeError("planner exploded")
        if mode == "crash":
            raise SimulatedCrash(token)
        if mode in ("nan", "inf"):
            poses[3, 1] = float(mode)
        if mode == "short":
            return Trajectory(poses[:6], TrajectorySampling(num_poses=6, interval_length=0.5))
        if mode == "wrong_shape":
            return LooseTrajectory(poses[:, :2], SAMPLING)
        return Trajectory(poses, SAMPLING)


class LooseTrajectory:
    """What a buggy agent might return: Trajectory-like, unchecked shape."""

    def __init__(self, poses, trajectory_sampling):
        self.poses = poses
        self.trajectory_sampling = trajectory_sampling


class OffRoadAgent(AbstractAgent):
    """Deliberately bad: veers left by 1.5 t^2 metres while keeping its speed, i.e. ~24 m off course at 4 s."""

    requires_scene = False

    def __init__(self):
        super().__init__(**abstract_agent_init_kwargs(SAMPLING, requires_scene=False))
        self._trajectory_sampling = SAMPLING

    def name(self) -> str:
        return "off_road"

    def initialize(self) -> None:
        pass

    def get_sensor_config(self):
        return SensorConfig.build_no_sensors()

    def compute_trajectory(self, agent_input, scene=None):
        speed = float(np.hypot(*np.asarray(agent_input.ego_statuses[-1].ego_velocity, dtype=np.float64)[:2]))
        t = np.arange(1, 9) * 0.5
        y = 1.5 * t ** 2
        x = np.maximum(speed, 3.0) * t
        heading = np.arctan2(3.0 * t, np.maximum(speed, 3.0))
        return Trajectory(np.stack([x, y, heading], axis=1), SAMPLING)


_WORLDS: Dict[str, dict] = {}
SCENE_FILTER = {"_target_": "navsim_ext.compat.SceneFilter", "frame_interval": 1}


def world_fixture(tmp_path_factory):
    """Body of the module-scoped ``world`` fixtures: the shared world, with NUPLAN_MAPS_ROOT pointing at its maps
    while the module runs (restored afterwards, so other test modules see the environment they expect)."""
    info = synthetic_world(str(tmp_path_factory.getbasetemp() / "h8_world"))
    previous = os.environ.get("NUPLAN_MAPS_ROOT")
    os.environ["NUPLAN_MAPS_ROOT"] = info["maps"]
    try:
        yield info
    finally:
        if previous is None:
            os.environ.pop("NUPLAN_MAPS_ROOT", None)
        else:
            os.environ["NUPLAN_MAPS_ROOT"] = previous


def synthetic_world(root: str, num_logs: int = 2, seed: int = 3) -> dict:
    """A small synthetic world (2 logs x 15 overlapping scenes, no sensors) and its v2 metric caches, built once
    per process. Returns paths and the split; use through :func:`world_fixture`."""
    key = f"{root}:{num_logs}:{seed}"
    if key in _WORLDS:
        return _WORLDS[key]
    from navsim_ext.evaluation import SceneSplit
    from navsim_ext.pdm.caching import cache_split
    from navsim_ext.synthetic.generator import GeneratorConfig, generate

    world = os.path.join(root, "world")
    generate(GeneratorConfig(out_dir=world, num_scenes=2 * num_logs, seed=seed, cameras=False, lidar=False,
                             scenes_per_log=2), workers=1, progress=False)
    previous = os.environ.get("NUPLAN_MAPS_ROOT")
    os.environ["NUPLAN_MAPS_ROOT"] = os.path.join(world, "maps")
    split = SceneSplit(os.path.join(world, "navsim_logs", "synthetic"), dict(SCENE_FILTER))
    cache = os.path.join(root, "metric_cache")
    try:
        summary = cache_split(split, cache, worker="sequential", show_progress=False)
    finally:
        if previous is None:
            os.environ.pop("NUPLAN_MAPS_ROOT", None)
        else:
            os.environ["NUPLAN_MAPS_ROOT"] = previous
    info = {"root": root, "maps": os.path.join(world, "maps"), "split": split, "metric_cache": cache,
            "caching": summary, "tokens_per_log": split.tokens_per_log()}
    _WORLDS[key] = info
    return info
