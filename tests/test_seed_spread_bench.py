"""bench/seed_spread.py: one learning recipe over several PIE training seeds."""
from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from tests._bench_helpers import bench_module

RESULTS = Path(__file__).resolve().parents[1] / "bench" / "results"


def _bench():
    return bench_module("seed_spread")


def _result(path: Path, seed, agent: float, human: float = 95.0, learned: float = None, precision="bf16-mixed",
            **args) -> str:
    """A minimal bench/learning.py result: the baselines fixed, PIE's re-ranked row at ``agent`` (EPDMS, percent)."""
    def metrics(score):
        return {"EPDMS": {"score": score / 100, "subscores": {"no_at_fault_collisions": score / 100,
                                                             "two_frame_extended_comfort": None}},
                "PDMS": {"score": (score - 5) / 100, "subscores": {}}}

    result = {"benchmark": "learning",
              "args": {"out": str(path.parent / f"work{seed}"), "result_name": path.stem, "pie_seed": seed,
                       "train_scenes": 2000, "pie_steps": 4000, "pie_config": ["bev_radius=64"], **args},
              "scores": {"constant_velocity": metrics(54.0), "human": metrics(human)},
              "ablations": {"pie_t0_reranked": metrics(agent)},
              "candidate_selection": {"t0": {"oracle": 97.0, "learned": agent if learned is None else learned,
                                             "learned_fit_seeds": {"mean": agent - 1}}},
              "test": {"action_head": {"accuracy": 1.0}}}
    if precision is not None:
        result["training"] = {"pie": {"precision": precision}}
    path.write_text(json.dumps(result))
    return str(path)


def test_spread_matches_hand_computed_mean_std_and_t_interval(tmp_path):
    files = [_result(tmp_path / f"s{seed}.json", seed, agent) for seed, agent in ((None, 86.0), (1, 84.0), (2, 88.0))]
    report = _bench().evaluate(files)
    agent = report["rows"]["pie_t0_reranked/EPDMS"]
    assert report["seeds"] == [0, 1, 2] and agent["values"] == [86.0, 84.0, 88.0]
    assert agent["mean"] == 86.0 and agent["std"] == 2.0 and (agent["min"], agent["max"]) == (84.0, 88.0)
    half = 4.302653 * 2.0 / math.sqrt(3)  # Student's t, 2 degrees of freedom, 97.5 %
    assert agent["low"] == pytest.approx(86.0 - half, abs=0.01) and agent["high"] == pytest.approx(86.0 + half, abs=0.01)
    baseline = report["rows"]["constant_velocity/EPDMS"]
    assert baseline["std"] == 0.0 and baseline["low"] == baseline["high"] == 54.0
    assert report["rows"]["pie_t0_reranked/EPDMS/no_at_fault_collisions"]["mean"] == 86.0
    assert report["rows"]["selection/learned_fit_seed_mean"]["mean"] == 85.0
    assert report["rows"]["action_head/accuracy"]["mean"] == 100.0
    assert "pie_t0_reranked/EPDMS/two_frame_extended_comfort" not in report["rows"]  # None is not averaged
    assert report["goal"] == {"row": "pie_t0_reranked/EPDMS", "goal_epdms": 90.0, "seeds_at_or_above": 0,
                              "mean_minus_goal": -4.0, "interval_reaches_goal": True}
    assert "goal (human - 5): 90.0" in _bench().table(report)


def test_interval_is_clipped_to_the_score_range(tmp_path):
    files = [_result(tmp_path / "a.json", 0, 99.0), _result(tmp_path / "b.json", 1, 90.0)]
    agent = _bench().evaluate(files)["rows"]["pie_t0_reranked/EPDMS"]
    assert agent["high"] == 100.0 and agent["low"] == pytest.approx(37.3, abs=0.1)  # t(1 dof) 12.7: raw [37, 152]


def test_reruns_of_one_seed_are_compared_not_counted(tmp_path):
    files = [_result(tmp_path / "a.json", 0, 86.0), _result(tmp_path / "b.json", 1, 84.0),
             _result(tmp_path / "c.json", 1, 84.0), _result(tmp_path / "d.json", 1, 84.5)]
    report = _bench().evaluate(files)
    assert report["seeds"] == [0, 1] and report["rows"]["pie_t0_reranked/EPDMS"]["values"] == [86.0, 84.0]
    reruns = {r["file"]: r for r in report["reruns"]}
    assert reruns[files[2]]["rerun_of"] == files[1] and reruns[files[2]]["max_abs_difference"] == 0.0
    assert reruns[files[3]]["max_abs_difference"] == pytest.approx(0.5)
    with pytest.raises(SystemExit, match="1 distinct PIE seed"):
        _bench().evaluate(files[1:])


def test_recipe_differences_are_refused_absent_arguments_count_as_defaults(tmp_path):
    bench = _bench()
    a = _result(tmp_path / "a.json", 0, 86.0)
    same = _result(tmp_path / "b.json", 1, 84.0, collision_veto=False)  # absent in a: the default, False
    assert bench.evaluate([a, same])["seeds"] == [0, 1]
    other = _result(tmp_path / "c.json", 1, 84.0, collision_veto=True)
    with pytest.raises(SystemExit, match=r"collision_veto: False in .*a\.json vs True"):
        bench.evaluate([a, other])
    steps = _result(tmp_path / "d.json", 1, 84.0, pie_steps=2000)
    with pytest.raises(SystemExit, match="pie_steps: 4000"):
        bench.evaluate([a, steps])
    fp32 = _result(tmp_path / "g.json", 1, 84.0, precision="32-true")
    with pytest.raises(SystemExit, match="trained_precision: 'bf16-mixed'"):
        bench.evaluate([a, fp32])
    unknown = _result(tmp_path / "h.json", 1, 84.0, precision=None)  # a result older than the record: not held
    assert bench.evaluate([a, unknown])["seeds"] == [0, 1]
    (tmp_path / "e.json").write_text(json.dumps({"benchmark": "map_side_rules"}))
    with pytest.raises(SystemExit, match="not a bench/learning.py result"):
        bench.evaluate([a, str(tmp_path / "e.json")])
    (tmp_path / "f.json").write_text("{")
    with pytest.raises(SystemExit, match="f.json: not a readable JSON"):
        bench.evaluate([a, str(tmp_path / "f.json")])


def test_committed_seed_runs_and_the_rerun_reproduce(tmp_path):
    """Session 33's rerun of seed 1 reproduces session 20's run row for row; the baselines share the world."""
    files = [str(RESULTS / name) for name in ("learning_bev_radius64.json", "learning_bev_radius64_pie_seed1.json",
                                              "learning_bev_radius64_seed1.json", "learning_bev_radius64_seed2.json")]
    out, png = tmp_path / "spread.json", tmp_path / "spread.png"
    assert _bench().main(files + ["--out", str(out), "--png", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    report = json.loads(out.read_text())
    assert report["seeds"] == [0, 1, 2] and report["reruns"][0]["max_abs_difference"] == 0.0
    assert report["reruns"][0]["rows_compared"] > 50
    for row in ("constant_velocity/EPDMS", "ego_status_mlp/EPDMS", "human/EPDMS", "pdm_closed/EPDMS"):
        assert report["rows"][row]["std"] == 0.0
    agent = report["rows"]["pie_t0_reranked/EPDMS"]
    assert agent["values"] == [87.33, 84.69, 83.34] and agent["mean"] == pytest.approx((87.33 + 84.69 + 83.34) / 3,
                                                                                    abs=0.01)
    assert report["goal"]["seeds_at_or_above"] == 0 and not report["goal"]["interval_reaches_goal"]
