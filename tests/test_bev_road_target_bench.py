"""bench/bev_road_target.py: the footprint check on a ground-truth BEV target, and the agreement counts."""
from __future__ import annotations

import numpy as np
import pytest

from bench.bev_road_target import main, off_states
from bench.self_scoring_analysis import off_road_agreement
from pie_agent.bev_semantic import CENTERLINE, ROAD, VEHICLE, WALKWAY

RADIUS, FRAME = 8.0, (16, 32)  # 0.5 m pixels: rows x in [0, 8), columns y in [-8, 8)


def _canvas() -> np.ndarray:
    canvas = np.zeros(FRAME, dtype=np.int64)
    canvas[:, 12:20] = ROAD  # |y| < 2 m is road
    canvas[:, 15:17] = CENTERLINE
    canvas[4:6, 17:19] = VEHICLE  # a car on the road stays drivable
    canvas[:, 20:24] = WALKWAY  # y in [2, 4) left of the road
    return canvas


def test_off_states_counts_states_with_a_point_off_the_drivable_classes():
    pose = (100.0, 50.0, np.pi / 2)  # ego frame x = global +y, ego y = global -x
    corners = np.zeros((3, 2, 5, 2))

    def at(x, y):  # ego-frame point -> global
        return np.array([pose[0] - y, pose[1] + x])

    corners[0] = at(3.0, 0.5)  # on the road (both states, every point)
    corners[1] = at(3.0, 0.5)
    corners[1, 1, 2] = at(3.0, 3.0)  # one point of the second state on the walkway
    corners[1, 0, 0] = at(2.25, 1.25)  # on the car: drivable
    corners[2] = at(3.0, 0.5)
    corners[2, :, 3] = at(30.0, 0.0)  # far outside the frame: not held against the path
    corners[2, 0, 4] = at(3.0, -5.0)  # background, right of the road
    assert off_states(_canvas(), corners, pose, RADIUS).tolist() == [0, 1, 1]


def test_off_road_agreement_by_hand():
    flagged = np.array([[True, True, False], [False, True, False]])
    true_off = np.array([[True, False, False], [True, True, False]])
    row = off_road_agreement(flagged, true_off)
    assert row == {"candidates": 6, "true_off": 3, "bev_off": 3, "both": 2, "recall": 0.667, "precision": 0.667}
    none = off_road_agreement(np.zeros(4, bool), np.zeros(4, bool))
    assert none["recall"] is None and none["precision"] is None


def test_bench_refuses_a_work_folder_without_candidates(tmp_path):
    with pytest.raises(SystemExit, match="test_set.npz is missing"):
        main(["--work", str(tmp_path), "--out", str(tmp_path / "out.json")])
    with pytest.raises(SystemExit):
        main(["--work", str(tmp_path), "--bev-radius", "0"])
