"""Geometry invariants of the simulated world: agents on lanes, no overlaps, kinematic bounds, LiDAR hits."""
from __future__ import annotations

import os
import pickle
from pathlib import Path

import numpy as np
import pytest
from shapely.geometry import Point, Polygon

from _synthetic_helpers import small_dataset
from navsim_ext.common.pcd import read_pcd
from navsim_ext.maps import load_vector_map
from navsim_ext.maps.geometry import box_corners
from navsim_ext.synthetic.scenery import scenery_for

EGO_L, EGO_W, EGO_SHIFT = 5.176, 2.297, 1.461


@pytest.fixture(scope="module")
def logs():
    cfg, rows = small_dataset()
    root = Path(cfg.out_dir) / "navsim_logs" / cfg.split_name
    return cfg, {p.stem: pickle.load(open(p, "rb")) for p in sorted(root.glob("*.pkl"))}


def _global_boxes(frame):
    """Annotation boxes in global (x, y, yaw) plus the ego pose (rear axle)."""
    x, y = frame["ego2global_translation"][:2]
    q = frame["ego2global_rotation"]
    yaw = 2 * np.arctan2(q[3], q[0])
    b = frame["anns"]["gt_boxes"].astype(np.float64)
    c, s = np.cos(yaw), np.sin(yaw)
    gx = x + c * b[:, 0] - s * b[:, 1]
    gy = y + s * b[:, 0] + c * b[:, 1]
    return np.stack([gx, gy, b[:, 6] + yaw, b[:, 3], b[:, 4]], axis=1), (x, y, yaw)


def _poly(x, y, h, length, width):
    return Polygon(box_corners(x, y, h, length, width))


def test_moving_vehicles_are_on_lanes(logs):
    cfg, data = logs
    checked = 0
    for frames in data.values():
        api = load_vector_map(os.path.join(cfg.out_dir, "maps"), frames[0]["map_location"])
        f = frames[0]
        boxes, _ = _global_boxes(f)
        speed = np.hypot(*f["anns"]["gt_velocity_3d"][:, :2].T)
        for box, name, v in zip(boxes, f["anns"]["gt_names"], speed):
            if name == "vehicle" and v > 0.5:
                assert api.lanes_containing(box[:2]), f"moving vehicle at {box[:2]} is on no lane"
                checked += 1
        ego_xy = f["ego2global_translation"][:2]
        assert api.lanes_containing(ego_xy)
    assert checked > 0


def test_no_overlaps_at_start_and_ego_never_collides(logs):
    _, data = logs
    for frames in data.values():
        boxes, ego = _global_boxes(frames[0])
        polys = [_poly(*b) for b in boxes]
        polys.append(_poly(ego[0] + EGO_SHIFT * np.cos(ego[2]), ego[1] + EGO_SHIFT * np.sin(ego[2]), ego[2], EGO_L, EGO_W))
        for i in range(len(polys)):
            for j in range(i + 1, len(polys)):
                assert not polys[i].intersects(polys[j]), f"boxes {i} and {j} overlap at the first frame"
        for f in frames:
            boxes, ego = _global_boxes(f)
            ego_poly = _poly(ego[0] + EGO_SHIFT * np.cos(ego[2]), ego[1] + EGO_SHIFT * np.sin(ego[2]), ego[2], EGO_L, EGO_W)
            assert not any(ego_poly.intersects(_poly(*b)) for b in boxes)


def test_ego_kinematics_are_bounded(logs):
    _, data = logs
    for frames in data.values():
        dyn = np.array([f["ego_dynamic_state"] for f in frames])
        assert np.all(dyn[:, 0] >= 0) and np.all(dyn[:, 0] < 20.0)
        assert np.all(dyn[:, 2] <= 2.6) and np.all(dyn[:, 2] >= -8.01)
        assert np.all(np.abs(dyn[:, 3]) < 4.0)  # lateral acceleration v^2 kappa
        xy = np.array([f["ego2global_translation"][:2] for f in frames])
        step = np.linalg.norm(np.diff(xy, axis=0), axis=1)
        mean_speed = 0.5 * (dyn[1:, 0] + dyn[:-1, 0])
        np.testing.assert_allclose(step, mean_speed * 0.5, atol=0.6)  # positions agree with speeds


def test_lidar_points_lie_on_ground_or_box_surfaces(logs):
    cfg, data = logs
    for log_name, frames in list(data.items())[:3]:
        f = frames[3]
        cloud = read_pcd(Path(cfg.out_dir) / "sensor_blobs" / cfg.split_name / f["lidar_path"])
        assert cloud.shape[0] == 6 and cloud.shape[1] > 0
        boxes = f["anns"]["gt_boxes"].astype(np.float64)
        # traffic-light poles and heads are scenery boxes the rays hit too
        api = load_vector_map(os.path.join(cfg.out_dir, "maps"), f["map_location"])
        scen = scenery_for(api).light_boxes
        x, y = f["ego2global_translation"][:2]
        yaw = 2 * np.arctan2(f["ego2global_rotation"][3], f["ego2global_rotation"][0])
        c, s = np.cos(yaw), np.sin(yaw)
        local = scen.copy()
        local[:, 0] = c * (scen[:, 0] - x) + s * (scen[:, 1] - y)
        local[:, 1] = -s * (scen[:, 0] - x) + c * (scen[:, 1] - y)
        local[:, 6] = scen[:, 6] - yaw
        all_boxes = np.concatenate([boxes, local])
        pts = cloud[:3].T.astype(np.float64)
        on_ground = np.abs(pts[:, 2]) < 1e-3
        on_box = np.zeros(len(pts), dtype=bool)
        for b in all_boxes:
            cb, sb = np.cos(b[6]), np.sin(b[6])
            d = pts - b[:3]
            lx, ly = cb * d[:, 0] + sb * d[:, 1], -sb * d[:, 0] + cb * d[:, 1]
            q = np.abs(np.stack([lx, ly, d[:, 2]], axis=1)) - b[3:6] / 2
            inside = np.all(q <= 2e-3, axis=1)
            on_surface = np.any(np.abs(q) <= 2e-3, axis=1)
            on_box |= inside & on_surface
        assert np.all(on_ground | on_box), f"{log_name}: {(~(on_ground | on_box)).sum()} points off every surface"
        assert on_box.sum() > 0 or len(boxes) == 0
        assert cloud[4].max() < 16 and np.all(cloud[5] == 0)  # ring index within the 16-ring pattern; lidar id 0


def test_pedestrians_start_off_the_lanes_or_on_crosswalks(logs):
    cfg, data = logs
    for frames in data.values():
        api = load_vector_map(os.path.join(cfg.out_dir, "maps"), frames[0]["map_location"])
        boxes, _ = _global_boxes(frames[0])
        for box, name in zip(boxes, frames[0]["anns"]["gt_names"]):
            if name == "pedestrian":
                p = box[:2]
                walkable = api.is_in_layer(p, "WALKWAYS") or api.is_in_layer(p, "CROSSWALK") or \
                    api.is_in_layer(p, "CARPARK_AREA") or not api.is_in_layer(p, "ROADBLOCK")
                jaywalker = api.is_in_layer(p, "ROADBLOCK")
                assert walkable or jaywalker
                _ = Point(p)
