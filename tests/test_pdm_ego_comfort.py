"""Agent-side history comfort (navsim_ext.pdm.ego_comfort) against the official scorer's HC."""
from __future__ import annotations

import os

import numpy as np
import pytest

from navsim_ext.common.dataclasses import EgoStatus
from navsim_ext.common.se2 import absolute_to_relative_poses
from navsim_ext.pdm import load_metric_cache
from navsim_ext.pdm.ego_comfort import (COMFORT_CHECK_NAMES, candidate_comfort_checks, candidate_history_comfort,
                                        ego_history_array, simulate_candidates)
from navsim_ext.pdm.scorer import pdm_score_batch
from tests._pdm_helpers import expected, reference_dir


def _local_history(cache):
    """The cache's logged past (global frame) as an agent sees it: poses in the current ego frame."""
    past = cache.past_human_states
    return np.concatenate([absolute_to_relative_poses(cache.ego_state[:3], past[:, :3]), past[:, 3:7]], axis=1)


def test_agent_side_hc_equals_the_official_hc_on_every_reference_pair(shared_dir):
    """From the history in the current ego frame only (what AgentInput.ego_statuses holds), the HC of every v2
    reference trajectory equals the official scorer's: 340 pairs, 122 of them failing HC."""
    ours, official = [], []
    for scene in expected(shared_dir, "v2")["scenes"].values():
        cache = load_metric_cache(os.path.join(reference_dir(shared_dir), "v2", scene["cache_file"]))
        poses = np.array([c["poses"] for c in scene["candidates"]])
        ours.append(candidate_history_comfort(poses, _local_history(cache)))
        official.append([c["result"]["history_comfort"] for c in scene["candidates"]])
    ours, official = np.concatenate(ours), np.concatenate(official)
    assert len(ours) == 340 and 0 < (official == 0).sum() < len(official)
    np.testing.assert_array_equal(ours, official)


def test_agent_side_simulation_is_the_path_the_scorer_drives(shared_dir):
    """From the current status alone, the simulated path of each reference trajectory equals the scorer's own
    (simulated_states, global frame) moved into the current rear-axle frame; velocities are body-frame in both."""
    compared = 0
    for scene in list(expected(shared_dir, "v2")["scenes"].values())[:6]:
        cache = load_metric_cache(os.path.join(reference_dir(shared_dir), "v2", scene["cache_file"]))
        poses = np.array([c["poses"] for c in scene["candidates"]])
        ours = simulate_candidates(poses, _local_history(cache))
        theirs = np.stack([row["simulated_states"] for row in pdm_score_batch(cache, poses)])
        assert ours.shape == theirs.shape
        for mine, scored in zip(ours, theirs):
            np.testing.assert_allclose(mine[:, :3], absolute_to_relative_poses(cache.ego_state[:3], scored[:, :3]),
                                       atol=1e-6)
            np.testing.assert_allclose(mine[:, 3:], scored[:, 3:], atol=1e-6)
            compared += 1
    assert compared >= 6


def _straight_history(speed: float, accel: float = 0.0, frames: int = 4, interval: float = 0.5) -> np.ndarray:
    t = (np.arange(frames) - (frames - 1)) * interval  # ..., -0.5, 0
    x = speed * t + 0.5 * accel * t ** 2
    v = speed + accel * t
    return np.stack([x, 0 * t, 0 * t, v, 0 * t, accel + 0 * t, 0 * t], axis=1)


def _straight(speed: float, accel: float = 0.0) -> np.ndarray:
    t = 0.5 * np.arange(1, 9)
    return np.stack([np.maximum(speed * t + 0.5 * accel * t ** 2, 0.0), 0 * t, 0 * t], axis=1)


def test_steady_driving_passes_and_a_sudden_stop_fails_lon_acc():
    history = _straight_history(10.0)
    checks = candidate_comfort_checks(np.stack([_straight(10.0), np.zeros((8, 3))]), history)
    assert checks.shape == (2, len(COMFORT_CHECK_NAMES))
    assert checks[0].all()
    assert not checks[1, COMFORT_CHECK_NAMES.index("lon_acc")]  # 10 m/s to standing within 0.5 s


def test_ego_history_array_reads_ego_statuses_oldest_first():
    statuses = [EgoStatus(ego_pose=np.array([-float(i), 0.5, 0.1]), ego_velocity=np.array([2.0, 0.0]),
                          ego_acceleration=np.array([0.1, 0.0]), driving_command=np.array([0, 1, 0, 0]))
                for i in (3, 2, 1, 0)]
    history = ego_history_array(statuses)
    assert history.shape == (4, 7)
    np.testing.assert_allclose(history[:, 0], [-3, -2, -1, 0])
    np.testing.assert_allclose(history[0, 2:], [0.1, 2.0, 0.0, 0.1, 0.0])


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="candidates must be"):
        candidate_comfort_checks(np.zeros((8, 3)), _straight_history(5.0))
    with pytest.raises(ValueError, match="history must be"):
        candidate_comfort_checks(np.zeros((1, 8, 3)), np.zeros((4, 5)))
    with pytest.raises(ValueError, match="non-finite"):
        candidate_comfort_checks(np.full((1, 8, 3), np.nan), _straight_history(5.0))
    with pytest.raises(ValueError, match="simulate_candidates: candidates must be"):
        simulate_candidates(np.zeros((8, 3)), _straight_history(5.0))
    with pytest.raises(ValueError, match=r"simulated \(3, 41, 11\) must be \(2, 41, 11\)"):
        candidate_comfort_checks(np.zeros((2, 8, 3)), _straight_history(5.0), simulated=np.zeros((3, 41, 11)))
