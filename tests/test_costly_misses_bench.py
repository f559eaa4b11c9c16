"""bench/costly_misses.py: the missed vehicle nearest a colliding pick, and whether the dense head saw it."""
from __future__ import annotations

import numpy as np
import pytest

from tests._bench_helpers import bench_module
from tests._pdm_helpers import make_scene

T = np.arange(41) * 0.1


def _scene():
    """A slow lead 15 m ahead in the ego lane (2 m/s) and a parked car in the left lane 30 m ahead."""
    return make_scene([{"xs": 15.0 + 2.0 * T, "ys": np.zeros(41), "speed": 2.0},
                       {"x": 30.0, "y": 3.5, "heading": 0.0, "length": 4.6, "width": 1.9}], ego_speed=8.0)


def _box(x, y):
    return [x, y, 0.0, 4.6, 1.9]


def test_the_missed_lead_is_named_with_the_head_box_that_saw_it():
    costly = bench_module("costly_misses")
    ram = np.stack([15.0 * 0.5 * np.arange(1, 9), np.zeros(8), np.zeros(8)], axis=1)  # 15 m/s into the lead
    # the parked car believed (p 0.9), the lead seen at p 0.4: below the threshold, so missed
    boxes, logits = np.array([_box(30.0, 3.5), _box(15.3, 0.1)]), np.log(np.array([9.0, 0.4 / 0.6]))
    row = costly.nearest_missed(_scene(), ram, boxes, logits, 0.5)
    assert row["missed"] == 1 and row["in_ego_lane_ahead"] and row["x"] == pytest.approx(15.0, abs=0.1)
    assert row["speed"] == pytest.approx(2.0, abs=0.05) and row["box_probability"] == pytest.approx(0.4, abs=1e-3)
    assert row["box_m"] == pytest.approx(np.hypot(0.3, 0.1), abs=0.01)
    # the pick's poses every 0.5 s against the lead's track: nearest at 1.0 s (15 m against 17 m)
    gaps = [abs(15.0 * t - (15.0 + 2.0 * t)) for t in 0.5 * np.arange(1, 9)]
    assert row["closest_m"] == pytest.approx(min(gaps), abs=0.05) and row["at_s"] == pytest.approx(1.0)
    # believed at 0.3: nothing missed
    assert costly.nearest_missed(_scene(), ram, boxes, logits, 0.3) == {"missed": 0}
    # no box near it: the lead missed and unseen; the summary sorts the three kinds
    far = costly.nearest_missed(_scene(), ram, boxes[:1], logits[:1], 0.5)
    assert far["box_m"] > 5.0
    off = costly.nearest_missed(_scene(), ram, np.array([_box(30.0, 3.5), _box(18.0, 0.0)]), logits, 0.5)
    counts = costly.summary([{"token": "a", **row}, {"token": "b", **far}, {"token": "c", **off}], 0.5)
    assert counts == {"scenes": 3, "with_a_missed_vehicle_near_the_path": 3, "seen_not_believed": 1,
                      "believed_not_matched": 0, "off_centre": 1, "unseen": 1, "in_ego_lane_ahead": 3,
                      "slower_than_3_mps": 3}


def test_a_folder_without_the_self_scoring_worlds_is_refused_by_name(tmp_path):
    costly = bench_module("costly_misses")
    folder = tmp_path / "runs" / "candidates_t0"
    folder.mkdir(parents=True)
    np.savez(folder / "perception.npz", tokens=np.asarray(["a"]), dense_agent_states=np.zeros((1, 2, 5)),
             dense_agent_labels=np.zeros((1, 2)))
    with pytest.raises(SystemExit, match="no dense-box worlds at threshold 0.5: run bench/self_scoring.py"):
        costly.main(["--work", str(tmp_path), "--out", str(tmp_path / "out.json")])
    with pytest.raises(SystemExit, match="--threshold 1.5 must be in"):
        costly.main(["--work", str(tmp_path), "--threshold", "1.5"])
