"""bench/detection_visibility.py: returns counted inside rotated boxes, recall binned, the script on a work folder."""
from __future__ import annotations

import numpy as np
import pytest

from tests._bench_helpers import bench_module


def test_returns_are_counted_inside_the_rotated_footprint_and_the_height_band():
    vis = bench_module("detection_visibility")
    box = np.array([[10.0, 5.0, np.pi / 2, 4.0, 2.0]])  # 4 m long along +y, 2 m wide along x
    points = np.array([[10.0, 6.9, 1.0],   # inside: 1.9 m along the heading
                       [10.9, 5.0, 1.0],   # inside: 0.9 m across
                       [11.5, 5.0, 1.0],   # outside: 1.5 m across a 2 m wide box
                       [10.0, 5.0, 0.1],   # inside the footprint, but a ground return
                       [10.0, 5.0, 3.5]])  # above the band
    assert vis.returns_in_boxes(points, box).tolist() == [2]
    assert vis.returns_in_boxes(np.zeros((0, 3)), box).tolist() == [0]
    assert vis.returns_in_boxes(points, np.zeros((0, 5))).shape == (0,)


def test_recall_is_binned_with_an_open_last_bin():
    vis = bench_module("detection_visibility")
    out = vis.recall_by(np.array([0, 0, 5, 12, 300]), np.array([False, True, True, True, False]), (0, 1, 10), " r")
    assert out == {"0-1 r": {"vehicles": 2, "found": 1, "recall": 0.5},
                   "1-10 r": {"vehicles": 1, "found": 1, "recall": 1.0},
                   ">=10 r": {"vehicles": 2, "found": 1, "recall": 0.5}}
    assert vis.recall_by(np.array([]), np.array([], bool), (0, 1))["0-1"]["recall"] is None


def test_a_folder_without_perception_is_refused_by_name(tmp_path):
    vis = bench_module("detection_visibility")
    with pytest.raises(SystemExit, match="perception.npz is missing"):
        vis.main(["--work", str(tmp_path), "--out", str(tmp_path / "out.json")])
