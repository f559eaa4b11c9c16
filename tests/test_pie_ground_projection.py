"""Camera colours on the ground plane (pie_agent.ground_projection): the inverse of a rendered ground pattern,
camera choice, visibility, and its place in the feature builder and the model."""
from __future__ import annotations

import json
import os
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from _pie_agent_helpers import synthetic_world, use_world_maps, world_loader
from _pie_model_helpers import synthetic_batch
from pie_agent.agent import pie_sensor_config
from pie_agent.config import PIEConfig
from pie_agent.features import PIEFeatureBuilder
from pie_agent.ground_projection import ground_feature, ground_points, sampling_maps
from pie_agent.model import PIEModel

WIDTH, HEIGHT, FOCAL = 320, 180, 160.0
RADIUS, RESOLUTION = 16.0, 128
STRIPE_M = 4.0


def level_camera(yaw_deg: float, position=(1.5, 0.0, 1.5)) -> SimpleNamespace:
    """A level pinhole camera looking along ``yaw`` in the ego frame (columns = camera x, y, z in ego axes)."""
    yaw = np.radians(yaw_deg)
    c, s = np.cos(yaw), np.sin(yaw)
    rotation = np.array([[s, 0.0, c], [-c, 0.0, s], [0.0, -1.0, 0.0]])
    intrinsics = np.array([[FOCAL, 0, WIDTH / 2], [0, FOCAL, HEIGHT / 2], [0, 0, 1.0]])
    return SimpleNamespace(image=None, sensor2lidar_rotation=rotation, sensor2lidar_translation=np.array(position),
                           intrinsics=intrinsics, distortion=np.zeros(5))


def stripes(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Ground pattern: red where floor(x / 4 m) is even, green where floor(y / 4 m) is even."""
    out = np.zeros(x.shape + (3,), dtype=np.uint8)
    out[..., 0] = np.where(np.floor(x / STRIPE_M) % 2 == 0, 255, 0)
    out[..., 1] = np.where(np.floor(y / STRIPE_M) % 2 == 0, 255, 0)
    return out


def render_ground(camera: SimpleNamespace) -> np.ndarray:
    """Cast every pixel's ray to z = 0 and paint :func:`stripes` there (sky stays blue)."""
    u, v = np.meshgrid(np.arange(WIDTH) + 0.0, np.arange(HEIGHT) + 0.0)
    rays = np.stack([(u - WIDTH / 2) / FOCAL, (v - HEIGHT / 2) / FOCAL, np.ones_like(u)], axis=-1)
    rays = rays @ camera.sensor2lidar_rotation.T  # ego-frame directions
    down = rays[..., 2] < -1e-6
    depth = np.where(down, -camera.sensor2lidar_translation[2] / np.where(down, rays[..., 2], -1.0), 0.0)
    ground = camera.sensor2lidar_translation + depth[..., None] * rays
    image = stripes(ground[..., 0], ground[..., 1])
    image[~down] = (0, 0, 255)
    return image


def test_projection_inverts_a_rendered_ground_pattern():
    camera = level_camera(0.0)
    camera.image = render_ground(camera)
    out = ground_feature([camera], RESOLUTION, RADIUS)
    assert out.shape == (4, RESOLUTION, RESOLUTION) and out.dtype == np.uint8
    points = ground_points(RESOLUTION, RADIUS)
    x, y = points[..., 0], points[..., 1]
    visible = out[3] == 255
    # only ahead of the camera, inside its +-45 degree field of view
    assert visible.any() and np.all(x[visible] > camera.sensor2lidar_translation[0])
    assert np.all(np.abs(y[visible]) <= (x[visible] - 1.5) * (WIDTH / 2) / FOCAL + 0.2)
    assert np.all(out[:3][:, ~visible] == 0)
    # away from stripe borders (pixels there blend both colours), each cell carries the colour painted under it
    margin = np.minimum(np.abs(x / STRIPE_M - np.round(x / STRIPE_M)), np.abs(y / STRIPE_M - np.round(y / STRIPE_M)))
    check = visible & (margin * STRIPE_M > 0.5) & (x < 12.0)  # farther, a pixel covers more than 0.5 m
    assert check.sum() > 500
    expected = stripes(x, y)
    agree = np.all(np.abs(out[:3].transpose(1, 2, 0).astype(int) - expected) < 64, axis=-1)
    assert agree[check].mean() > 0.99


def test_each_cell_comes_from_the_camera_that_sees_it_most_centrally():
    left, front = level_camera(60.0), level_camera(0.0)
    left.image = np.full((HEIGHT, WIDTH, 3), (255, 0, 0), dtype=np.uint8)
    front.image = np.full((HEIGHT, WIDTH, 3), (0, 0, 255), dtype=np.uint8)
    out = ground_feature([left, front], RESOLUTION, RADIUS)
    points = ground_points(RESOLUTION, RADIUS)
    bearing = np.degrees(np.arctan2(points[..., 1], points[..., 0] - 1.5))
    seen = out[3] == 255
    red = seen & (out[0] == 255)
    blue = seen & (out[2] == 255)
    assert red.any() and blue.any() and not np.any(red & blue)
    # the two optical axes are 60 degrees apart: the boundary lies near 30 degrees (ground points are off-axis
    # vertically too, so it is not exactly there)
    assert np.all(bearing[red] > 20.0) and np.all(bearing[blue] < 40.0)


def test_distortion_moves_the_sampling_and_maps_are_cached():
    plain, warped = level_camera(0.0), level_camera(0.0)
    warped.distortion = np.array([-0.2, 0.05, 0.0, 0.0, 0.0])
    for camera in (plain, warped):
        camera.image = np.zeros((HEIGHT, WIDTH, 3), dtype=np.uint8)
    plain_maps, plain_chosen = sampling_maps([plain], RESOLUTION, RADIUS)
    warped_maps, warped_chosen = sampling_maps([warped], RESOLUTION, RADIUS)
    np.testing.assert_array_equal(plain_chosen, warped_chosen)  # visibility is decided without distortion
    seen = plain_chosen == 0
    shift = np.linalg.norm(plain_maps[0][seen] - warped_maps[0][seen], axis=-1)
    assert shift.max() > 1.0  # barrel distortion pulls off-axis points towards the centre
    assert sampling_maps([plain], RESOLUTION, RADIUS)[0] is plain_maps  # same calibration: computed once


def test_a_camera_without_calibration_is_refused():
    camera = level_camera(0.0)
    camera.image = np.zeros((HEIGHT, WIDTH, 3), dtype=np.uint8)
    camera.intrinsics = None
    with pytest.raises(ValueError, match="intrinsics"):
        ground_feature([camera], RESOLUTION, RADIUS)


def test_feature_builder_adds_the_projection_of_a_world_scene(monkeypatch):
    world = synthetic_world()
    use_world_maps(monkeypatch, world)
    loader = world_loader(world, pie_sensor_config())
    config = PIEConfig.tiny(ground_projection=True)
    builder = PIEFeatureBuilder(config)
    assert builder.get_unique_name() != PIEFeatureBuilder(PIEConfig.tiny()).get_unique_name()
    features = builder.compute_features(loader.get_scene_from_token(loader.tokens[0]).get_agent_input())
    ground = features["ground_feature"]
    r = config.lidar_resolution
    assert ground.shape == (4, r, r) and ground.dtype == torch.uint8
    visible = ground[3].numpy() == 255
    # the front cameras see ahead and nothing behind the rear axle
    assert visible[r // 2 + 2:].mean() > 0.5 and not visible[: r // 2].any()
    assert float(ground[:3].float().std()) > 1.0


def test_model_reads_the_projection_and_names_it_when_missing():
    config = PIEConfig.tiny(ground_projection=True)
    model = PIEModel(config).eval()
    assert model.backbone.lidar_encoder.conv1.in_channels == 5
    features, _ = synthetic_batch(config, 2)
    r = config.lidar_resolution
    features["ground_feature"] = torch.randint(0, 256, (2, 4, r, r), dtype=torch.uint8)
    with torch.no_grad():
        first = model(features)["trajectory"]
        features["ground_feature"] = torch.zeros_like(features["ground_feature"])
        second = model(features)["trajectory"]
    assert first.shape == (2, config.num_poses, 3) and not torch.allclose(first, second)
    del features["ground_feature"]
    with pytest.raises(KeyError, match="ground_feature"):
        model(features)
    features["ground_feature"] = torch.zeros(2, 3, r, r, dtype=torch.uint8)
    with pytest.raises(ValueError, match="ground_feature"):
        model(features)


def test_pictures_show_the_projection(tmp_path, capsys, monkeypatch):
    from pie_agent.cli import visualize
    from pie_agent.plotting import ground_image, plot_training_sample

    ground = np.zeros((4, 8, 8), dtype=np.uint8)
    ground[:, 6, 1] = (10, 20, 30, 255)  # x bin 6 (ahead), y bin 1 (right of the ego)
    image = ground_image(ground)
    assert tuple(image[6, 6]) == (10, 20, 30)  # right of the ego is drawn on the right
    assert np.all(image[0, 0] == 255)  # unseen cells are white
    r = PIEConfig.tiny().lidar_resolution
    features = {"ground_feature": np.zeros((4, r, r), dtype=np.uint8), "lidar_feature": np.zeros((1, r, r))}
    path = plot_training_sample(features, {}, {}, str(tmp_path / "sample.png"))
    assert (tmp_path / "sample.png").stat().st_size > 5_000 and path.endswith("sample.png")

    world = synthetic_world()
    monkeypatch.setenv("NUPLAN_MAPS_ROOT", str(world / "maps"))
    config = tmp_path / "pie.yaml"
    config.write_text("preset: tiny\nground_projection: true\n")
    args = ["--data-path", str(world / "navsim_logs" / "synthetic"), "--sensor-path",
            str(world / "sensor_blobs" / "synthetic"), "--maps-root", str(world / "maps"), "--config", str(config),
            "--num-tokens", "1", "--out-dir", str(tmp_path / "pictures")]
    assert visualize.main(args) == 0
    pictures = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["pictures"]
    assert len(pictures) == 1 and os.path.getsize(pictures[0]) > 20_000
