"""PIE feature / target builders on loader Scenes of a generated world, and their pure building blocks."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from _pie_agent_helpers import synthetic_world, use_world_maps, world_loader
from navsim_ext.common.errors import MapUnavailableError
from pie_agent.agent import pie_sensor_config
from pie_agent.bev_semantic import VEHICLE, ego_to_pixel, rasterize_boxes
from pie_agent.candidate_comfort import EGO_HISTORY_KEY
from pie_agent.config import PIEConfig
from pie_agent.features import PIEFeatureBuilder, lidar_bev_histogram, stitch_cameras
from pie_agent.targets import PIETargetBuilder, action_label, select_vehicles

SMALL = PIEConfig.small()
TINY = PIEConfig.tiny()


@pytest.fixture(scope="module")
def world():
    return synthetic_world()


@pytest.fixture()
def scenes(world, monkeypatch):
    use_world_maps(monkeypatch, world)
    loader = world_loader(world, pie_sensor_config())
    assert len(loader) >= 2
    return [loader.get_scene_from_token(t) for t in loader.tokens]


@pytest.mark.parametrize("config", [SMALL, TINY], ids=["small", "tiny"])
def test_features_have_documented_keys_shapes_dtypes(scenes, config):
    builder = PIEFeatureBuilder(config)
    for scene in scenes:
        agent_input = scene.get_agent_input()
        features = builder.compute_features(agent_input)
        assert set(features) == {"camera_feature", "lidar_feature", "status_feature", EGO_HISTORY_KEY}
        assert features["camera_feature"].shape == (3, config.camera_height, config.camera_width)
        assert features["lidar_feature"].shape == (1, config.lidar_resolution, config.lidar_resolution)
        assert features["status_feature"].shape == (8,)
        assert all(features[k].dtype == torch.float32 for k in ("camera_feature", "lidar_feature", "status_feature"))
        history = features[EGO_HISTORY_KEY]  # float64 rows of every history frame, the last one the current
        assert history.dtype == torch.float64 and history.shape == (len(agent_input.ego_statuses), 7)
        np.testing.assert_array_equal(history[-1, 3:5].numpy(), agent_input.ego_statuses[-1].ego_velocity)
        camera, lidar = features["camera_feature"], features["lidar_feature"]
        assert 0.0 <= float(camera.min()) and float(camera.max()) <= 1.0 and float(camera.std()) > 0.01
        assert 0.0 <= float(lidar.min()) and float(lidar.max()) <= 1.0 and float(lidar.sum()) > 0
        status = agent_input.ego_statuses[-1]
        expected = np.concatenate([status.driving_command, status.ego_velocity, status.ego_acceleration])
        np.testing.assert_allclose(features["status_feature"].numpy(), expected, rtol=1e-6)


def test_feature_builder_names_the_missing_sensor(scenes):
    agent_input = scenes[0].get_agent_input()
    agent_input.cameras[-1].cam_l0.image = None
    with pytest.raises(ValueError, match="cam_l0"):
        PIEFeatureBuilder(TINY).compute_features(agent_input)


def test_targets_have_documented_keys_shapes_dtypes_and_content(scenes):
    builder = PIETargetBuilder(None, SMALL)
    for scene in scenes:
        targets = builder.compute_targets(scene)
        n = SMALL.num_bounding_boxes
        assert targets["trajectory"].shape == (8, 3) and targets["trajectory"].dtype == torch.float32
        assert targets["agent_states"].shape == (n, 5) and targets["agent_states"].dtype == torch.float32
        assert targets["agent_labels"].shape == (n,) and targets["agent_labels"].dtype == torch.bool
        assert targets["agent_velocities"].shape == (n, 2) and targets["agent_velocities"].dtype == torch.float32
        assert targets["bev_semantic_map"].shape == SMALL.bev_semantic_frame
        assert targets["bev_semantic_map"].dtype == torch.int64
        assert targets["action_label"].shape == () and targets["action_label"].dtype == torch.int64
        np.testing.assert_allclose(targets["trajectory"].numpy(), scene.get_future_trajectory(8).poses, atol=1e-5)

        current = scene.frames[3]
        boxes, names = current.annotations.boxes, list(current.annotations.names)
        inside = [i for i, name in enumerate(names) if name == "vehicle" and np.all(np.abs(boxes[i, :2]) <= 32)]
        labels = targets["agent_labels"].numpy()
        assert labels.sum() == min(n, len(inside)) and labels[: labels.sum()].all()
        states = targets["agent_states"].numpy()[labels]
        distances = np.hypot(states[:, 0], states[:, 1])
        assert np.all(np.diff(distances) >= -1e-6)
        for state, velocity in zip(states, targets["agent_velocities"].numpy()[labels]):
            match = int(np.argmin(np.abs(boxes[:, :2] - state[:2]).sum(1)))
            np.testing.assert_allclose(state, boxes[match, [0, 1, 6, 3, 4]], atol=1e-5)
            np.testing.assert_allclose(velocity, current.annotations.velocity_3d[match, :2], atol=1e-5)

        command = np.asarray(current.ego_status.driving_command)
        assert int(targets["action_label"]) == (int(np.argmax(command)) if command[:3].max() > 0.5 else -1)
        semantic = targets["bev_semantic_map"].numpy()
        assert semantic.min() >= 0 and semantic.max() <= 6
        assert (semantic == 1).mean() > 0.05  # the ego stands on a road: some of it is drawn


def test_bev_map_paints_vehicles_where_their_boxes_are(scenes):
    frame = (128, 256)  # the paper's 0.25 m grid
    targets = PIETargetBuilder(None, PIEConfig.paper()).compute_targets(scenes[0])
    semantic = targets["bev_semantic_map"].numpy()
    ahead = [s for s in targets["agent_states"].numpy()[targets["agent_labels"].numpy()]
             if 2 < s[0] < 30 and abs(s[1]) < 30]
    assert ahead, "the generated scene should have a vehicle ahead"
    for x, y, *_ in ahead:
        column, row = ego_to_pixel(np.array([[x, y]]), frame, 32.0)[0]
        assert semantic[row, column] == VEHICLE


def test_missing_map_is_a_clear_error_or_boxes_only(world, monkeypatch):
    monkeypatch.delenv("NUPLAN_MAPS_ROOT", raising=False)
    from navsim_ext.common.map_api import clear_map_cache

    clear_map_cache()
    loader = world_loader(world, pie_sensor_config())
    scene = loader.get_scene_from_token(loader.tokens[0])
    with pytest.raises(MapUnavailableError, match=scene.scene_metadata.initial_token):
        PIETargetBuilder(None, TINY).compute_targets(scene)
    with pytest.warns(UserWarning, match="no map"):
        semantic = PIETargetBuilder(None, TINY, require_map=False).compute_targets(scene)["bev_semantic_map"]
    assert set(np.unique(semantic.numpy())) <= {0, 4, 5, 6}


def test_lidar_histogram_bins_rows_by_x_and_columns_by_y():
    # resolution 64 over [-32, 32]: 1 m cells; cell index = floor(coordinate + 32)
    points = np.array([[10.5, -5.5, 1.0]] * 7 + [[-20.2, 3.3, 0.5]] + [[0.0, 0.0, 0.1], [1.0, 1.0, 150.0]]).T
    hist = lidar_bev_histogram(np.vstack([points, np.zeros((3, points.shape[1]))]), 64, 32.0)
    assert hist.shape == (1, 64, 64)
    assert hist[0, 42, 26] == 1.0  # 7 points clipped at 5 -> 5 / 5
    assert hist[0, 11, 35] == pytest.approx(0.2)
    assert hist.sum() == pytest.approx(1.2)  # the ground point (z 0.1) and the one above 100 m are dropped


def test_stitching_drops_transfuser_crops_and_keeps_left_to_right_order():
    def camera(value):
        image = np.full((1080, 1920, 3), value, dtype=np.uint8)
        image[:28] = image[-28:] = 255  # rows Transfuser crops away
        return image

    left, front, right = camera(0), camera(100), camera(200)
    left[:, :416] = left[:, -416:] = 255
    right[:, :416] = right[:, -416:] = 255
    strip = stitch_cameras(left, front, right, 64, 256) * 255.0
    assert strip.shape == (3, 64, 256)
    assert strip.max() < 201  # no cropped (white) pixel survived
    # widths 1088 | 1920 | 1088 of 4096: left ~ first 68 columns, right ~ last 68
    assert np.allclose(strip[:, :, :60], 0) and np.allclose(strip[:, :, 80:170], 100) and np.allclose(strip[:, :, -60:], 200)


def test_vehicle_selection_and_action_label():
    boxes = np.array([[20, 0, 0, 4, 2, 1.5, 0.1], [5, 1, 0, 4, 2, 1.5, 0.2], [40, 0, 0, 4, 2, 1.5, 0],
                      [3, 3, 0, 1, 1, 1, 0]], dtype=np.float32)
    names = ["vehicle", "vehicle", "vehicle", "pedestrian"]
    velocities = np.array([[1, 0, 0], [2, 0, 0], [3, 0, 0], [4, 0, 0]], dtype=np.float32)
    states, labels, agent_velocities = select_vehicles(boxes, names, velocities, 3, 32.0)
    assert labels.tolist() == [True, True, False]
    np.testing.assert_allclose(states[0], [5, 1, 0.2, 4, 2])
    np.testing.assert_allclose(agent_velocities[:2], [[2, 0], [1, 0]])
    assert [action_label(c) for c in ([1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1], [0, 0, 0, 0])] == \
        [0, 1, 2, -1, -1]


def test_vehicle_selection_of_a_frame_without_annotations():
    # The loader gives an empty frame (0, 7) boxes and (0, 3) velocities; reshape(0, -1) would raise.
    states, labels, agent_velocities = select_vehicles(np.zeros((0, 7)), [], np.zeros((0, 3)), 4, 32.0)
    assert states.shape == (4, 5) and agent_velocities.shape == (4, 2) and not labels.any()
    assert not states.any() and not agent_velocities.any()


def test_box_rasterisation_uses_transfuser_pixel_convention():
    canvas = np.zeros((128, 256), dtype=np.int64)
    rasterize_boxes(canvas, np.array([[10.0, 5.0, 0, 4.0, 2.0, 1.5, 0.0]]), ["vehicle"], 32.0)
    rows, columns = np.nonzero(canvas == VEHICLE)
    # x 8..12 m -> rows 32..48; y 4..6 m (left) -> columns 144..152 (left = larger column)
    assert 31 <= rows.min() and rows.max() <= 48 and 143 <= columns.min() and columns.max() <= 152
    assert len(rows) > 100
