"""History comfort columns of the re-ranker (pie_agent.candidate_comfort): the builder writes the ego history, the
columns are the exact HC checks, the layouts and the model's refusals."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from navsim_ext.common.dataclasses import EgoStatus
from navsim_ext.pdm.ego_comfort import candidate_comfort_checks
from pie_agent.candidate_comfort import COMFORT_FEATURE_NAMES, EGO_HISTORY_KEY, comfort_features, \
    ego_history_feature, gate_on_comfort
from pie_agent.candidate_scorer import (EGO_HISTORY_NAMES, FEATURE_NAMES, LAYOUTS, MOTION_FEATURE_NAMES, CandidateScorer,
                                        candidate_features, choose, feature_layout, load_scorer, reads_comfort,
                                        reads_motion, save_scorer)
from tests.test_pie_candidate_scorer import _lidar, _prediction, _status

HC = len(FEATURE_NAMES + EGO_HISTORY_NAMES) - len(COMFORT_FEATURE_NAMES)  # the hc_pass column of the plain layout


def _history(speed: float, accel: float = 0.0, frames: int = 4) -> torch.Tensor:
    """(1, frames, 7): straight driving along x at 0.5 s steps, the current frame at the origin."""
    t = (np.arange(frames) - (frames - 1)) * 0.5
    rows = np.stack([speed * t + 0.5 * accel * t ** 2, 0 * t, 0 * t, speed + accel * t, 0 * t,
                     np.full_like(t, accel), 0 * t], axis=1)
    return torch.from_numpy(rows)[None]


def test_ego_history_feature_is_float64_rows_oldest_first():
    statuses = [EgoStatus(ego_pose=np.array([x, 0.0, 0.0]), ego_velocity=np.array([5.0, 0.0]),
                          ego_acceleration=np.array([x / 10, 0.0]), driving_command=np.array([0, 1, 0, 0]))
                for x in (-3.0, -2.0, 0.0)]
    history = ego_history_feature(statuses)
    assert history.dtype == torch.float64 and history.shape == (3, 7)
    np.testing.assert_array_equal(history[:, 0].numpy(), [-3.0, -2.0, 0.0])
    np.testing.assert_array_equal(history[:, 5].numpy(), [-3.0 / 10, -2.0 / 10, 0.0])


def test_comfort_columns_are_the_exact_checks_and_flag_a_hard_stop():
    # from a 10 m/s history, candidate 0 drives 5 m/s on (the simulated ego eases into it within the bounds) and
    # candidate 1 stands still: to standing in 0.5 s is outside lon_acc
    pred = _prediction()
    history = _history(10.0)
    columns = comfort_features(pred["trajectory_candidates"], history)
    assert columns.shape == (1, 2, len(COMFORT_FEATURE_NAMES)) and columns.dtype == torch.float32
    checks = candidate_comfort_checks(pred["trajectory_candidates"][0].double().numpy(), history[0].numpy())
    np.testing.assert_array_equal(columns[0, :, 1:].numpy(), checks.astype(np.float32))
    np.testing.assert_array_equal(columns[0, :, 0].numpy(), checks.all(axis=1).astype(np.float32))
    assert columns[0, 0, 0] == 1.0 and columns[0, 1, 0] == 0.0
    assert columns[0, 1, COMFORT_FEATURE_NAMES.index("hc_lon_acc")] == 0.0
    with pytest.raises(ValueError, match="ego_history"):
        comfort_features(pred["trajectory_candidates"], history[0])


def test_candidate_features_append_the_ego_history_columns_comfort_last():
    pred, status, lidar = _prediction(), _status(5.0), _lidar((44, 32))
    plain = candidate_features(pred, status, lidar, bev_radius=32.0)
    with_comfort = candidate_features(pred, status, lidar, bev_radius=32.0, ego_history=_history(5.0))
    assert with_comfort.shape[-1] == len(FEATURE_NAMES + EGO_HISTORY_NAMES)
    assert torch.equal(with_comfort[..., :len(FEATURE_NAMES)], plain)
    assert feature_layout(with_comfort.shape[-1]) == FEATURE_NAMES + EGO_HISTORY_NAMES
    assert len({len(layout) for layout in LAYOUTS}) == len(LAYOUTS)  # the width alone names the layout
    with pytest.raises(ValueError, match="89 features"):
        feature_layout(89)


def test_scorer_layouts_round_trip_and_say_what_they_read(tmp_path):
    for names, motion, comfort in ((FEATURE_NAMES, False, False), (MOTION_FEATURE_NAMES, True, False),
                                   (FEATURE_NAMES + EGO_HISTORY_NAMES, False, True),
                                   (MOTION_FEATURE_NAMES + EGO_HISTORY_NAMES, True, True)):
        scorer = CandidateScorer(len(names), hidden=8)
        loaded = load_scorer(save_scorer(scorer, tmp_path / f"s{len(names)}.pt"))
        assert (reads_motion(loaded), reads_comfort(loaded)) == (motion, comfort)
        x = torch.randn(2, 3, len(names))
        assert torch.equal(loaded(x), scorer.eval()(x))


def test_pie_model_reranks_with_a_comfort_scorer_and_names_the_missing_history(tmp_path):
    from pie_agent.config import PIEConfig
    from pie_agent.model.pie import PIEModel

    torch.manual_seed(0)
    path = save_scorer(CandidateScorer(len(FEATURE_NAMES + EGO_HISTORY_NAMES), hidden=8), tmp_path / "c.pt")
    model = PIEModel(PIEConfig.tiny(candidate_scorer_path=path)).eval()
    features = {"camera_feature": torch.rand(2, 3, 64, 256), "lidar_feature": torch.rand(2, 1, 64, 64),
                "status_feature": torch.cat([torch.eye(4)[:2], torch.rand(2, 4)], dim=1)}
    with pytest.raises(KeyError, match=EGO_HISTORY_KEY):
        with torch.no_grad():
            model(features)
    features[EGO_HISTORY_KEY] = torch.cat([_history(3.0), _history(8.0, accel=-1.0)])
    with torch.no_grad():
        torch.manual_seed(1)
        pred = model(features)
    expected = model._candidate_scorer(candidate_features(
        pred, features["status_feature"], features["lidar_feature"], model.config.bev_radius,
        ego_history=features[EGO_HISTORY_KEY])).argmax(dim=-1)
    assert torch.equal(pred["trajectory_mode"], expected)


def _gate_features(hc_pass) -> np.ndarray:
    """(N, K, 102) zeros with the hc_pass column set."""
    features = np.zeros(np.shape(hc_pass) + (len(FEATURE_NAMES + EGO_HISTORY_NAMES),), np.float32)
    features[..., HC] = hc_pass
    return features


def test_hc_gate_puts_every_failure_below_every_pass_and_keeps_each_order():
    scores = np.array([[5.0, -2.0, 1.0, 0.5], [3.0, 2.0, 1.0, 0.0], [0.1, 0.3, 0.2, -9.0]])
    hc_pass = np.array([[0, 1, 1, 0], [0, 0, 0, 0], [1, 0, 1, 1]])
    gated = gate_on_comfort(scores, _gate_features(hc_pass))
    for row, passes in zip(gated, hc_pass.astype(bool)):
        if passes.any() and (~passes).any():
            assert row[passes].min() > row[~passes].max()
    np.testing.assert_array_equal(gated.argmax(axis=1), [2, 0, 2])  # a sample without a pass keeps its pick
    np.testing.assert_array_equal(np.argsort(gated, axis=1)[1], np.argsort(scores, axis=1)[1])
    # the same on torch tensors, same type back
    gated_t = gate_on_comfort(torch.as_tensor(scores), torch.as_tensor(_gate_features(hc_pass)))
    assert isinstance(gated_t, torch.Tensor)
    np.testing.assert_allclose(gated_t.numpy(), gated)


def test_choose_with_the_gate_needs_a_comfort_scorer():
    torch.manual_seed(0)
    scorer = CandidateScorer(len(FEATURE_NAMES + EGO_HISTORY_NAMES), hidden=8)
    features = _gate_features(np.array([[1, 0, 0], [0, 0, 1]])) + np.random.default_rng(0).normal(
        size=(2, 3, len(FEATURE_NAMES + EGO_HISTORY_NAMES))).astype(np.float32) * \
        (np.arange(len(FEATURE_NAMES + EGO_HISTORY_NAMES)) != HC)
    np.testing.assert_array_equal(choose(scorer, features, hc_gate=True), [0, 2])
    with pytest.raises(ValueError, match="comfort columns"):
        choose(CandidateScorer(len(FEATURE_NAMES), hidden=8), features[..., :len(FEATURE_NAMES)], hc_gate=True)


def test_pie_model_hc_gate_picks_a_comfortable_candidate_and_refuses_a_plain_scorer(tmp_path):
    from pie_agent.config import PIEConfig
    from pie_agent.model.pie import PIEModel

    with pytest.raises(ValueError, match="candidate_scorer_path"):
        PIEConfig.tiny(candidate_scorer_hc_gate=True)
    plain = save_scorer(CandidateScorer(len(FEATURE_NAMES), hidden=8), tmp_path / "plain.pt")
    with pytest.raises(ValueError, match="no history comfort columns"):
        PIEModel(PIEConfig.tiny(candidate_scorer_path=plain, candidate_scorer_hc_gate=True))
    torch.manual_seed(0)
    path = save_scorer(CandidateScorer(len(FEATURE_NAMES + EGO_HISTORY_NAMES), hidden=8), tmp_path / "c.pt")
    model = PIEModel(PIEConfig.tiny(candidate_scorer_path=path, candidate_scorer_hc_gate=True)).eval()
    features = {"camera_feature": torch.rand(2, 3, 64, 256), "lidar_feature": torch.rand(2, 1, 64, 64),
                "status_feature": torch.cat([torch.eye(4)[:2], torch.rand(2, 4)], dim=1),
                EGO_HISTORY_KEY: torch.cat([_history(3.0), _history(8.0, accel=-1.0)])}
    with torch.no_grad():
        torch.manual_seed(1)
        pred = model(features)
    columns = candidate_features(pred, features["status_feature"], features["lidar_feature"],
                                 model.config.bev_radius, ego_history=features[EGO_HISTORY_KEY])
    expected = gate_on_comfort(model._candidate_scorer(columns), columns).argmax(dim=-1)
    assert torch.equal(pred["trajectory_mode"], expected)
    passes = columns[..., HC] > 0.5
    for sample, mode in enumerate(pred["trajectory_mode"]):
        assert passes[sample, mode] or not passes[sample].any()
