"""Sensor-config filtering and lazy sensor loading of the SceneLoader (JPEG cameras, .pcd LiDAR)."""
from __future__ import annotations

import shutil

import cv2
import numpy as np
import pytest

import navsim_ext.common.sensors as sensors
from _common_helpers import CAMERA_CHANNELS, make_openscene_dataset
from navsim_ext.common import Camera, Lidar, MissingDataError, Scene, SceneFilter, SceneLoader, SensorConfig


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return make_openscene_dataset(tmp_path_factory.mktemp("openscene_sensors"), frames_per_log=14, num_logs=1)


def _config(**selected):
    names = ["cam_f0", "cam_l0", "cam_l1", "cam_l2", "cam_r0", "cam_r1", "cam_r2", "cam_b0", "lidar_pc"]
    return SensorConfig(**{name: selected.get(name, False) for name in names})


def _count_reads(monkeypatch):
    calls = {"image": [], "pcd": []}
    real_image, real_pcd = sensors.load_image, sensors.read_pcd
    monkeypatch.setattr(sensors, "load_image", lambda path: calls["image"].append(path) or real_image(path))
    monkeypatch.setattr(sensors, "read_pcd", lambda path: calls["pcd"].append(path) or real_pcd(path))
    return calls


def test_only_requested_sensors_are_loaded(dataset, monkeypatch):
    calls = _count_reads(monkeypatch)
    config = _config(cam_f0=[3], cam_b0=[2, 3], lidar_pc=[3])
    loader = SceneLoader(dataset["data_path"], dataset["sensor_path"], SceneFilter(), sensor_config=config)
    assert calls == {"image": [], "pcd": []}  # building the loader touches no sensor file
    agent_input = loader.get_agent_input_from_token(loader.tokens[0])
    assert len(calls["image"]) == 3 and len(calls["pcd"]) == 1
    frames = dataset["frames"][dataset["log_names"][0]]
    current = agent_input.cameras[3]
    for name in ("cam_l0", "cam_l1", "cam_l2", "cam_r0", "cam_r1", "cam_r2"):
        assert getattr(current, name) == Camera()
    for index in (0, 1):
        assert all(getattr(agent_input.cameras[index], n) == Camera() for n in ("cam_f0", "cam_b0"))
    assert agent_input.cameras[2].cam_f0 == Camera() and agent_input.cameras[2].cam_b0.image is not None
    assert [lidar.lidar_pc is None for lidar in agent_input.lidars] == [True, True, True, False]
    entry = frames[3]["cams"]["CAM_F0"]
    assert current.cam_f0.camera_path == entry["data_path"]
    for field, key in (("sensor2lidar_rotation", "sensor2lidar_rotation"), ("intrinsics", "cam_intrinsic"),
                       ("sensor2lidar_translation", "sensor2lidar_translation"), ("distortion", "distortion")):
        np.testing.assert_array_equal(getattr(current.cam_f0, field), entry[key])


def test_images_are_rgb_uint8_as_written(dataset):
    config = _config(cam_f0=True, cam_r2=True)
    loader = SceneLoader(dataset["data_path"], dataset["sensor_path"], SceneFilter(), sensor_config=config)
    cameras = loader.get_agent_input_from_token(loader.tokens[0]).cameras[1]
    frames = dataset["frames"][dataset["log_names"][0]]
    for name in ("cam_f0", "cam_r2"):
        relative = frames[1]["cams"][name.upper()]["data_path"]
        image = getattr(cameras, name).image
        assert image.dtype == np.uint8 and image.shape == (64, 128, 3)
        # independent decoder (OpenCV, BGR) on the same file; JPEG decoders may differ by a grey level
        decoded = cv2.imread(str(dataset["sensor_path"] / relative))[:, :, ::-1]
        assert np.abs(image.astype(int) - decoded.astype(int)).max() <= 2
        band = (40 * CAMERA_CHANNELS.index(name.upper())) % 256  # flat top half survives compression
        assert abs(float(np.median(image[:24])) - band) <= 2


def test_lidar_points_exact_and_scene_sensors_on_future_frames(dataset):
    loader = SceneLoader(dataset["data_path"], dataset["sensor_path"], SceneFilter(),
                         sensor_config=_config(lidar_pc=True, cam_l1=[13]))
    scene = loader.get_scene_from_token(loader.tokens[0])
    frames = dataset["frames"][dataset["log_names"][0]]
    for index, frame in enumerate(scene.frames):  # a bool selection loads every frame, future ones too (NAVSIM)
        lidar_path = frames[index]["lidar_path"]
        np.testing.assert_array_equal(frame.lidar.lidar_pc, dataset["lidar_points"][lidar_path])
        assert str(frame.lidar.lidar_path) == lidar_path
    assert scene.frames[13].cameras.cam_l1.image is not None and scene.frames[12].cameras.cam_l1 == Camera()
    agent_lidars = scene.get_agent_input().lidars
    assert len(agent_lidars) == 4 and agent_lidars[0] is scene.frames[0].lidar


def test_loader_is_lazy_about_sensor_files(dataset, tmp_path):
    root = tmp_path / "copy"
    shutil.copytree(dataset["data_path"], root / "navsim_logs" / "mini")
    config = SensorConfig.build_all_sensors()
    loader = SceneLoader(root / "navsim_logs" / "mini", root / "sensor_blobs" / "mini", SceneFilter(),
                         sensor_config=config)
    assert len(loader) == 1  # no sensor folder at all, yet the loader builds
    with pytest.raises(MissingDataError) as info:
        loader.get_agent_input_from_token(loader.tokens[0])
    first = dataset["frames"][dataset["log_names"][0]][0]
    message = str(info.value)
    assert str(root / "sensor_blobs" / "mini" / first["cams"]["CAM_F0"]["data_path"]) in message
    assert first["token"] in message


def test_synthetic_scene_round_trip(dataset, tmp_path):
    config = _config(cam_f0=[3], lidar_pc=[3])
    loader = SceneLoader(dataset["data_path"], dataset["sensor_path"], SceneFilter(), sensor_config=config)
    scene = loader.get_scene_from_token(loader.tokens[0])
    path = scene.save_to_disk(tmp_path)
    assert path.name == f"{scene.scene_metadata.scene_token}.pkl"
    loaded = Scene.load_from_disk(path, dataset["sensor_path"], config)
    assert loaded.scene_metadata == scene.scene_metadata
    assert [f.token for f in loaded.frames] == [f.token for f in scene.frames]
    np.testing.assert_array_equal(loaded.frames[3].cameras.cam_f0.image, scene.frames[3].cameras.cam_f0.image)
    np.testing.assert_array_equal(loaded.frames[3].lidar.lidar_pc, scene.frames[3].lidar.lidar_pc)
    assert loaded.frames[2].lidar == Lidar() and loaded.frames[3].cameras.cam_l0 == Camera()
    np.testing.assert_allclose(loaded.get_future_trajectory().poses, scene.get_future_trajectory().poses)
    no_sensors = Scene.load_from_disk(path, None)
    assert no_sensors.frames[3].cameras.cam_f0 == Camera()
