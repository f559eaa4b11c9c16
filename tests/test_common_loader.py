"""SceneLoader on a hand-made OpenScene dataset: token selection and Scene / AgentInput contents by hand.

Dataset (tests/_common_helpers.py): 2 logs x 20 frames at 2 Hz; frames 6 and 13 of each log have no route;
the ego drives a constant-speed, constant-yaw-rate arc, so k frames after a frame the ego is at
((v/w) sin(w k dt), (v/w)(1 - cos(w k dt))) with heading w k dt in that frame's ego frame.
"""
from __future__ import annotations

import numpy as np
import pytest

from _common_helpers import arc_pose, make_openscene_dataset
from navsim_ext.common import AgentInput, Camera, Lidar, SceneFilter, SceneLoader, SensorConfig


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return make_openscene_dataset(tmp_path_factory.mktemp("openscene"), with_sensors=False)


def _loader(dataset, **filter_kwargs):
    return SceneLoader(dataset["data_path"], dataset["sensor_path"], SceneFilter(**filter_kwargs))


def _tokens(dataset, log_index, frame_indices):
    frames = dataset["frames"][dataset["log_names"][log_index]]
    return [frames[i]["token"] for i in frame_indices]


def _arc_offset(motion, steps):
    """Hand-computed pose ``steps`` frames later, in the ego frame of the reference frame."""
    v, w, t = motion["speed"], motion["yaw_rate"], steps * motion["dt"]
    return np.array([(v / w) * np.sin(w * t), (v / w) * (1 - np.cos(w * t)), w * t])


def test_default_filter_one_window_per_log(dataset):
    # 14-frame windows every 14 frames: [0, 14) kept (current frame 3), [14, 20) too short
    loader = _loader(dataset)
    assert loader.tokens == _tokens(dataset, 0, [3]) + _tokens(dataset, 1, [3])
    assert len(loader) == 2 and loader[1] == loader.tokens[1]


def test_frame_interval_and_has_route(dataset):
    # starts 0..6 give full windows -> current frames 3..9; frame 6 has no route
    with_route = _loader(dataset, frame_interval=1)
    assert with_route.tokens == _tokens(dataset, 0, [3, 4, 5, 7, 8, 9]) + _tokens(dataset, 1, [3, 4, 5, 7, 8, 9])
    no_route_filter = _loader(dataset, frame_interval=1, has_route=False)
    assert no_route_filter.tokens == _tokens(dataset, 0, range(3, 10)) + _tokens(dataset, 1, range(3, 10))
    every_other = _loader(dataset, frame_interval=2)
    assert every_other.tokens == _tokens(dataset, 0, [3, 5, 7, 9]) + _tokens(dataset, 1, [3, 5, 7, 9])


def test_short_windows(dataset):
    # 2 history + 3 future, windows every 5: current frames 1, 6 (no route), 11, 16
    loader = _loader(dataset, num_history_frames=2, num_future_frames=3)
    assert loader.tokens == _tokens(dataset, 0, [1, 11, 16]) + _tokens(dataset, 1, [1, 11, 16])


def test_max_scenes_log_names_tokens(dataset):
    assert _loader(dataset, frame_interval=1, max_scenes=5).tokens == _tokens(dataset, 0, [3, 4, 5, 7, 8])
    assert _loader(dataset, frame_interval=1, max_scenes=7).tokens == (
        _tokens(dataset, 0, [3, 4, 5, 7, 8, 9]) + _tokens(dataset, 1, [3])
    )
    second_log = dataset["log_names"][1]
    assert _loader(dataset, frame_interval=1, log_names=[second_log]).tokens == _tokens(dataset, 1, [3, 4, 5, 7, 8, 9])
    wanted = _tokens(dataset, 1, [8]) + _tokens(dataset, 0, [4]) + _tokens(dataset, 0, [0, 6])  # 0: never current
    assert _loader(dataset, frame_interval=1, tokens=wanted).tokens == _tokens(dataset, 0, [4]) + _tokens(dataset, 1, [8])
    per_log = _loader(dataset, frame_interval=2).get_tokens_list_per_log()
    assert per_log == {name: _tokens(dataset, i, [3, 5, 7, 9]) for i, name in enumerate(dataset["log_names"])}


@pytest.mark.parametrize("log_index", [0, 1])
def test_scene_fields_by_hand(dataset, log_index):
    log_name = dataset["log_names"][log_index]
    frames, motion = dataset["frames"][log_name], dataset["motion"][log_name]
    token = frames[5]["token"]  # window [2, 16)
    scene = _loader(dataset, frame_interval=1).get_scene_from_token(token)
    meta = scene.scene_metadata
    assert (meta.log_name, meta.scene_token, meta.map_name, meta.initial_token) == (
        log_name, frames[0]["scene_token"], "us-nv-las-vegas-strip", token)
    assert (meta.num_history_frames, meta.num_future_frames) == (4, 10)
    assert meta.corresponding_original_scene is None and meta.corresponding_original_initial_token is None
    assert scene.map_api is None  # no NUPLAN_MAPS_ROOT in tests (see test_common_map_api.py)
    assert [f.token for f in scene.frames] == [frames[i]["token"] for i in range(2, 16)]
    headings = []
    for offset, frame in enumerate(scene.frames):
        k = 2 + offset
        source = frames[k]
        assert frame.timestamp == source["timestamp"] == frames[0]["timestamp"] + k * 500_000
        assert frame.roadblock_ids == source["roadblock_ids"] and frame.traffic_lights == [(1000 + k, bool(k % 2))]
        expected_pose = arc_pose(motion, k * 0.5)
        ego = frame.ego_status
        assert ego.in_global_frame is True and ego.ego_pose.dtype == np.float64
        np.testing.assert_allclose(ego.ego_pose[:2], expected_pose[:2], atol=1e-9)
        assert np.isclose(np.cos(ego.ego_pose[2] - expected_pose[2]), 1.0) and -np.pi < ego.ego_pose[2] <= np.pi
        headings.append(ego.ego_pose[2])
        assert ego.ego_velocity.dtype == np.float32 and ego.ego_acceleration.dtype == np.float32
        np.testing.assert_allclose(ego.ego_velocity, [motion["speed"], 0.0], rtol=1e-6)
        np.testing.assert_allclose(ego.ego_acceleration, [0.0, motion["speed"] * motion["yaw_rate"]], rtol=1e-6)
        np.testing.assert_array_equal(ego.driving_command, [1, 0, 0, 0] if log_index == 0 else [0, 0, 1, 0])
        np.testing.assert_array_equal(frame.annotations.boxes, source["anns"]["gt_boxes"])
        assert list(frame.annotations.names) == ["vehicle", "pedestrian", "bicycle"]
        assert frame.annotations.track_tokens == frames[0]["anns"]["track_tokens"]  # stable across frames
        assert frame.cameras.cam_f0 == Camera() and frame.lidar == Lidar()
    assert np.ptp(headings) > np.pi  # global heading crossed +-pi inside the window: wrapping is exercised


@pytest.mark.parametrize("log_index", [0, 1])
def test_future_and_history_trajectories_by_hand(dataset, log_index):
    log_name = dataset["log_names"][log_index]
    motion = dataset["motion"][log_name]
    scene = _loader(dataset, frame_interval=1).get_scene_from_token(dataset["frames"][log_name][4]["token"])
    future = scene.get_future_trajectory()
    assert future.poses.shape == (10, 3)
    sampling = future.trajectory_sampling
    assert (sampling.num_poses, sampling.interval_length, sampling.time_horizon) == (10, 0.5, 5.0)
    np.testing.assert_allclose(future.poses, [_arc_offset(motion, k) for k in range(1, 11)], atol=1e-9)
    np.testing.assert_allclose(scene.get_future_trajectory(8).poses, future.poses[:8])
    history = scene.get_history_trajectory()
    assert history.trajectory_sampling.num_poses == 4
    np.testing.assert_allclose(history.poses, [_arc_offset(motion, k) for k in (-3, -2, -1, 0)], atol=1e-9)
    np.testing.assert_allclose(scene.get_history_trajectory(2).poses, [_arc_offset(motion, k) for k in (-1, 0)],
                               atol=1e-9)


def test_agent_input_from_loader_and_from_scene(dataset):
    log_name = dataset["log_names"][1]
    motion = dataset["motion"][log_name]
    loader = _loader(dataset, frame_interval=1)
    token = dataset["frames"][log_name][7]["token"]
    agent_input = loader.get_agent_input_from_token(token)
    assert isinstance(agent_input, AgentInput)
    assert len(agent_input.ego_statuses) == len(agent_input.cameras) == len(agent_input.lidars) == 4
    for index, status in enumerate(agent_input.ego_statuses):
        assert status.in_global_frame is False and status.ego_pose.dtype == np.float32
        np.testing.assert_allclose(status.ego_pose, _arc_offset(motion, index - 3), atol=1e-5)
        np.testing.assert_allclose(status.ego_velocity, [motion["speed"], 0.0], rtol=1e-6)
        np.testing.assert_array_equal(status.driving_command, [0, 0, 1, 0])
    np.testing.assert_array_equal(agent_input.ego_statuses[-1].ego_pose, [0.0, 0.0, 0.0])
    assert all(c.cam_f0 == Camera() and c.cam_b0 == Camera() for c in agent_input.cameras)
    assert all(lidar.lidar_pc is None for lidar in agent_input.lidars)
    from_scene = loader.get_scene_from_token(token).get_agent_input()
    for a, b in zip(agent_input.ego_statuses, from_scene.ego_statuses):
        assert b.ego_pose.dtype == np.float64  # NAVSIM: float64 from a Scene, float32 from log dicts
        np.testing.assert_allclose(a.ego_pose, b.ego_pose, atol=1e-5)
        np.testing.assert_array_equal(a.ego_acceleration, b.ego_acceleration)


def test_default_sensor_config_is_no_sensors(dataset):
    loader = SceneLoader(dataset["data_path"], dataset["sensor_path"], SceneFilter())
    # this dataset has no sensor files at all: anything that tried to read one would raise
    scene = loader.get_scene_from_token(loader.tokens[0])
    assert all(frame.lidar.lidar_pc is None for frame in scene.frames)
    assert loader._sensor_config == SensorConfig.build_no_sensors()
