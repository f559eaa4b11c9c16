"""Every failure mode becomes a valid=False row with its reason, and the run goes on (issue #5)."""
from __future__ import annotations

import math
import os
import shutil

import numpy as np
import pytest

from _eval_helpers import world_fixture
from navsim_ext.evaluation import AgentSource, run_evaluation
from navsim_ext.evaluation.sources import TrajectoryFileSource, check_trajectory
from navsim_ext.common.trajectory import Trajectory, TrajectorySampling


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    yield from world_fixture(tmp_path_factory)


def _cache_without(world, token, root):
    """A copy of the world's metric cache whose index lacks ``token``."""
    shutil.copytree(world["metric_cache"], root)
    index = os.path.join(root, "metadata", os.listdir(os.path.join(root, "metadata"))[0])
    lines = [l for l in open(index).read().splitlines() if token not in l]
    lines = [l.replace(world["metric_cache"], root) for l in lines]
    with open(index, "w") as handle:
        handle.write("\n".join(lines) + "\n")
    return root


def test_each_failure_mode_has_its_row(world, tmp_path):
    tokens = [t for ts in world["tokens_per_log"].values() for t in ts]
    modes = {tokens[1]: "raise", tokens[2]: "nan", tokens[3]: "inf", tokens[4]: "short", tokens[5]: "wrong_shape"}
    cache = _cache_without(world, tokens[6], str(tmp_path / "cache"))
    agent = {"_target_": "_eval_helpers.ScriptedAgent", "speed": 4.0, "modes": modes}
    result = run_evaluation(AgentSource(agent, world["split"]), cache, str(tmp_path / "out"), worker="sequential",
                            show_progress=False)
    rows = {r["token"]: r for r in result.rows}
    expected = {tokens[1]: "agent raised: RuntimeError", tokens[2]: "non-finite trajectory",
                tokens[3]: "non-finite trajectory", tokens[4]: "short trajectory",
                tokens[5]: "wrong-shape trajectory", tokens[6]: "missing metric cache"}
    for token, reason in expected.items():
        assert rows[token]["valid"] is False and rows[token]["reason"].startswith(reason), rows[token]["reason"]
        assert math.isnan(rows[token]["score"])
    good = [t for t in tokens if t not in expected]
    assert all(rows[t]["valid"] and 0.0 <= rows[t]["score"] <= 1.0 for t in good)
    assert result.summary["num_failed"] == len(expected) and result.summary["num_valid"] == len(good)
    assert result.summary["missing_cache_tokens"] == [tokens[6]]
    # the CSV marks them invalid and the summary row averages the valid ones only
    lines = open(result.csv_path).read().splitlines()
    assert lines[0].split(",")[1:3] == ["token", "valid"]
    by_token = {l.split(",")[1]: l.split(",") for l in lines[1:]}
    assert by_token[tokens[1]][2] == "False" and by_token[tokens[1]][-1] == ""
    assert by_token["average_all_frames"][2] == "False"
    mean_valid = sum(rows[t]["score"] for t in good) / len(good)
    assert float(by_token["average_all_frames"][-1]) == pytest.approx(mean_valid, abs=1e-12)


def test_trajectory_checks_name_the_problem():
    sampling = TrajectorySampling(time_horizon=4, interval_length=0.5)
    assert check_trajectory("t", object()).reason.startswith("bad trajectory type")
    ok = check_trajectory("t", Trajectory(__import__("numpy").zeros((8, 3)), sampling))
    assert isinstance(ok, Trajectory)
    fine_10hz = Trajectory(__import__("numpy").zeros((40, 3)), TrajectorySampling(num_poses=40, interval_length=0.1))
    assert isinstance(check_trajectory("t", fine_10hz), Trajectory)  # any sampling that covers 4 s is accepted


def test_trajectories_file_bad_entries(world, tmp_path):
    import numpy as np

    tokens = world["tokens_per_log"][next(iter(world["tokens_per_log"]))]
    poses = np.zeros((3, 8, 3))
    poses[:, :, 0] = np.arange(1, 9) * 2.0
    poses[1, 2, 0] = np.inf
    path = str(tmp_path / "plans.npz")
    np.savez(path, tokens=np.array(tokens[:3]), poses=poses)
    result = run_evaluation(TrajectoryFileSource(path), world["metric_cache"], str(tmp_path / "out"),
                            split=world["split"], worker="sequential", show_progress=False)
    rows = {r["token"]: r for r in result.rows}
    assert rows[tokens[0]]["valid"] and not rows[tokens[1]]["valid"]
    assert rows[tokens[1]]["reason"].startswith("non-finite trajectory")
    assert rows[tokens[3]]["reason"].startswith("missing prediction")
    assert result.summary["split_only_tokens"] == sorted(set(t for ts in world["tokens_per_log"].values() for t in ts) - set(tokens[:3]))


def test_trajectories_file_fingerprint_follows_content(tmp_path):
    # Resume keys on the source fingerprint: a file rewritten with other poses of the same size must not match.
    path = str(tmp_path / "plans.npz")
    np.savez(path, tokens=np.array(["a" * 16]), poses=np.zeros((1, 8, 3)))
    before, size_before = TrajectoryFileSource(path).fingerprint(), os.path.getsize(path)
    np.savez(path, tokens=np.array(["a" * 16]), poses=np.ones((1, 8, 3)))
    after = TrajectoryFileSource(path).fingerprint()
    assert os.path.getsize(path) == size_before and before != after
