"""Scene pictures: the BEV + camera PNG (with an extra trajectory) and the 8-camera mosaic are written."""
from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from _synthetic_helpers import small_dataset
from navsim_ext.common import SceneFilter, SceneLoader, SensorConfig
from navsim_ext.common.map_api import clear_map_cache
from navsim_ext.visualization import plot_cameras, plot_scene


def test_scene_png_shows_extra_trajectory_and_cameras(tmp_path, monkeypatch):
    cfg, rows = small_dataset()
    monkeypatch.setenv("NUPLAN_MAPS_ROOT", os.path.join(cfg.out_dir, "maps"))
    clear_map_cache()
    loader = SceneLoader(Path(cfg.out_dir) / "navsim_logs" / cfg.split_name,
                         Path(cfg.out_dir) / "sensor_blobs" / cfg.split_name, SceneFilter(tokens=[rows[0]["token"]]),
                         sensor_config=SensorConfig.build_all_sensors(include=[3]))
    scene = loader.get_scene_from_token(rows[0]["token"])
    plan = np.stack([np.linspace(2, 30, 8), np.linspace(0, -6, 8), np.zeros(8)], axis=1)
    path = plot_scene(scene, str(tmp_path / "scene.png"), trajectories={"candidate": plan})
    img = cv2.imread(path)
    assert img is not None and img.shape[0] > 500 and img.shape[1] > 500
    pink = np.array([194, 119, 227])  # BGR of the first extra-trajectory colour #e377c2
    assert np.sum(np.all(np.abs(img.astype(int) - pink) < 12, axis=-1)) > 50
    mosaic = cv2.imread(plot_cameras(scene, str(tmp_path / "cams.png")))
    assert mosaic.shape == (2 * cfg.image_size[1], 4 * cfg.image_size[0], 3)
    clear_map_cache()
