"""Clearance of candidate poses to the current LiDAR returns (pie_agent.lidar_clearance): frames by hand."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from pie_agent.features import lidar_bev_histogram
from pie_agent.lidar_clearance import CLEARANCE_CAP, footprint_grid, lidar_clearance, return_distance


def _histogram(*points_xy, resolution=256, radius=32.0):
    """The feature builder's histogram of returns 1 m above the ground at the given ego-frame (x, y)."""
    cloud = np.array([[x, y, 1.0] for x, y in points_xy] or np.zeros((0, 3))).reshape(-1, 3).T
    return torch.from_numpy(lidar_bev_histogram(cloud, resolution, radius))[None]


def test_return_distance_by_hand():
    lidar = torch.zeros(1, 1, 64, 64)
    lidar[0, 0, 10, 20] = 0.2  # 1 m cells over [-32, 32]
    distance = return_distance(lidar, bev_radius=32.0)
    assert distance[0, 10, 20] == 0.0 and distance[0, 10, 23] == pytest.approx(3.0)
    assert distance[0, 14, 23] == pytest.approx(5.0) and distance[0, 60, 60] == CLEARANCE_CAP
    assert (return_distance(torch.zeros(2, 1, 64, 64), 32.0) == CLEARANCE_CAP).all()  # nothing seen: all free
    with pytest.raises(ValueError, match="expected"):
        return_distance(torch.zeros(1, 64, 64), 32.0)


def test_footprint_grid_covers_the_car():
    grid = footprint_grid(torch.tensor([0.0, 0.0, 0.0]))
    assert grid.shape == (15, 2)
    assert grid[:, 0].min().item() == pytest.approx(1.461 - 2.588, abs=1e-3)  # rear bumper
    assert grid[:, 0].max().item() == pytest.approx(1.461 + 2.588, abs=1e-3)  # front bumper
    assert grid[:, 1].abs().max().item() == pytest.approx(2.297 / 2, abs=1e-3)
    turned = footprint_grid(torch.tensor([0.0, 0.0, np.pi / 2]))  # facing +y: the car lies along +y
    assert turned[:, 1].max().item() == pytest.approx(1.461 + 2.588, abs=1e-3)


def test_clearance_reads_the_histogram_in_the_ego_frame():
    """A return 3 m ahead is under a car at the origin; at (3, 5) it is ~3.85 m to its left side; a car facing
    +y (left) covers (0, 3) but not (0, -3): rows are x and columns y, as the feature builder writes them."""
    at_origin = torch.zeros(1, 1, 1, 3)
    facing_left = torch.tensor([0.0, 0.0, np.pi / 2]).reshape(1, 1, 1, 3)
    assert lidar_clearance(_histogram((3.0, 0.0)), at_origin, 32.0).item() < 0.5
    assert lidar_clearance(_histogram((3.0, 5.0)), at_origin, 32.0).item() == pytest.approx(5.0 - 1.1485, abs=0.3)
    assert lidar_clearance(_histogram((0.0, 3.0)), facing_left, 32.0).item() < 0.5
    assert lidar_clearance(_histogram((0.0, -3.0)), facing_left, 32.0).item() > 1.5
    far = torch.tensor([40.0, 0.0, 0.0]).reshape(1, 1, 1, 3)  # outside the 32 m frame: not judged
    assert lidar_clearance(_histogram((41.0, 0.0), (31.0, 0.0)), far, 32.0).item() == CLEARANCE_CAP
    poses = torch.zeros(2, 3, 4, 3)
    assert lidar_clearance(torch.cat([_histogram((3.0, 0.0)), _histogram()]), poses, 32.0).shape == (2, 3, 4)
