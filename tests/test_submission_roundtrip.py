"""Submission pickles: NAVSIM layouts, loadable with only the official class paths, create -> score round trip."""
from __future__ import annotations

import os
import pickle
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from _eval_helpers import world_fixture
from navsim_ext.cli.run_create_submission_pickle import compute_predictions
from navsim_ext.common.trajectory import Trajectory, TrajectorySampling
from navsim_ext.evaluation import AgentSource, SubmissionSource, run_evaluation
from navsim_ext.evaluation.sources import _scene_loader
from navsim_ext.submission import build_submission, read_submission, write_submission

META = {"team_name": "t", "authors": ["a", "b"], "email": "e@x", "institution": "i", "country": "c"}
CV = {"_target_": "navsim_ext.agents.constant_velocity_agent.ConstantVelocityAgent"}

STAND_INS = {
    "navsim/__init__.py": "",
    "navsim/common/__init__.py": "",
    "navsim/common/dataclasses.py": """
        from dataclasses import dataclass
        import numpy as np
        from nuplan.planning.simulation.trajectory.trajectory_sampling import TrajectorySampling
        @dataclass
        class Trajectory:
            poses: np.ndarray
            trajectory_sampling: TrajectorySampling = None
    """,
    "nuplan/__init__.py": "", "nuplan/planning/__init__.py": "", "nuplan/planning/simulation/__init__.py": "",
    "nuplan/planning/simulation/trajectory/__init__.py": "",
    "nuplan/planning/simulation/trajectory/trajectory_sampling.py": """
        from dataclasses import dataclass
        @dataclass
        class TrajectorySampling:
            num_poses: int = None
            time_horizon: float = None
            interval_length: float = None
    """,
}

CHECK = """
import sys, pickle
sys.modules["navsim_ext"] = None  # none of ours importable
sys.modules["pie_agent"] = None
import navsim.common.dataclasses as dc
import nuplan.planning.simulation.trajectory.trajectory_sampling as ts
data = pickle.load(open(sys.argv[1], "rb"))
preds = data["first_stage_predictions"][0] if "first_stage_predictions" in data else data["predictions"][0]
for token, traj in preds.items():
    assert type(traj) is dc.Trajectory, type(traj)
    assert type(traj.trajectory_sampling) is ts.TrajectorySampling
    assert sorted(vars(traj)) == ["poses", "trajectory_sampling"]
    assert sorted(vars(traj.trajectory_sampling)) == ["interval_length", "num_poses", "time_horizon"]
    assert traj.poses.shape == (8, 3) and traj.trajectory_sampling.num_poses == 8
print(len(preds), sorted(k for k in data if "predictions" not in k))
"""


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    yield from world_fixture(tmp_path_factory)


def _predictions(world):
    from hydra.utils import instantiate

    agent = instantiate(CV)
    loader = _scene_loader(world["split"].navsim_log_path, None, world["split"].filter_for(), agent.get_sensor_config())
    predictions, failed = compute_predictions(agent, loader, show_progress=False)
    assert failed == []
    return predictions


def _stand_in_tree(root):
    for rel, text in STAND_INS.items():
        path = os.path.join(root, rel)
        os.makedirs(os.path.dirname(path), exist_ok=True)
        with open(path, "w") as handle:
            handle.write(textwrap.dedent(text))


@pytest.mark.parametrize("version", ["v2", "v1"])
def test_unpickles_with_only_official_class_paths(world, tmp_path, version):
    path = write_submission(str(tmp_path / "submission.pkl"), build_submission(_predictions(world), None, META, version))
    stand_ins = str(tmp_path / "official")
    _stand_in_tree(stand_ins)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["PYTHONPATH"] = stand_ins
    out = subprocess.run([sys.executable, "-c", CHECK, path], cwd=stand_ins, env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    count = sum(len(t) for t in world["tokens_per_log"].values())
    assert out.stdout.split()[0] == str(count)
    assert "country / region" in out.stdout
    back = read_submission(path)
    assert back.version == version and back.metadata["country / region"] == "c"


def test_round_trip_equals_scoring_the_agent(world, tmp_path):
    direct = run_evaluation(AgentSource(CV, world["split"]), world["metric_cache"], str(tmp_path / "direct"),
                            worker="sequential", show_progress=False, timestamp="run")
    path = write_submission(str(tmp_path / "submission.pkl"), build_submission(_predictions(world), None, META))
    scored = run_evaluation(SubmissionSource(path), world["metric_cache"], str(tmp_path / "sub"), split=world["split"],
                            worker="sequential", show_progress=False, timestamp="run")
    assert open(scored.csv_path).read() == open(direct.csv_path).read()
    assert scored.summary["source_only_tokens"] == [] and scored.summary["split_only_tokens"] == []


def test_tokens_outside_split_and_missing_predictions_are_reported(world, tmp_path):
    predictions = _predictions(world)
    dropped = sorted(predictions)[0]
    del predictions[dropped]
    predictions["ffffffffffffffff"] = Trajectory(np.zeros((8, 3), np.float32), TrajectorySampling(num_poses=8, interval_length=0.5))
    path = write_submission(str(tmp_path / "submission.pkl"), build_submission(predictions, None, META))
    result = run_evaluation(SubmissionSource(path), world["metric_cache"], str(tmp_path / "out"), split=world["split"],
                            worker="sequential", show_progress=False)
    assert result.summary["source_only_tokens"] == ["ffffffffffffffff"]
    assert result.summary["split_only_tokens"] == [dropped]
    row = next(r for r in result.rows if r["token"] == dropped)
    assert not row["valid"] and row["reason"].startswith("missing prediction")
    assert "ffffffffffffffff" not in {r["token"] for r in result.rows}


def test_malicious_or_malformed_submission_is_refused(tmp_path):
    class Evil:
        def __reduce__(self):
            return (os.system, ("echo pwned",))

    evil = str(tmp_path / "evil.pkl")
    with open(evil, "wb") as handle:
        pickle.dump({"first_stage_predictions": [{"t": Evil()}]}, handle)
    with pytest.raises(pickle.UnpicklingError, match="refusing global"):
        read_submission(evil)
    plain = str(tmp_path / "plain.pkl")
    with open(plain, "wb") as handle:
        pickle.dump({"team_name": "t"}, handle)
    with pytest.raises(ValueError, match="first_stage_predictions"):
        read_submission(plain)
    with pytest.raises(ValueError, match="metadata lacks"):
        build_submission({}, None, {"team_name": "t"})
