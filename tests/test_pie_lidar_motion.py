"""Motion LiDAR for the re-ranker (pie_agent.lidar_motion, features.previous_lidar_histogram): an earlier frame's
returns moved into the current frame split the current ones into static and moving; the re-ranker reads both."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from _bench_helpers import bench_module
from _pie_agent_helpers import TINY, synthetic_world, use_world_maps, world_loader
from navsim_ext.common.scene import AgentInput, EgoStatus
from navsim_ext.common.sensors import Lidar
from pie_agent.candidate_scorer import (FEATURE_NAMES, MOTION_FEATURE_NAMES, CandidateScorer, candidate_features,
                                        feature_layout, load_scorer, reads_motion, save_scorer)
from pie_agent.features import PREVIOUS_LIDAR_KEY, lidar_bev_histogram, previous_lidar_histogram, to_current_frame
from pie_agent.lidar_motion import MOTION_NAMES, motion_features, split_returns


def test_to_current_frame_applies_the_earlier_pose():
    # the earlier frame's ego stood 2 m behind and turned 90 degrees left: its x axis is the current y axis
    points = np.array([[1.0, 0.0], [0.0, 3.0], [1.5, 0.7]])  # (3, 2): (1, 0, 1.5) and (0, 3, 0.7)
    moved = to_current_frame(points, np.array([-2.0, 0.0, np.pi / 2]))
    assert moved[:, 0] == pytest.approx([-2.0, 1.0, 1.5])
    assert moved[:, 1] == pytest.approx([-5.0, 0.0, 0.7])


def _input(previous_pose, previous_points, current_points, with_previous=True):
    status = [EgoStatus(np.asarray(p, dtype=np.float32), np.zeros(2), np.zeros(2), np.eye(4)[1])
              for p in ([-3.0, 0, 0], [-2.0, 0, 0], previous_pose, [0.0, 0.0, 0.0])]
    lidars = [Lidar(), Lidar(), Lidar(np.asarray(previous_points, dtype=np.float32) if with_previous else None),
              Lidar(np.asarray(current_points, dtype=np.float32))]
    return AgentInput(status, [None] * 4, lidars)


def test_previous_histogram_is_in_the_current_frame_and_refuses_a_missing_frame():
    # earlier frame 2 m behind: its return at x = 12.2 m is at 10.2 m now (row 42 of 64 1-m rows over [-32, 32])
    agent_input = _input([-2.0, 0.0, 0.0], [[12.2], [0.5], [1.0]], [[10.2], [0.5], [1.0]])
    histogram = previous_lidar_histogram(agent_input, 1, 64, 32.0)
    assert histogram.shape == (1, 64, 64) and histogram.dtype == np.float32
    assert np.argwhere(histogram[0] > 0).tolist() == [[42, 32]]
    with pytest.raises(ValueError, match="frames_back=4"):
        previous_lidar_histogram(agent_input, 4, 64, 32.0)
    with pytest.raises(ValueError, match="history frame 1 has no lidar_pc"):
        previous_lidar_histogram(agent_input, 2, 64, 32.0)  # frame 1 was not loaded
    missing = _input([-2.0, 0.0, 0.0], [[12.2], [0.5], [1.0]], [[10.2], [0.5], [1.0]], with_previous=False)
    with pytest.raises(ValueError, match="get_sensor_config"):
        previous_lidar_histogram(missing, 1, 64, 32.0)


def _grid(*cells):
    grid = torch.zeros(1, 1, 64, 64)
    for row, column in cells:
        grid[0, 0, row, column] = 0.4
    return grid


def test_split_returns_keeps_what_an_earlier_return_is_near():
    current = _grid((40, 32), (50, 20), (10, 10))
    previous = _grid((41, 33), (53, 20))  # one cell diagonal from the first; three cells from the second
    static, moving = split_returns(current, previous)
    assert torch.argwhere(static[0, 0]).tolist() == [[40, 32]]
    assert torch.argwhere(moving[0, 0]).tolist() == [[10, 10], [50, 20]]
    static, _ = split_returns(current, previous, tolerance=3)
    assert torch.argwhere(static[0, 0]).tolist() == [[40, 32], [50, 20]]
    with pytest.raises(ValueError, match="must"):
        split_returns(current, previous[:, :, :32])


def _poses():
    t = torch.arange(1, 9, dtype=torch.float32) * 0.5
    ahead = torch.stack([5.0 * t, torch.zeros(8), torch.zeros(8)], dim=-1)
    return torch.stack([ahead, torch.zeros(8, 3)])[None]  # (1, 2, 8, 3): drives on / stands still


def test_motion_features_by_hand():
    # a parked car's return at x = 12.5 m on the path (row 44) and a moving one at x = 20.5 m (row 52, was at 18.5)
    current, previous = _grid((44, 32), (52, 32)), _grid((44, 32), (50, 32))
    features = motion_features(current, previous, _poses(), bev_radius=32.0)
    assert features.shape == (1, 2, len(MOTION_NAMES))
    f = {name: features[0, :, i] for i, name in enumerate(MOTION_NAMES)}
    assert f["static_min_clearance"][0] < 0.1 and f["static_blocked_steps"][0] > 0  # drives through the parked car
    assert f["static_3"][0] < 0.1  # pose 3 (x = 10 m) covers it
    assert f["static_blocked_steps"][1] == 0 and f["static_min_clearance"][1] > 0.7  # stands 8.5 m short of it
    assert f["moving_min_clearance"][0] < 0.1 and f["moving_0"][0] > 0.9  # far at first, reached later
    alone = motion_features(current, current, _poses(), bev_radius=32.0)  # nothing moved: no moving return at all
    assert alone[0, :, MOTION_NAMES.index("moving_min_clearance")].tolist() == pytest.approx([1.0, 1.0])


def test_candidate_features_append_the_motion_columns():
    from test_pie_candidate_scorer import _lidar, _prediction, _status

    base = candidate_features(_prediction(), _status(5.0), _lidar((44, 32)), 32.0)
    both = candidate_features(_prediction(), _status(5.0), _lidar((44, 32)), 32.0, previous_lidar=_lidar((44, 32)))
    assert both.shape == (1, 2, len(MOTION_FEATURE_NAMES)) and torch.equal(both[..., :len(FEATURE_NAMES)], base)
    assert MOTION_FEATURE_NAMES[:len(FEATURE_NAMES)] == FEATURE_NAMES and len(set(MOTION_FEATURE_NAMES)) == \
        len(MOTION_FEATURE_NAMES)
    assert both[0, 0, MOTION_FEATURE_NAMES.index("static_min_clearance")] < 0.1  # the return stood still


def test_layouts_files_and_the_model_check(tmp_path):
    from pie_agent.config import PIEConfig
    from pie_agent.model.pie import PIEModel

    assert feature_layout(len(FEATURE_NAMES)) == FEATURE_NAMES
    assert feature_layout(len(MOTION_FEATURE_NAMES)) == MOTION_FEATURE_NAMES
    with pytest.raises(ValueError, match="7 features"):
        feature_layout(7)
    torch.manual_seed(0)
    scorer = CandidateScorer(len(MOTION_FEATURE_NAMES), hidden=8)
    path = save_scorer(scorer, tmp_path / "motion.pt")
    loaded = load_scorer(path)
    assert reads_motion(loaded) and not reads_motion(CandidateScorer(len(FEATURE_NAMES), hidden=8))
    saved = torch.load(path, weights_only=True)
    assert saved["feature_names"] == list(MOTION_FEATURE_NAMES)
    with pytest.raises(ValueError, match="reads the motion LiDAR"):
        PIEModel(PIEConfig.tiny(candidate_scorer_path=path))
    model = PIEModel(PIEConfig.tiny(candidate_scorer_path=path, motion_lidar_frames_back=2)).eval()
    features = {"camera_feature": torch.rand(2, 3, 64, 256), "lidar_feature": torch.rand(2, 1, 64, 64),
                "status_feature": torch.cat([torch.eye(4)[:2], torch.rand(2, 4)], dim=1)}
    with pytest.raises(KeyError, match=PREVIOUS_LIDAR_KEY):
        with torch.no_grad():
            model(features)
    features[PREVIOUS_LIDAR_KEY] = torch.rand(2, 1, 64, 64)
    with torch.no_grad():
        torch.manual_seed(1)
        pred = model(features)
    expected = loaded(candidate_features(pred, features["status_feature"], features["lidar_feature"], 32.0,
                                         previous_lidar=features[PREVIOUS_LIDAR_KEY])).argmax(dim=-1)
    assert torch.equal(pred["trajectory_mode"], expected)
    for bad in (-1, 4, 1.5):
        with pytest.raises(ValueError, match="motion_lidar_frames_back"):
            PIEConfig.tiny(motion_lidar_frames_back=bad)


def test_the_agent_reads_the_earlier_frame_from_loader_scenes(monkeypatch):
    from pie_agent.agent import PIEAgent, pie_sensor_config
    from pie_agent.candidate_selection import collect_candidates

    assert pie_sensor_config().lidar_pc == [3] and pie_sensor_config(2).lidar_pc == [1, 3]
    world = synthetic_world()
    use_world_maps(monkeypatch, world)
    agent = PIEAgent(config={**TINY, "motion_lidar_frames_back": 2})
    assert agent.get_sensor_config().lidar_pc == [1, 3] and agent.get_sensor_config().cam_f0 == [3]
    builder = agent.get_feature_builders()[0]
    assert builder.get_unique_name().endswith("_motion2")
    loader = world_loader(world, agent.get_sensor_config())
    token = loader.tokens[0]
    agent_input = loader.get_agent_input_from_token(token)
    features = builder.compute_features(agent_input)
    previous, current = features[PREVIOUS_LIDAR_KEY], features["lidar_feature"]
    assert previous.shape == current.shape and previous.dtype == torch.float32 and previous.sum() > 0
    # frame 1's cloud, moved by frame 1's pose in the current frame (the builder must not use the raw cloud)
    raw = agent_input.lidars[1].lidar_pc
    moved = lidar_bev_histogram(to_current_frame(raw, agent_input.ego_statuses[1].ego_pose), 64, 32.0)
    assert np.array_equal(previous.numpy(), moved)
    assert np.abs(agent_input.ego_statuses[1].ego_pose[:2]).max() > 0.5  # the ego moved: raw would differ
    static, moving = split_returns(current[None], previous[None])
    assert torch.equal(static + moving, (current[None] > 0).float())  # every current return is one or the other
    with pytest.warns(UserWarning, match="untrained"):
        agent.initialize()
    found = collect_candidates(agent, loader, loader.tokens[:2], progress=False)
    assert found.features.shape[-1] == len(MOTION_FEATURE_NAMES) and np.isfinite(found.features).all()
    plain = world_loader(world, pie_sensor_config())  # the current frame only: the earlier one is not there
    with pytest.raises(ValueError, match="no lidar_pc"):
        builder.compute_features(plain.get_agent_input_from_token(token))


def test_collect_from_cache_refuses_a_cache_without_the_earlier_frame():
    from test_pie_candidate_selection import _CachedSamples

    from pie_agent.candidate_selection import collect_from_cache
    from pie_agent.config import PIEConfig
    from pie_agent.model.pie import PIEModel

    config = PIEConfig.tiny(motion_lidar_frames_back=1)
    with pytest.raises(KeyError, match="build it with the same motion_lidar_frames_back"):
        collect_from_cache(PIEModel(config), _CachedSamples(config, ["a"]), progress=False)


def test_pipeline_and_bench_settings_are_checked(tmp_path):
    from pie_agent.pipeline import PipelineConfig

    with pytest.raises(ValueError, match="motion-lidar-frames-back"):
        PipelineConfig(out=str(tmp_path), motion_lidar_frames_back=4)
    with pytest.raises(ValueError, match="set by --motion-lidar-frames-back"):
        PipelineConfig(out=str(tmp_path), pie_config=("motion_lidar_frames_back=2",))  # PIE's training reads none
    learning = bench_module("learning")
    with pytest.raises(ValueError, match="--candidate-oracle"):
        learning.main(["--out", str(tmp_path / "out"), "--motion-lidar-frames-back", "2"])
    assert not (tmp_path / "out" / "world").exists()  # refused before any work


def test_bench_candidate_starts_are_parsed_and_need_the_oracle(tmp_path):
    learning = bench_module("learning")
    assert learning.parse_starts("0, 4", "--x") == [0, 4] and learning.parse_starts("", "--x") == []
    with pytest.raises(ValueError, match="--candidate-starts 'a'"):
        learning.main(["--out", str(tmp_path / "out"), "--candidate-oracle", "--candidate-starts", "a"])
    with pytest.raises(ValueError, match="--candidate-oracle"):
        learning.main(["--out", str(tmp_path / "out"), "--candidate-starts", "0"])
    assert not (tmp_path / "out" / "world").exists()  # refused before any work
