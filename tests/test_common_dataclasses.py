"""NAVSIM dataclass semantics without navsim/nuplan: sampling, trajectory, sensor config, filter, results, enums."""
from __future__ import annotations

import math
from dataclasses import fields

import numpy as np
import pytest

from navsim_ext.common import (
    Annotations,
    BoundingBoxIndex,
    Camera,
    DataError,
    LidarIndex,
    PDMResults,
    PDMResultsV1,
    SceneFilter,
    SceneFrameType,
    SensorConfig,
    StateSE2Index,
    Trajectory,
    TrajectorySampling,
)
from navsim_ext.common.se2 import absolute_to_relative_poses, quaternion_yaw, relative_to_absolute_poses

SENSORS = ["cam_f0", "cam_l0", "cam_l1", "cam_l2", "cam_r0", "cam_r1", "cam_r2", "cam_b0", "lidar_pc"]


@pytest.mark.parametrize(
    "kwargs, expected",
    [
        (dict(time_horizon=4, interval_length=0.5), (8, 4, 0.5)),
        (dict(num_poses=8, interval_length=0.5), (8, 4.0, 0.5)),
        (dict(num_poses=8, time_horizon=4.0), (8, 4.0, 0.5)),
        (dict(num_poses=40, time_horizon=4.0, interval_length=0.1), (40, 4.0, 0.1)),
        (dict(time_horizon=1.5, interval_length=0.1), (15, 1.5, 0.1)),  # 1.5/0.1 = 14.999...: rounds, not truncates
    ],
)
def test_trajectory_sampling_infers_the_third(kwargs, expected):
    sampling = TrajectorySampling(**kwargs)
    assert sampling.num_poses == expected[0]
    assert math.isclose(sampling.time_horizon, expected[1]) and math.isclose(sampling.interval_length, expected[2])
    assert sampling.step_time == sampling.interval_length


@pytest.mark.parametrize(
    "kwargs",
    [dict(), dict(num_poses=8), dict(num_poses=8, time_horizon=4, interval_length=0.4),
     dict(time_horizon=1.0, interval_length=0.3), dict(num_poses=8.0, interval_length=0.5)],
)
def test_trajectory_sampling_rejects_bad_input(kwargs):
    with pytest.raises(ValueError):
        TrajectorySampling(**kwargs)


def test_trajectory_default_sampling_and_checks():
    trajectory = Trajectory(np.zeros((8, 3), np.float32))
    assert trajectory.trajectory_sampling == TrajectorySampling(num_poses=8, interval_length=0.5)
    assert hash(trajectory.trajectory_sampling) == hash(TrajectorySampling(time_horizon=4, interval_length=0.5))
    Trajectory(np.zeros((4, 3)), TrajectorySampling(num_poses=4, interval_length=0.5))
    for poses in (np.zeros((7, 3)), np.zeros((8, 2)), np.zeros(24)):
        with pytest.raises(ValueError):
            Trajectory(poses)


def test_sensor_config_selection():
    all_sensors = SensorConfig.build_all_sensors()
    assert all_sensors.get_sensors_at_iteration(0) == SENSORS
    assert all_sensors.get_sensors_at_iteration(13) == SENSORS
    current_only = SensorConfig.build_all_sensors(include=[3])
    assert current_only.get_sensors_at_iteration(3) == SENSORS
    assert current_only.get_sensors_at_iteration(2) == []
    assert SensorConfig.build_no_sensors().get_sensors_at_iteration(3) == []
    mixed = SensorConfig(cam_f0=[2, 3], cam_l0=True, cam_l1=False, cam_l2=False, cam_r0=[3], cam_r1=False,
                         cam_r2=False, cam_b0=False, lidar_pc=[0])
    assert mixed.get_sensors_at_iteration(0) == ["cam_l0", "lidar_pc"]
    assert mixed.get_sensors_at_iteration(2) == ["cam_f0", "cam_l0"]
    assert mixed.get_sensors_at_iteration(3) == ["cam_f0", "cam_l0", "cam_r0"]


def test_scene_filter_defaults_and_checks():
    scene_filter = SceneFilter()
    assert (scene_filter.num_history_frames, scene_filter.num_future_frames) == (4, 10)
    assert scene_filter.num_frames == 14 and scene_filter.frame_interval == 14  # non-overlapping by default
    assert scene_filter.has_route is True and scene_filter.include_synthetic_scenes is False
    assert SceneFilter(num_history_frames=2, num_future_frames=3, frame_interval=1).frame_interval == 1
    for bad in (dict(num_history_frames=0), dict(num_future_frames=-1), dict(frame_interval=0)):
        with pytest.raises(ValueError):
            SceneFilter(**bad)


def test_pdm_results_fields_and_empty():
    v2 = ["no_at_fault_collisions", "drivable_area_compliance", "driving_direction_compliance",
          "traffic_light_compliance", "ego_progress", "time_to_collision_within_bound", "lane_keeping",
          "history_comfort", "multiplicative_metrics_prod", "weighted_metrics", "weighted_metrics_array", "pdm_score"]
    v1 = ["no_at_fault_collisions", "drivable_area_compliance", "ego_progress", "time_to_collision_within_bound",
          "comfort", "driving_direction_compliance", "score"]
    assert [f.name for f in fields(PDMResults)] == v2
    assert [f.name for f in fields(PDMResultsV1)] == v1
    for cls in (PDMResults, PDMResultsV1):
        empty = cls.get_empty_results()
        assert all(np.isnan(getattr(empty, f.name)) for f in fields(cls))


def test_index_enums():
    assert (StateSE2Index.X, StateSE2Index.Y, StateSE2Index.HEADING, StateSE2Index.size()) == (0, 1, 2, 3)
    assert [getattr(BoundingBoxIndex, n) for n in ("X", "Y", "Z", "LENGTH", "WIDTH", "HEIGHT", "HEADING")] == list(range(7))
    assert BoundingBoxIndex.POSITION == slice(0, 3) and BoundingBoxIndex.DIMENSION == slice(3, 6)
    assert [getattr(LidarIndex, n) for n in ("X", "Y", "Z", "INTENSITY", "RING", "ID")] == list(range(6))
    assert LidarIndex.POSITION == slice(0, 3) and len(LidarIndex) == 6
    assert (int(SceneFrameType.ORIGINAL), int(SceneFrameType.SYNTHETIC)) == (0, 1)
    box = np.arange(7.0)
    np.testing.assert_array_equal(box[BoundingBoxIndex.DIMENSION], [3.0, 4.0, 5.0])


def test_quaternion_yaw_pure_rotations_any_scale():
    for yaw in (-3.1, -1.0, 0.0, 0.5, 3.1):
        q = 2.5 * np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])  # unnormalised on purpose
        assert math.isclose(quaternion_yaw(q), yaw, abs_tol=1e-12)
    with pytest.raises(ValueError):
        quaternion_yaw([0, 0, 0, 0])


def test_quaternion_yaw_matches_pyquaternion_when_available():
    pyquaternion = pytest.importorskip("pyquaternion")
    rng = np.random.default_rng(3)
    for q in rng.normal(size=(200, 4)):
        assert math.isclose(quaternion_yaw(q), pyquaternion.Quaternion(*q).yaw_pitch_roll[0], abs_tol=1e-12)


def test_se2_relative_transform_by_hand():
    origin = np.array([1.0, 2.0, np.pi / 2])  # facing +y
    poses = np.array([[1.0, 3.0, np.pi / 2], [0.0, 2.0, -np.pi + 0.1], [1.0, 2.0, np.pi / 2]])
    relative = absolute_to_relative_poses(origin, poses)
    # (1, 3) is 1 m ahead; (0, 2) lies at global -x, i.e. 1 m to the left (+y); its heading wraps to (-pi, pi]
    np.testing.assert_allclose(relative[0], [1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(relative[1], [0.0, 1.0, np.pi / 2 + 0.1], atol=1e-12)  # -3pi/2 + 0.1 wrapped
    np.testing.assert_allclose(relative[2], [0.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(relative_to_absolute_poses(origin, relative)[:, :2], poses[:, :2], atol=1e-12)


def test_annotations_length_check_and_empty_camera():
    Annotations(np.zeros((2, 7)), ["vehicle", "bicycle"], np.zeros((2, 3)), ["a", "b"], ["c", "d"])
    with pytest.raises(DataError, match="different lengths"):
        Annotations(np.zeros((2, 7)), ["vehicle"], np.zeros((2, 3)), ["a", "b"], ["c", "d"])
    assert all(getattr(Camera(), f.name) is None for f in fields(Camera))
