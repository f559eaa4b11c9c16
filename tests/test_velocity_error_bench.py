"""bench/velocity_error.py: the matched vehicles' velocity error per source, split by speed, distance and lead."""
from __future__ import annotations

import numpy as np
import pytest

from tests._bench_helpers import bench_module


def test_error_summary_by_group_with_the_regression_to_the_mean_by_hand():
    bench = bench_module("velocity_error")
    # a stopped route lead 15 m ahead and a 12 m/s car 50 m away; the network pulls both towards 6 m/s
    rows = {"true": np.array([[0.0, 0.0], [12.0, 0.0]]), "speed": np.array([0.0, 12.0]),
            "distance": np.array([15.0, 50.0]), "lead": np.array([True, False]),
            "network": np.array([[3.0, 0.0], [8.0, 0.0]]), "lidar": np.array([[0.2, 0.0], [11.0, 1.0]])}
    out = bench.error_summary(rows, ("network", "lidar"))
    assert out["all"]["vehicles"] == 2
    assert out["all"]["network"] == {"mean_error": 3.5, "median_error": 3.5, "above_3": 0.5, "speed_bias": -0.5}
    assert out["route_leads"]["vehicles"] == 1 and out["route_leads"]["network"]["speed_bias"] == 3.0
    assert out["route_leads"]["lidar"]["mean_error"] == pytest.approx(0.2)
    assert out["speed_10_inf"]["network"]["speed_bias"] == -4.0
    assert out["speed_10_inf"]["lidar"]["mean_error"] == pytest.approx(round(np.sqrt(2), 3))
    assert out["speed_1_5"] == {"vehicles": 0, "network": None, "lidar": None}
    assert out["distance_40_inf"]["vehicles"] == 1 and out["distance_0_20"]["vehicles"] == 1


def test_missing_or_mismatched_perception_is_named(tmp_path):
    bench = bench_module("velocity_error")
    with pytest.raises(SystemExit, match="perception.npz is missing"):
        bench.main(["--work", str(tmp_path), "--out", str(tmp_path / "o.json")])
    folder = tmp_path / "runs" / "candidates_t0"
    folder.mkdir(parents=True)
    boxes = dict(tokens=np.asarray(["a"]), dense_agent_states=np.zeros((1, 2, 5)), dense_agent_labels=np.zeros((1, 2)),
                 dense_agent_velocities=np.zeros((1, 2, 2)))
    np.savez(folder / "perception.npz", **boxes)
    with pytest.raises(SystemExit, match="perception_lv5.npz is missing.*--lidar-velocity-search 5"):
        bench.main(["--work", str(tmp_path), "--lidar-velocity-search", "5", "--out", str(tmp_path / "o.json")])
    np.savez(folder / "perception_lv5.npz", **dict(boxes, dense_agent_labels=np.ones((1, 2))))
    with pytest.raises(SystemExit, match="only the velocities may differ"):
        bench.main(["--work", str(tmp_path), "--lidar-velocity-search", "5", "--out", str(tmp_path / "o.json")])
    for bad in (["--threshold", "1.0"], ["--lidar-velocity-search", "-1"]):
        with pytest.raises(SystemExit, match=bad[0]):
            bench.main(["--work", str(tmp_path), *bad])


def test_tag_options_name_the_command_of_each_perception_file():
    from tests._bench_helpers import bench_module as load

    self_scoring = load("self_scoring")
    files = load("perception_files")
    assert files.decode_tag(None, 5.0, 1) == "_lv5_f1"
    assert files.tag_options("") == ""
    assert files.tag_options("_lv5_f1") == " --lidar-velocity-search 5 --lidar-velocity-refine 1"
    assert files.tag_options("_r2.5") == " --dense-decode-radius 2.5"
    for bad in (["--lidar-velocity-refine", "1"], ["--lidar-velocity-search", "5", "--lidar-velocity-refine", "1",
                                                   "--fit-seeds", "1"]):
        with pytest.raises(SystemExit, match="--lidar-velocity-refine"):
            self_scoring.main(["--work", "nowhere", *bad])
    errors = load("velocity_error")
    with pytest.raises(SystemExit, match="--lidar-velocity-refine"):
        errors.main(["--work", "nowhere", "--lidar-velocity-refine", "1"])
