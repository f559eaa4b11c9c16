"""Candidate selection (pie_agent.candidate_selection): every candidate scored, rules evaluated from the matrix."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from _eval_helpers import SCENE_FILTER, world_fixture
from _pie_agent_helpers import TINY, synthetic_world, use_world_maps, world_loader
from pie_agent.candidate_selection import (CandidateSet, collect_candidates, collect_from_cache, score_candidates,
                                           selection_report)


def test_selection_report_by_hand():
    # 2 scenes x 3 candidates. Scene 0: the head picks 1 (EPDMS 0.2), the best is 0 (0.9, no point off the predicted
    # drivable area). Scene 1: the head picks the best (1.0).
    epdms = np.array([[0.9, 0.2, 0.5], [0.1, 1.0, 0.3]])
    scores = np.array([[0.3, 0.6, 0.5], [0.2, 0.9, 0.1]])
    off = np.array([[0, 4, 7], [0, 2, 0]])
    report = selection_report(epdms, scores, off)
    assert report["oracle"] == pytest.approx(95.0) and report["head"] == pytest.approx(60.0)
    assert report["candidate_mean"] == pytest.approx(100 * epdms.mean(), abs=0.01)
    # drivable over all: scene 0 -> candidate 0 (0 off), scene 1 -> the fewest-off (0 and 2) with the higher score: 0
    assert report["drivable"] == pytest.approx(50.0)
    # among the 3 best-scoring = all three here; top-3 equals the full rule
    assert report["drivable_top3"] == report["drivable"]
    assert report["head_is_best"] == 0.5 and report["scenes_with_a_perfect_candidate"] == 0.5
    with pytest.raises(ValueError, match="same non-empty"):
        selection_report(epdms[:, :2], scores, off)


def test_drivable_top_k_only_looks_at_the_best_scoring():
    epdms = np.array([[0.2, 0.4, 0.9, 0.0]])
    scores = np.array([[0.9, 0.8, 0.1, 0.7]])
    off = np.array([[3, 1, 0, 1]])  # the clean candidate has the lowest score
    report = selection_report(epdms, scores, off)
    assert report["drivable"] == pytest.approx(90.0)  # all four: picks the clean one
    assert report["drivable_top3"] == pytest.approx(40.0)  # among 0, 1, 3: fewest off = 1 and 3, best score 1


@pytest.fixture(scope="module")
def eval_world(tmp_path_factory):
    yield from world_fixture(tmp_path_factory)


def test_score_candidates_scores_each_index_and_resumes(eval_world, tmp_path):
    from hydra.utils import instantiate

    from navsim_ext.compat import SceneLoader, SensorConfig

    world = Path(eval_world["root"]) / "world"
    loader = SceneLoader(world / "navsim_logs" / "synthetic", world / "sensor_blobs" / "synthetic",
                         instantiate(SCENE_FILTER), sensor_config=SensorConfig.build_no_sensors())
    tokens = sorted(loader.tokens)[:4]
    human = [loader.get_scene_from_token(t).get_future_trajectory(8).poses for t in tokens]  # the log replay
    steps = np.arange(1, 9, dtype=np.float64)
    sideways = np.stack([steps * 0.5, steps * 6.0, np.full(8, np.pi / 2.5)], axis=-1)  # off the road quickly
    candidates = np.stack([np.stack([h, sideways]) for h in human])  # (N, 2, 8, 3)
    found = CandidateSet(tokens, candidates, np.zeros((len(tokens), 2)), np.zeros((len(tokens), 2), dtype=int),
                         np.zeros((len(tokens), 2, 1)))
    epdms = score_candidates(found, tmp_path / "c", eval_world["metric_cache"], eval_world["split"])
    assert epdms.shape == (len(tokens), 2) and np.isfinite(epdms).all()
    assert (epdms[:, 1] == 0.0).all()  # leaving the drivable area zeroes EPDMS
    assert (epdms[:, 0] > 0.5).all()  # the human's own trajectory scores well
    again = score_candidates(found, tmp_path / "c", eval_world["metric_cache"], eval_world["split"], resume=True)
    assert np.array_equal(again, epdms)
    from pie_agent.candidate_scorer import SUBSCORE_NAMES
    from pie_agent.candidate_selection import candidate_metrics

    subscores = candidate_metrics(tmp_path / "c", tokens, 2, ("score",) + SUBSCORE_NAMES)
    assert subscores.shape == (len(tokens), 2, 1 + len(SUBSCORE_NAMES))
    assert np.array_equal(subscores[..., 0], epdms)
    dac = subscores[..., 1 + SUBSCORE_NAMES.index("drivable_area_compliance")]
    assert (dac[:, 1] == 0.0).all() and (dac[:, 0] == 1.0).all()  # the sideways one is what leaves the road
    with pytest.raises(ValueError, match="not validly scored"):
        candidate_metrics(tmp_path / "c", tokens + ["not_a_token"], 2)


def test_collect_candidates_of_a_tiny_agent(monkeypatch):
    from pie_agent.agent import PIEAgent

    world = synthetic_world()
    use_world_maps(monkeypatch, world)
    agent = PIEAgent(config=TINY)
    with pytest.warns(UserWarning, match="untrained"):
        agent.initialize()
    loader = world_loader(world, agent.get_sensor_config())
    found = collect_candidates(agent, loader, loader.tokens[:2], progress=False)
    k, p = agent.config.num_anchors, agent.config.num_poses
    assert found.candidates.shape == (2, k, p, 3) and found.scores.shape == (2, k)
    assert found.off_drivable.shape == (2, k) and (0 <= found.off_drivable).all()
    assert (found.off_drivable <= 5 * p).all()
    again = collect_candidates(agent, loader, loader.tokens[:2], progress=False, keep=("agent_states", "agent_labels"))
    assert np.array_equal(again.candidates, found.candidates)  # seeded noise, and keeping predictions changes nothing
    assert again.kept["agent_states"].shape == (2, agent.config.num_bounding_boxes, 5) and found.kept == {}
    assert again.kept["agent_labels"].shape == (2, agent.config.num_bounding_boxes)
    with pytest.raises(KeyError, match="predicts no \\['dense_agent_states'\\]"):
        collect_candidates(agent, loader, loader.tokens[:1], progress=False, keep=("dense_agent_states",))
    with pytest.raises(ValueError, match="no candidates"):
        collect_candidates(PIEAgent(config={**TINY, "diffusion_head": False}), loader, loader.tokens[:1])
    # with the ego history: the same features, the tracked path's columns, then the exact HC checks of each
    # candidate from the scene's own ego history
    from navsim_ext.pdm.ego_comfort import candidate_comfort_checks, ego_history_array
    from pie_agent.candidate_comfort import COMFORT_FEATURE_NAMES
    from pie_agent.candidate_scorer import EGO_HISTORY_NAMES, FEATURE_NAMES

    comfort = collect_candidates(agent, loader, loader.tokens[:2], progress=False, comfort=True)
    assert comfort.features.shape[-1] == len(FEATURE_NAMES + EGO_HISTORY_NAMES)
    assert np.array_equal(comfort.features[..., :len(FEATURE_NAMES)], found.features)
    for row, token in enumerate(loader.tokens[:2]):
        history = ego_history_array(loader.get_agent_input_from_token(token).ego_statuses)
        checks = candidate_comfort_checks(comfort.candidates[row], history)
        np.testing.assert_array_equal(comfort.features[row, :, -len(COMFORT_FEATURE_NAMES) + 1:],
                                      checks.astype(np.float32))


class _CachedSamples(torch.utils.data.Dataset):
    """Stands in for CacheOnlyDataset: ``tokens`` and (features, targets) items."""

    def __init__(self, config, tokens):
        self.tokens = list(tokens)
        generator = torch.Generator().manual_seed(0)
        self.items = [({"camera_feature": torch.rand(3, config.camera_height, config.camera_width, generator=generator),
                        "lidar_feature": torch.rand(1, config.lidar_resolution, config.lidar_resolution,
                                                    generator=generator),
                        "status_feature": torch.tensor([0.0, 1.0, 0.0, 0.0, 4.0, 0.0, 0.0, 0.0])}, {})
                      for _ in self.tokens]

    def __len__(self):
        return len(self.tokens)

    def __getitem__(self, index):
        return self.items[index]


def test_collect_from_cache_batches_like_the_scene_path():
    from pie_agent.candidate_scorer import FEATURE_NAMES
    from pie_agent.config import PIEConfig
    from pie_agent.model.pie import PIEModel

    config = PIEConfig.tiny()
    torch.manual_seed(0)
    model = PIEModel(config).train()
    data = _CachedSamples(config, ["a", "b", "c"])
    found = collect_from_cache(model, data, batch_size=2, progress=False)
    assert model.training  # restored
    assert found.tokens == ["a", "b", "c"] and found.candidates.shape == (3, config.num_anchors, config.num_poses, 3)
    assert found.features.shape == (3, config.num_anchors, len(FEATURE_NAMES)) and np.isfinite(found.features).all()
    again = collect_from_cache(model, data, batch_size=2, progress=False, keep=("agent_states",))
    assert np.array_equal(again.scores, found.scores)
    assert again.kept["agent_states"].shape == (3, config.num_bounding_boxes, 5)  # both batches, stacked
    with pytest.raises(ValueError, match="empty"):
        collect_from_cache(model, _CachedSamples(config, []), progress=False)
    with pytest.raises(KeyError, match="ego_history_feature"):  # a cache written before the history feature
        collect_from_cache(model, data, batch_size=2, progress=False, comfort=True)
