"""The re-ranker's scorer world (pie_agent.pipeline_selection): a second synthetic world PIE never trains on, whose
scored candidates extend the re-ranker's fit."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from _bench_helpers import bench_module
from navsim_ext.compat import SensorConfig
from pie_agent import pipeline_selection
from pie_agent.pipeline import PipelineConfig, generate_world
from pie_agent.pipeline_selection import (_set_summary, _world_tokens, generate_scorer_world,
                                          scorer_world_loader, scorer_world_root, scorer_world_split, stack_sets)


def _config(tmp_path: Path, scenes: int) -> PipelineConfig:
    return PipelineConfig(out=str(tmp_path), train_scenes=3, test_scenes=1, image_size="128x72", workers=1,
                          scorer_world_scenes=scenes)


@pytest.fixture(scope="module")
def worlds(tmp_path_factory):
    cfg = _config(tmp_path_factory.mktemp("scorer_world"), 3)
    generate_world(cfg)
    return cfg, generate_scorer_world(cfg)


def test_scorer_world_is_new_scenes_all_in_its_train_split(worlds):
    cfg, summary = worlds
    root = scorer_world_root(cfg)
    assert summary == {"root": str(root), "scenes": 3, "seed": cfg.seed + 1}
    assert root.parent == cfg.root.parent and root != cfg.root
    assert not _world_tokens(root) & _world_tokens(cfg.root)
    loader = scorer_world_loader(cfg, SensorConfig.build_no_sensors())
    assert sorted(loader.tokens) == sorted(_world_tokens(root))  # every scene, none held back as "test"
    assert len(scorer_world_split(cfg).scene_filter["log_names"]) == 3  # one scene per log


def test_a_scorer_world_sharing_tokens_with_the_main_world_is_refused(worlds, monkeypatch, tmp_path):
    cfg, _ = worlds
    shared = _config(tmp_path, 2)
    generate_world(shared)
    monkeypatch.setattr(pipeline_selection, "SCORER_WORLD_SEED_OFFSET", 0)  # same seed: the same logs again
    with pytest.raises(ValueError, match="shares .* scene token"):
        generate_scorer_world(shared)


def test_scorer_world_settings_are_checked(tmp_path):
    with pytest.raises(ValueError, match="scorer-world-scenes"):
        _config(tmp_path, -1)
    with pytest.raises(ValueError, match="need >= 1"):
        generate_scorer_world(_config(tmp_path, 0))
    with pytest.raises(FileNotFoundError, match="scenes.csv"):
        _world_tokens(tmp_path / "nowhere")


def test_bench_refuses_a_scorer_world_without_the_candidate_oracle(tmp_path):
    learning = bench_module("learning")
    with pytest.raises(ValueError, match="--candidate-oracle"):
        learning.main(["--out", str(tmp_path / "out"), "--scorer-world-scenes", "10"])
    assert not (tmp_path / "out" / "world").exists()  # refused before any work


def test_stacked_sets_keep_order_and_summaries_are_percent():
    first = {"epdms": np.array([[0.2, 0.9]]), "scores": np.array([[0.7, 0.1]])}  # head picks 0.2, best 0.9
    second = {"epdms": np.array([[1.0, 0.0], [0.5, 0.5]]), "scores": np.array([[0.1, 0.9], [0.3, 0.2]])}
    both = stack_sets(first, second)
    assert np.array_equal(both["epdms"][0], first["epdms"][0]) and len(both["epdms"]) == 3
    assert _set_summary(first) == {"scenes": 1, "oracle": 90.0, "head": 20.0}
    assert _set_summary(both) == {"scenes": 3, "oracle": pytest.approx(80.0), "head": pytest.approx(100 * 0.7 / 3, abs=0.01)}
