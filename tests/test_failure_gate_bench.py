"""bench/failure_gate.py: the collision veto's graded columns, the learned failure gate and its cross-validated
weight, on the hand-built folder of tests/test_collision_veto_bench.py (follow / ram / stop behind a lead)."""
from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from tests._bench_helpers import bench_module
from tests.test_collision_veto_bench import _work_folder


def test_the_gate_bench_end_to_end(tmp_path):
    bench = bench_module("failure_gate")
    runs = _work_folder(tmp_path, n=6)
    shutil.copy(runs / "candidates_t0" / "perception.npz", runs / "candidates_t0_train" / "perception.npz")
    out = tmp_path / "gate.json"
    options = ["--folds", "2", "--gate-seeds", "1", "--members", "1", "--fit-epochs", "3", "--threads", "1"]
    assert bench.main(["--work", str(tmp_path), "--out", str(out), *options]) == 0
    result = json.loads(out.read_text())
    # 3 confidences x 4 hypotheses x (side contacts or not) x (urgency, flag), then boxes and leads per confidence
    assert result["columns"] == 3 * 4 * 2 * 2 + 6 and result["train_scenes"] == result["test_scenes"] == 6
    # the veto stops the ram (a real NC failure) and the follower (the lead does not really brake)
    for split in ("train", "test"):
        assert result["veto_against_nc"][split] == {"vetoed_share": pytest.approx(2 / 3, abs=1e-4),
                                                    "nc_failure_share": pytest.approx(1 / 3, abs=1e-4),
                                                    "recall": 1.0, "precision": 0.5}
    # the veto leaves only the stopping candidate: every weight of the gate picks it (EPDMS 0.5)
    assert set(result["test_pick_epdms"]) == {"0", "0.25", "0.5", "1", "2", "4", "no_veto"}
    assert all(result["test_pick_epdms"][key] == 50.0 for key in ("0", "0.25", "0.5", "1", "2", "4"))
    assert result["test_veto_only"] == result["test_chosen"] == 50.0
    assert result["chosen_lambda"] in bench.LAMBDAS and set(result["cv_pick_epdms"]) == set(result["test_pick_epdms"])
    assert result["chosen_minus_veto_only"]["mean_difference"] == 0.0
    assert result["test_auc"]["veto"] == 0.75  # ram always vetoed, follow vetoed too, stop never
    for name in ("without_columns", "with_columns"):
        assert [fit["0"] for fit in result["refit_ensemble"][name]] == [50.0, 50.0]
    with pytest.raises(SystemExit):
        bench.main(["--work", str(tmp_path), "--folds", "1"])


def test_columns_picks_and_auc_by_hand():
    bench = bench_module("failure_gate")
    times = np.full((1, 3, len(bench.THRESHOLDS), len(bench.BRAKES), 2), np.inf)
    times[0, 0, bench.VETO[0], 0, 0] = 2.05  # candidate 0: constant velocity, half the horizon
    times[0, 1, bench.VETO[0], bench.VETO[1], 0] = 0.0  # candidate 1: only with the lead braking, at once
    times[0, 2, 0, 0, 1] = 1.0  # candidate 2: only at the lowest confidence without side contacts
    contacts = {"times": times, "boxes": np.array([[3.0, 2.0, 1.0]]), "leads": np.array([[1.0, 1.0, 0.0]])}
    columns = bench.column_matrix(contacts)
    half = len(bench.THRESHOLDS) * len(bench.BRAKES) * 2
    assert columns.shape == (1, 3, 2 * half + 6)
    urgency = columns[0, :, :half].reshape(3, len(bench.THRESHOLDS), len(bench.BRAKES), 2)
    assert urgency[0, bench.VETO[0], 0, 0] == pytest.approx(0.5) and urgency[1, bench.VETO[0], bench.VETO[1], 0] == 1
    assert columns[0, :, half:2 * half].sum(axis=1).tolist() == [1.0, 1.0, 1.0]
    np.testing.assert_allclose(columns[0, 0, 2 * half:], [0.3, 0.2, 0.1, 1.0, 1.0, 0.0])
    assert bench.vetoed(contacts).tolist() == [[True, True, False]]  # the lowest confidence is not the veto's
    # the veto first, then the gate's weight moves the pick among the survivors
    rank = np.log(np.array([[0.5, 0.3, 0.15, 0.05]]))
    veto = np.array([[True, False, False, False]])
    probability = np.array([[0.0, 0.9, 0.0, 0.0]])
    epdms = np.array([[0.0, 0.2, 0.8, 0.9]])
    picks = bench.gated_picks(rank, veto, probability, epdms)
    assert picks["no_veto"] == 0.0 and picks["0"] == 20.0  # the veto alone takes the next: the gate's failure
    assert picks["1"] == 80.0 and picks["4"] == 80.0  # log(0.3) + log(0.1) < log(0.15)
    assert bench.auc(np.array([0.1, 0.4, 0.35, 0.8]), np.array([0, 0, 1, 1])) == 0.75
    assert bench.auc(np.array([1.0, 1.0, 0.0]), np.array([1, 0, 0])) == 0.75  # ties count half
