"""pie_agent.cli.fit_candidate_scorer: feature cache + metric cache of a small world -> a re-ranker file PIE loads."""
from __future__ import annotations

import json

import pytest
import torch

from _pie_agent_helpers import TINY, synthetic_world, use_world_maps, world_loader
from pie_agent.candidate_scorer import EGO_HISTORY_NAMES
from pie_agent.candidate_scorer import FEATURE_NAMES


@pytest.fixture(scope="module")
def caches(tmp_path_factory):
    from navsim_ext.evaluation import SceneSplit
    from navsim_ext.pdm.caching import cache_split
    from navsim_ext.training.dataset import Dataset
    from pie_agent.agent import PIEAgent

    monkeypatch = pytest.MonkeyPatch()
    world = synthetic_world()
    use_world_maps(monkeypatch, world)
    root = tmp_path_factory.mktemp("scorer_cli")
    torch.manual_seed(0)
    agent = PIEAgent(config=TINY, require_map=True)
    torch.save(agent.state_dict(), root / "pie.pt")
    loader = world_loader(world, agent.get_sensor_config())
    Dataset(loader, agent.get_feature_builders(), agent.get_target_builders(), cache_path=str(root / "features"),
            show_progress=False).cache_dataset()
    split = SceneSplit(str(world / "navsim_logs" / "synthetic"),
                       {"_target_": "navsim_ext.compat.SceneFilter", "num_history_frames": 4,
                        "num_future_frames": 10, "frame_interval": 1, "has_route": False})
    summary = cache_split(split, str(root / "metric"), worker="sequential", show_progress=False)
    assert not summary["failed"]
    yield root
    monkeypatch.undo()


def test_fit_cli_writes_a_scorer_that_pie_loads(caches, capsys):
    from pie_agent.cli.fit_candidate_scorer import main
    from pie_agent.config import PIEConfig
    from pie_agent.model.pie import PIEModel

    out = caches / "scorer.pt"
    args = ["--checkpoint", str(caches / "pie.pt"), "--preset", "tiny", "--feature-cache", str(caches / "features"),
            "--metric-cache", str(caches / "metric"), "--inference-start", "0", "--epochs", "5",
            "--work", str(caches / "work"), "--out", str(out)]
    assert main(args) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["scenes"] >= 2 and 0.0 <= summary["head_epdms"] <= summary["oracle_epdms"] <= 100.0
    # the cross-validated estimate: one fold per scene when there are fewer scenes than the 5 folds asked for
    assert summary["cv_folds"] == min(5, summary["scenes"]) and 0.0 <= summary["cv_pick_epdms"] <= summary["oracle_epdms"]
    assert summary["epoch_selection"] == "pick" and summary["held_out_pick_epdms"] is not None
    saved = torch.load(out, weights_only=True)
    assert saved["metadata"]["inference_start_timestep"] == 0
    assert saved["feature_names"] == list(FEATURE_NAMES + EGO_HISTORY_NAMES)  # tracked path + history comfort by default
    model = PIEModel(PIEConfig.tiny(candidate_scorer_path=str(out), inference_start_timestep=0))
    assert model._candidate_scorer is not None
    assert main([*args[:-1], str(caches / "plain.pt"), "--no-ego-history"]) == 0
    capsys.readouterr()
    assert torch.load(caches / "plain.pt", weights_only=True)["feature_names"] == list(FEATURE_NAMES)
    assert main(args) == 0  # a rerun resumes the finished journals
    capsys.readouterr()
    assert main([*args[:-1], str(caches / "last.pt"), "--epoch-selection", "last", "--cv-folds", "0"]) == 0
    summary = json.loads(capsys.readouterr().out)  # nothing held out, no cross-validation asked for
    assert summary["held_out_pick_epdms"] is None and summary["cv_pick_epdms"] is None and summary["cv_folds"] == 0
    assert main([*args[:-1], str(caches / "heads.pt"), "--subscores"]) == 0  # same journals, sub-score heads too
    assert json.loads(capsys.readouterr().out)["selection"] == "sum"
    saved = torch.load(caches / "heads.pt", weights_only=True)
    assert saved["selection"] == "sum" and len(saved["subscore_names"]) == 8
    assert main([*args[:-1], str(caches / "ensemble.pt"), "--members", "2"]) == 0  # two seeds, one file
    summary = json.loads(capsys.readouterr().out)
    assert summary["members"] == 2 and len(summary["held_out_pick_epdms"]) == 2
    model = PIEModel(PIEConfig.tiny(candidate_scorer_path=str(caches / "ensemble.pt"), inference_start_timestep=0))
    assert len(model._candidate_scorer.members) == 2


def test_fit_cli_refuses_bad_input(caches, tmp_path):
    from pie_agent.cli.fit_candidate_scorer import main

    base = ["--checkpoint", str(caches / "pie.pt"), "--preset", "tiny", "--feature-cache", str(caches / "features"),
            "--work", str(tmp_path / "w"), "--out", str(tmp_path / "s.pt")]
    with pytest.raises(SystemExit, match="add --subscores"):
        main([*base, "--metric-cache", str(caches / "metric"), "--selection", "subscores"])
    with pytest.raises(SystemExit, match="at least 2"):
        main([*base, "--metric-cache", str(caches / "metric"), "--scenes", "1"])
    with pytest.raises(SystemExit, match="--cv-folds 1"):
        main([*base, "--metric-cache", str(caches / "metric"), "--cv-folds", "1"])
    with pytest.raises(SystemExit, match="--members 0"):
        main([*base, "--metric-cache", str(caches / "metric"), "--members", "0"])
    (tmp_path / "empty_metric").mkdir()
    with pytest.raises(FileNotFoundError, match="empty_metric: no metadata"):
        main([*base, "--metric-cache", str(tmp_path / "empty_metric")])


def test_fit_cli_with_the_motion_lidar(caches, capsys):
    from navsim_ext.training.dataset import Dataset
    from pie_agent.agent import PIEAgent
    from pie_agent.candidate_scorer import MOTION_FEATURE_NAMES
    from pie_agent.cli.fit_candidate_scorer import main
    from pie_agent.config import PIEConfig
    from pie_agent.model.pie import PIEModel

    motion = {**TINY, "motion_lidar_frames_back": 2}
    agent = PIEAgent(config=motion, require_map=True)
    loader = world_loader(synthetic_world(), agent.get_sensor_config())
    Dataset(loader, agent.get_feature_builders(), agent.get_target_builders(),
            cache_path=str(caches / "features_motion"), show_progress=False).cache_dataset()
    out = caches / "motion.pt"
    args = ["--checkpoint", str(caches / "pie.pt"), "--preset", "tiny", "--metric-cache", str(caches / "metric"),
            "--inference-start", "0", "--epochs", "5", "--work", str(caches / "work"), "--out", str(out),
            "--motion-lidar-frames-back", "2"]
    assert main([*args, "--feature-cache", str(caches / "features_motion")]) == 0
    capsys.readouterr()
    assert torch.load(out, weights_only=True)["feature_names"] == list(MOTION_FEATURE_NAMES + EGO_HISTORY_NAMES)
    model = PIEModel(PIEConfig.tiny(candidate_scorer_path=str(out), motion_lidar_frames_back=2))
    assert model._candidate_scorer.net[0].in_features == len(MOTION_FEATURE_NAMES + EGO_HISTORY_NAMES)
    with pytest.raises(SystemExit, match="motion_lidar_frames_back=2"):  # the plain cache lacks the earlier frame
        main([*args, "--feature-cache", str(caches / "features")])
