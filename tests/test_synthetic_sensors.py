"""Cameras and LiDAR against known geometry, and byte-for-byte determinism of the generator."""
from __future__ import annotations

import os
import pickle
from pathlib import Path

import cv2
import numpy as np

from _synthetic_helpers import small_config, small_dataset, tree_hash
from navsim_ext.synthetic.cameras import CAMERA_NAMES, build_rig
from navsim_ext.synthetic.generator import generate
from navsim_ext.synthetic.lidar import LidarPattern, cast_lidar
from navsim_ext.synthetic.render import render_cameras
from navsim_ext.synthetic.scenery import Scenery


def _project_with_log_matrices(cam_entry, point_ego):
    """What a NAVSIM agent would do with the stored matrices: p_cam = R^T (p - t), (u, v) = K p_cam / z."""
    rot = np.asarray(cam_entry["sensor2lidar_rotation"])
    t = np.asarray(cam_entry["sensor2lidar_translation"])
    k = np.asarray(cam_entry["cam_intrinsic"])
    p = rot.T @ (np.asarray(point_ego) - t)
    uvw = k @ p
    return uvw[:2] / uvw[2], p[2]


def test_known_point_projects_onto_the_rendered_box():
    cfg, _ = small_dataset()
    frames = pickle.load(open(sorted((Path(cfg.out_dir) / "navsim_logs" / cfg.split_name).glob("*.pkl"))[0], "rb"))
    cams = frames[0]["cams"]
    assert list(cams) == list(CAMERA_NAMES)
    rig = build_rig((192, 108))
    empty = Scenery([], np.zeros((0, 7)), [])
    # a magenta box 12 m ahead and 2 m left; its rear face centre is the known point
    box = np.array([[12.0, 2.0, 1.0, 2.0, 2.0, 2.0, 0.0]])
    images = render_cameras(rig, empty, (0.0, 0.0, 0.0), box, [(255, 0, 255)], ["generic_object"], [0])
    entry = rig[0].log_dict("x.jpg")
    uv, depth = _project_with_log_matrices(entry, [11.0, 2.0, 1.0])
    assert depth > 0
    u, v = int(round(uv[0])), int(round(uv[1]))
    pixel = images["CAM_F0"][v, u].astype(int)
    assert pixel[0] > 80 and pixel[2] > 80 and pixel[1] < 20  # shaded magenta
    # a point right of the box is background (sky/off-road), not magenta
    uv2, _ = _project_with_log_matrices(entry, [11.0, -3.0, 1.0])
    assert images["CAM_F0"][int(round(uv2[1])), int(round(uv2[0]))][1] > 50
    # the box is ahead, so the rear camera does not see it
    assert not np.any(np.all(images["CAM_B0"] == images["CAM_F0"][v, u], axis=-1))
    # the stored intrinsics scale with the image size (written rig vs this one)
    np.testing.assert_allclose(cams["CAM_F0"]["cam_intrinsic"][0, 0] * 2, entry["cam_intrinsic"][0, 0])


def test_rendered_jpeg_shows_the_road_below_the_horizon():
    cfg, _ = small_dataset()
    root = Path(cfg.out_dir) / "sensor_blobs" / cfg.split_name
    frames = pickle.load(open(sorted((Path(cfg.out_dir) / "navsim_logs" / cfg.split_name).glob("*.pkl"))[0], "rb"))
    img = cv2.imread(str(root / frames[0]["cams"]["CAM_F0"]["data_path"]))
    h, w = img.shape[:2]
    bottom_center = img[int(h * 0.95), w // 2].astype(int)
    top = img[2, w // 2].astype(int)
    assert abs(bottom_center[0] - bottom_center[2]) < 25 and bottom_center.mean() < 130  # grey asphalt
    assert top[0] > top[2] + 30  # blue sky (BGR)


def test_lidar_hits_a_box_at_the_expected_range():
    box = np.array([[20.0, 0.0, 1.0, 4.0, 2.0, 2.0, 0.0]])
    cloud = cast_lidar(box, ["vehicle"], LidarPattern(rings=32, azimuths=720))
    pts = cloud[:3].T
    front = pts[(np.abs(pts[:, 1]) < 0.5) & (pts[:, 2] > 0.2)]
    assert len(front) > 0
    np.testing.assert_allclose(front[:, 0], 18.0, atol=1e-3)  # the near face at x = 20 - 4 / 2
    ground = pts[pts[:, 2] < 0.2]
    np.testing.assert_allclose(ground[:, 2], 0.0, atol=1e-4)
    # nothing behind the box along its line of sight
    assert not np.any((np.abs(pts[:, 1]) < 0.5) & (pts[:, 0] > 18.01) & (pts[:, 2] > 0.2))


def test_same_seed_same_bytes_different_seed_different_bytes(tmp_path):
    kw = dict(num_scenes=2, image_size=(64, 36), lidar_pattern=LidarPattern(rings=8, azimuths=128),
              map_names=("synth-town-02",))
    a, b, c = (str(tmp_path / n) for n in "abc")
    generate(small_config(a, seed=5, **kw), progress=False)
    generate(small_config(b, seed=5, **kw), progress=False)
    generate(small_config(c, seed=6, **kw), progress=False)
    assert tree_hash(a) == tree_hash(b)
    assert tree_hash(a) != tree_hash(c)
    assert len(os.listdir(os.path.join(a, "navsim_logs", "synthetic"))) == 2
