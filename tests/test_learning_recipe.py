"""bench/learning_recipe.py and bench/learning.py's refusal to redo a committed run of the same recipe and seed."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests._bench_helpers import bench_module

RESULTS = Path(__file__).resolve().parents[1] / "bench" / "results"
# session 20's and session 33's seed-1 runs of session 18's 64 m recipe, as bench/learning.py arguments
SEED1_ARGS = ["--train-scenes", "2000", "--test-scenes", "300", "--pie-steps", "4000", "--pie-warmup-steps", "150",
              "--pie-lr", "7e-4", "--pie-gradient-clip", "100", "--pie-config", "ground_projection=true",
              "--pie-config", "bev_radius=64", "--inference-starts", "0", "--candidate-oracle", "--scorer-scenes",
              "1000", "--candidate-starts", "0", "--pie-seed", "1"]


def _write(path: Path, args, precision="bf16-mixed", benchmark="learning") -> Path:
    path.write_text(json.dumps({"benchmark": benchmark, "args": args, "training": {"pie": {"precision": precision}}}))
    return path


def test_recipe_ignores_where_a_run_wrote_and_fills_absent_arguments_with_defaults():
    recipe = bench_module("learning_recipe")
    defaults = {"out": None, "pie_steps": 0, "collision_veto": False, "pie_seed": None, "allow_rerun": False}
    a = recipe.recipe_of({"out": "/a", "pie_steps": 4000, "pie_seed": 1, "allow_rerun": True}, defaults)
    b = recipe.recipe_of({"out": "/b", "pie_steps": 4000, "collision_veto": False, "result_name": "x"}, defaults)
    assert a == b == {"collision_veto": False, "pie_steps": 4000}
    assert recipe.seed_of({"pie_seed": None}) == 0 and recipe.seed_of({"pie_seed": 2}) == 2


def test_earlier_runs_match_recipe_seed_and_known_precision(tmp_path):
    recipe = bench_module("learning_recipe")
    defaults = {"out": None, "pie_steps": 0, "pie_seed": None}
    args = {"out": "/new", "pie_steps": 4000, "pie_seed": 1}
    same = _write(tmp_path / "learning_a.json", {"out": "/old", "pie_steps": 4000, "pie_seed": 1})
    _write(tmp_path / "learning_b.json", {"out": "/old", "pie_steps": 4000, "pie_seed": 2})  # another draw
    _write(tmp_path / "learning_c.json", {"out": "/old", "pie_steps": 2000, "pie_seed": 1})  # another recipe
    _write(tmp_path / "learning_d.json", {"pie_steps": 4000, "pie_seed": 1}, precision="32-true")  # another CPU
    _write(tmp_path / "learning_e.json", {"pie_steps": 4000, "pie_seed": 1}, benchmark="seed_spread")
    (tmp_path / "learning_f.json").write_text("{")
    own = _write(tmp_path / "learning_own.json", {"pie_steps": 4000, "pie_seed": 1})  # the file this run writes
    assert recipe.earlier_runs(args, defaults, tmp_path, "bf16-mixed", skip=own) == [str(same)]
    assert recipe.earlier_runs(args, defaults, tmp_path, "32-true", skip=own) == [str(tmp_path / "learning_d.json")]
    assert len(recipe.earlier_runs(args, defaults, tmp_path, None, skip=own)) == 2  # precision unknown: both


def test_learning_bench_refuses_a_committed_recipe_and_seed(tmp_path, monkeypatch):
    """Session 33's command: seed 1 of the 64 m recipe, which session 20 had already run (same rows, 95 min)."""
    learning = bench_module("learning")
    pipeline_train = pytest.importorskip("pie_agent.pipeline_train")
    monkeypatch.setattr(pipeline_train, "training_precision", lambda requested="auto": "bf16-mixed")

    def not_reached(*_args, **_kwargs):  # were the guard broken, the test must not start a 95-minute run
        raise AssertionError("bench/learning.py went on to run the pipeline")

    monkeypatch.setattr("pie_agent.pipeline.run_core", not_reached)
    out = tmp_path / "out"
    with pytest.raises(SystemExit, match=r"learning_bev_radius64_pie_seed1\.json.*--pie-seed 1.*--allow-rerun"):
        learning.main(["--out", str(out), *SEED1_ARGS, "--result-name", "learning_bev_radius64_seed1"])
    assert not out.exists()  # refused before anything was written
    found = bench_module("learning_recipe").earlier_runs(
        vars(learning.parse_args(["--out", str(out), *SEED1_ARGS])), vars(learning.parse_args(["--out", str(out)])),
        RESULTS, "bf16-mixed")
    assert sorted(Path(p).name for p in found) == ["learning_bev_radius64_pie_seed1.json",
                                                   "learning_bev_radius64_seed1.json"]
