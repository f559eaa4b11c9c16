"""bench/clearance_threshold_probe.py: the re-ranker's clearance columns recomputed at another box threshold."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from pie_agent.candidate_scorer import candidate_features
from tests._bench_helpers import bench_module
from tests.test_pie_candidate_scorer import _lidar, _prediction, _status


def _with_dense_box(logit: float):
    """The scorer test's two candidates with one dense-head box 12 m ahead on the moving one's path."""
    pred = _prediction()
    pred.update(dense_agent_states=torch.tensor([[[12.0, 0.0, 0.0, 4.0, 2.0]]]),
                dense_agent_labels=torch.tensor([[logit]]), dense_agent_velocities=torch.zeros(1, 1, 2))
    return pred


def test_the_columns_are_the_feature_builders_at_that_threshold():
    probe = bench_module("clearance_threshold_probe")
    pred = _with_dense_box(-0.5)  # p = 0.38: counted at 0.3, not at 0.5
    boxes = {key: pred[key].numpy() for key in ("dense_agent_states", "dense_agent_labels", "dense_agent_velocities")}
    columns = probe.clearance_column_indices()
    for threshold in (0.5, 0.3):
        built = candidate_features(pred, _status(5.0), _lidar(), bev_radius=32.0, agent_threshold=threshold)
        made = probe.clearance_columns(pred["trajectory_candidates"].numpy(), boxes, threshold)
        np.testing.assert_allclose(made, built[..., columns].numpy(), atol=1e-6)
    at_05 = probe.clearance_columns(pred["trajectory_candidates"].numpy(), boxes, 0.5)
    at_03 = probe.clearance_columns(pred["trajectory_candidates"].numpy(), boxes, 0.3)
    assert at_05[0, 0, 0] == pytest.approx(2.0)  # nothing believed: the 20 m cap (/ 10)
    assert at_03[0, 0, 0] < 0 and at_03[0, 0, 1] > 0  # the moving candidate drives through the box


def test_bad_arguments_and_missing_files_are_named(tmp_path):
    probe = bench_module("clearance_threshold_probe")
    for bad in ("0.5,x", "0,0.3", "1.2"):
        with pytest.raises(SystemExit, match="--thresholds"):
            probe.main(["--work", str(tmp_path), "--thresholds", bad])
    with pytest.raises(SystemExit, match="--fit-seeds 0"):
        probe.main(["--work", str(tmp_path), "--fit-seeds", "0"])
    with pytest.raises(SystemExit, match="training_set.npz is missing"):
        probe.main(["--work", str(tmp_path), "--out", str(tmp_path / "o.json")])
    folder = tmp_path / "runs" / "candidates_t0_train"
    folder.mkdir(parents=True)
    np.savez(folder / "training_set.npz", tokens=np.asarray(["a", "b"]), features=np.zeros((2, 1, 3)),
             epdms=np.zeros((2, 1)), candidates=np.zeros((2, 1, 8, 3)))
    np.savez(folder / "perception.npz", tokens=np.asarray(["b"]), dense_agent_states=np.zeros((1, 1, 5)))
    with pytest.raises(SystemExit, match="its tokens are not the first 1 of training_set.npz"):
        probe.main(["--work", str(tmp_path), "--out", str(tmp_path / "o.json")])


def test_lidar_velocities_replace_only_the_velocities_of_the_same_boxes(tmp_path):
    probe = bench_module("clearance_threshold_probe")
    folder = tmp_path / "runs" / "candidates_t0"
    folder.mkdir(parents=True)
    tokens = np.asarray(["a", "b"])
    boxes = dict(dense_agent_states=np.ones((2, 3, 5)), dense_agent_labels=np.zeros((2, 3)),
                 dense_agent_velocities=np.zeros((2, 3, 2)))
    np.savez(folder / "test_set.npz", tokens=tokens, features=np.zeros((2, 1, 3)), epdms=np.zeros((2, 1)),
             candidates=np.zeros((2, 1, 8, 3)))
    np.savez(folder / "perception.npz", tokens=tokens, **boxes)
    with pytest.raises(SystemExit, match="perception_lv5.npz is missing.*--lidar-velocity-search 5"):
        probe._scored(tmp_path, "t0", "test", "_lv5")
    measured = np.full((2, 3, 2), 4.0)
    np.savez(folder / "perception_lv5.npz", tokens=tokens, **dict(boxes, dense_agent_velocities=measured))
    scored = probe._scored(tmp_path, "t0", "test", "_lv5")
    np.testing.assert_array_equal(scored["dense_agent_velocities"], measured)
    np.testing.assert_array_equal(scored["network_velocities"], boxes["dense_agent_velocities"])
    np.savez(folder / "perception_lv5.npz", tokens=tokens,
             **dict(boxes, dense_agent_labels=np.ones((2, 3)), dense_agent_velocities=measured))
    with pytest.raises(SystemExit, match="only the velocities may differ"):
        probe._scored(tmp_path, "t0", "test", "_lv5")
    with pytest.raises(SystemExit, match="--lidar-velocity-search 0"):
        probe.main(["--work", str(tmp_path), "--lidar-velocity-search", "0"])
