"""A killed run resumes with no finished row lost or duplicated: same CSV as an uninterrupted run."""
from __future__ import annotations

import json

import pytest

from _eval_helpers import SimulatedCrash, world_fixture
from navsim_ext.evaluation import AgentSource, run_evaluation
from navsim_ext.evaluation.resume import JournalMismatchError

AGENT = {"_target_": "_eval_helpers.ScriptedAgent", "speed": 5.0}


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    yield from world_fixture(tmp_path_factory)


def _run(world, out, **kwargs):
    return run_evaluation(AgentSource(AGENT, world["split"]), world["metric_cache"], out, worker="sequential",
                          show_progress=False, timestamp="run", **kwargs)


def _journal(out):
    return [json.loads(l) for l in open(f"{out}/results_journal.jsonl").read().splitlines()[1:]]


def test_resume_after_crash_equals_uninterrupted(world, tmp_path, monkeypatch):
    reference = _run(world, str(tmp_path / "full"))
    tokens = [t for ts in world["tokens_per_log"].values() for t in ts]
    crash_token = tokens[len(tokens) // 2 + 3]  # inside the second log's task
    out = str(tmp_path / "resumed")
    monkeypatch.setenv("EVAL_TEST_CRASH_TOKEN", crash_token)
    with pytest.raises(SimulatedCrash):
        _run(world, out, max_tokens_per_task=4)
    partial = _journal(out)
    assert 0 < len(partial) < len(tokens) and crash_token not in {r["token"] for r in partial}
    # the process died mid-write of the next row: a torn last line must be dropped, not crash the resume
    with open(f"{out}/results_journal.jsonl", "a") as handle:
        handle.write('{"token": "torn')
    monkeypatch.delenv("EVAL_TEST_CRASH_TOKEN")
    resumed = _run(world, out, max_tokens_per_task=4)
    assert resumed.summary["resumed_rows"] == len(partial)
    journal = _journal(out)
    assert sorted(r["token"] for r in journal) == sorted(tokens)  # nothing lost, nothing twice
    assert open(resumed.csv_path).read() == open(reference.csv_path).read()
    # a finished run resumed again scores nothing new and writes the same CSV
    again = _run(world, out)
    assert again.summary["resumed_rows"] == len(tokens)
    assert open(again.csv_path).read() == open(reference.csv_path).read()


def test_journal_of_another_run_is_refused(world, tmp_path):
    out = str(tmp_path / "run")
    _run(world, out)
    with pytest.raises(JournalMismatchError, match="another run"):
        run_evaluation(AgentSource({"_target_": "_eval_helpers.OffRoadAgent"}, world["split"]), world["metric_cache"],
                       out, worker="sequential", show_progress=False)


def test_failed_rows_are_scored_again_on_resume(world, tmp_path):
    """A token that failed (its metric cache missing) is retried by the next run in the same output_dir."""
    import os
    import shutil

    reference = _run(world, str(tmp_path / "full"))
    token = next(r["token"] for r in reference.rows if r["valid"])
    cache = next(os.path.join(d, f) for d, _, fs in os.walk(world["metric_cache"]) for f in fs
                 if f == "metric_cache.pkl" and os.path.basename(os.path.dirname(d)) == "unknown"
                 and os.path.basename(d) == token)
    out = str(tmp_path / "retry")
    shutil.move(cache, cache + ".away")
    try:
        first = _run(world, out)
    finally:
        shutil.move(cache + ".away", cache)
    assert {r["token"]: r["valid"] for r in first.rows}[token] is False
    second = _run(world, out)
    assert [(r["token"], r["valid"], r["pdm_score"]) for r in second.rows] == \
        [(r["token"], r["valid"], r["pdm_score"]) for r in reference.rows]
    assert [r["token"] for r in _journal(out)].count(token) == 2  # the failure, then the retry
