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
    # another decode's perception is its own file, and the message says which self_scoring run writes it
    with pytest.raises(SystemExit, match=r"perception_r2.5.npz is missing: run bench/self_scoring.py "
                                         r"--dense-decode-radius 2.5"):
        vis.main(["--work", str(tmp_path), "--dense-decode-radius", "2.5", "--out", str(tmp_path / "out.json")])


def test_the_open_last_bin_holds_inf_and_misses_are_counted_by_the_nearest_free_box():
    vis = bench_module("detection_visibility")
    out = vis.recall_by(np.array([1.0, 9.0, np.inf]), np.array([True, False, True]), (0.0, 8.0))
    assert out[">=8"] == {"vehicles": 2, "found": 1, "recall": 0.5}  # a vehicle with no neighbour (inf) included
    counts = vis.unmatched_counts(np.array([np.inf, np.inf, 2.5, 3.9, 5.0, 7.0]))
    assert counts == {"missed": 6, "no_free_box": 2, "0-2 m": 0, "2-3 m": 1, "3-4 m": 1, "4-6 m": 1, ">=6 m": 1}


def test_near_clear_misses_count_per_token_only_near_well_seen_missed_vehicles():
    vis = bench_module("detection_visibility")
    rows = {"token": np.array(["a", "a", "a", "b", "b", "c"]),
            "distance": np.array([10.0, 20.0, 40.0, 5.0, 5.0, 5.0]),  # the third is too far
            "returns": np.array([50, 12, 80, 9, 30, 30]),            # the fourth is barely seen
            "found": np.array([False, False, False, False, False, True])}
    assert vis.near_clear_misses(rows) == {"a": 2, "b": 1}
