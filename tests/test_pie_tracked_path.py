"""The tracked path (pie_agent.tracked_path): the re-ranker reads PIE's perception along the path the scorer's
LQR + bicycle simulation drives, not along the candidate's poses."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from navsim_ext.pdm.ego_comfort import simulate_candidates
from pie_agent.bev_semantic import ROAD
from pie_agent.candidate_comfort import COMFORT_FEATURE_NAMES
from pie_agent.candidate_scorer import EGO_HISTORY_NAMES, FEATURE_NAMES, candidate_features, feature_layout
from pie_agent.tracked_path import TRACKED_FEATURE_NAMES, simulate_batch, tracked_features
from tests.test_pie_candidate_comfort import _history
from tests.test_pie_candidate_scorer import _lidar, _status


def _strip_prediction(candidates: torch.Tensor) -> dict:
    """Road only where |y| < 4 m (BEV 16 x 32 over 32 m: columns of 2 m, 14..17), no confident agent."""
    bev = torch.full((1, 7, 16, 32), -10.0)
    bev[0, 0] = 10.0  # background
    bev[0, 0, :, 14:18], bev[0, ROAD, :, 14:18] = -10.0, 10.0
    return {"trajectory_candidates": candidates, "trajectory_scores": torch.zeros(candidates.shape[:2]),
            "bev_semantic_map": bev, "agent_states": torch.tensor([[[30.0, 0.0, 0.0, 4.0, 2.0]]]),
            "agent_labels": torch.tensor([[-5.0]]), "agent_velocities": torch.zeros(1, 1, 2)}


def _columns(candidates: torch.Tensor, speed: float) -> dict:
    history = _history(speed)
    simulated = simulate_batch(candidates, history)
    values = tracked_features(simulated, candidates, _strip_prediction(candidates), _lidar(), bev_radius=32.0)
    assert values.shape == (1, candidates.shape[1], len(TRACKED_FEATURE_NAMES)) and values.dtype == torch.float32
    return {name: values[0, :, i] for i, name in enumerate(TRACKED_FEATURE_NAMES)}


def test_a_candidate_the_controller_can_follow_is_tracked_closely_a_jump_is_not():
    t = torch.arange(1, 9, dtype=torch.float32) * 0.5
    steady = torch.stack([8.0 * t, 0 * t, 0 * t], dim=-1)  # 8 m/s on, as the ego drives now
    jump = torch.stack([16.0 * t, 0 * t, 0 * t], dim=-1)  # twice the speed from the first pose on
    f = _columns(torch.stack([steady, jump])[None], speed=8.0)
    assert f["tracked_error_max"][0] * 5.0 < 0.3
    assert f["tracked_error_max"][1] * 5.0 > 2.0  # the bicycle cannot double its speed in 0.5 s
    assert f["tracked_progress"][1] < 64.0 / 40.0  # it drives less than the poses ask
    assert f["tracked_progress_vs_best"][1] == 1.0 and f["tracked_progress_vs_best"][0] < 1.0
    assert f["tracked_min_clearance"].tolist() == [2.0, 2.0]  # no confident agent: 20 m / 10
    assert f["tracked_final_speed"][0] * 10.0 == pytest.approx(8.0, abs=0.3)


def test_leaving_the_predicted_road_is_seen_on_the_tracked_footprint():
    t = torch.arange(1, 9, dtype=torch.float32) * 0.5
    straight = torch.stack([6.0 * t, 0 * t, 0 * t], dim=-1)
    drift = torch.stack([6.0 * t, 0.4 * t ** 2, torch.atan(0.8 * t / 6.0)], dim=-1)  # 6.4 m left after 4 s
    f = _columns(torch.stack([straight, drift])[None], speed=6.0)
    assert f["tracked_off_drivable"][0] == 0.0 and f["tracked_off_steps"][0] == 0.0
    assert f["tracked_off_steps"][1] > 0.2 and f["tracked_off_drivable"][1] > 0.0
    assert f["tracked_edge_min_margin"][0] > 0.0 and f["tracked_edge_min_margin"][1] == 0.0
    assert f["tracked_final_lateral"][1] * 10.0 > 4.0


def test_candidate_features_put_the_tracked_columns_before_the_comfort_ones():
    t = torch.arange(1, 9, dtype=torch.float32) * 0.5
    candidates = torch.stack([torch.stack([5.0 * t, 0 * t, 0 * t], dim=-1), torch.zeros(8, 3)])[None]
    pred, history = _strip_prediction(candidates), _history(5.0)
    features = candidate_features(pred, _status(5.0), _lidar(), bev_radius=32.0, ego_history=history)
    assert feature_layout(features.shape[-1]) == FEATURE_NAMES + EGO_HISTORY_NAMES
    expected = tracked_features(simulate_batch(candidates, history), candidates, pred, _lidar(), bev_radius=32.0)
    start = len(FEATURE_NAMES)
    assert torch.equal(features[..., start:start + len(TRACKED_FEATURE_NAMES)], expected)
    assert features.shape[-1] - start - len(TRACKED_FEATURE_NAMES) == len(COMFORT_FEATURE_NAMES)
    # one simulation per sample, the same the navsim_ext function computes
    np.testing.assert_allclose(simulate_batch(candidates, history)[0],
                               simulate_candidates(candidates[0].double().numpy(), history[0].numpy()))


def test_bad_shapes_are_refused():
    candidates = torch.zeros(1, 2, 8, 3)
    with pytest.raises(ValueError, match="simulate_batch"):
        simulate_batch(candidates, _history(5.0)[0])
    simulated = simulate_batch(candidates, _history(5.0))
    with pytest.raises(ValueError, match="do not cover 8 poses"):
        tracked_features(simulated[:, :, :20], candidates, _strip_prediction(candidates), _lidar(), bev_radius=32.0)
