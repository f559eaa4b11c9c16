"""The process pool and Ray (a local instance) give exactly the sequential results."""
from __future__ import annotations

import pytest

from _eval_helpers import world_fixture
from navsim_ext.evaluation import AgentSource, run_evaluation

AGENT = {"_target_": "navsim_ext.agents.constant_velocity_agent.ConstantVelocityAgent"}


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    yield from world_fixture(tmp_path_factory)


def _csv(world, out, worker, **kwargs):
    result = run_evaluation(AgentSource(AGENT, world["split"]), world["metric_cache"], out, worker=worker,
                            num_workers=2, show_progress=False, timestamp="run", **kwargs)
    assert result.summary["num_failed"] == 0
    return open(result.csv_path).read()


def test_ray_local_equals_process_pool_equals_sequential(world, tmp_path):
    pytest.importorskip("ray")
    sequential = _csv(world, str(tmp_path / "seq"), "sequential")
    pool = _csv(world, str(tmp_path / "pool"), "process", max_tokens_per_task=8)  # 4 tasks over 2 processes
    ray_csv = _csv(world, str(tmp_path / "ray"), "ray", ray_local_mode=True)
    assert pool == sequential
    assert ray_csv == pool
    assert pool.count("\n") == 2 + sum(len(t) for t in world["tokens_per_log"].values())  # header + rows + summary
