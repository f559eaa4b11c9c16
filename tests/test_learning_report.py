"""bench/learning_report.py: which paired differences the learning bench reports (rows and candidate picks)."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from tests._bench_helpers import bench_module

report_module = bench_module("learning_report")


def test_paired_differences_pair_gated_and_reranked_rows_with_their_plain_rows():
    tokens = [f"t{i}" for i in range(6)]
    rows = {"ego_status_mlp": 0.5, "pie_t0": 0.6, "pie_t0_reranked": 0.7, "pie_t0_reranked_hc_gate": 0.75}
    scores = {name: {t: {"score": value + 0.01 * i} for i, t in enumerate(tokens)} for name, value in rows.items()}
    pairs = report_module.paired_differences(scores, seed=0, baselines=("ego_status_mlp",))
    assert set(pairs) == {"pie_t0 - ego_status_mlp", "pie_t0_reranked - ego_status_mlp",
                          "pie_t0_reranked_hc_gate - ego_status_mlp", "pie_t0_reranked - pie_t0",
                          "pie_t0_reranked_hc_gate - pie_t0_reranked"}
    assert abs(pairs["pie_t0_reranked_hc_gate - pie_t0_reranked"]["mean_difference"] - 5.0) < 1e-9


def test_selection_differences_compare_picks_on_the_same_candidates(tmp_path):
    rng = np.random.default_rng(0)
    epdms = rng.uniform(size=(8, 4))
    best, worst = epdms.argmax(axis=1), epdms.argmin(axis=1)
    (tmp_path / "candidates_t0").mkdir()
    np.savez(tmp_path / "candidates_t0" / "matrix.npz", test_epdms=epdms, scores=rng.normal(size=(8, 4)),
             tokens=np.asarray([f"s{i}" for i in range(8)]), learned=worst, learned_without_comfort=worst,
             learned_hc_gate=best, learned_ensemble=worst)
    selection = {"t0": {}}
    report_module.selection_differences(SimpleNamespace(work=tmp_path, seed=0), selection)
    report = selection["t0"]
    assert report["learned_minus_learned_without_comfort"]["mean_difference"] == 0.0
    expected = 100 * float((epdms.max(axis=1) - epdms.min(axis=1)).mean())
    assert abs(report["learned_hc_gate_minus_learned"]["mean_difference"] - expected) < 0.006  # rounded to 0.01
    assert "learned_ensemble_hc_gate_minus_learned_ensemble" not in report  # the step saved no such pick
    assert {"learned_minus_head", "oracle_minus_head"} <= set(report)


def test_gap_to_human_by_cause_covers_every_row_but_the_human():
    def row(score, nc=1.0):
        return {"score": score, "no_at_fault_collisions": nc, "drivable_area_compliance": 1.0,
                "driving_direction_compliance": 1.0, "traffic_light_compliance": 1.0, "ego_progress": score}

    scores = {"human": {"a": row(1.0), "b": row(1.0)}, "pie": {"a": row(0.0, nc=0.0), "b": row(0.8)},
              "mlp": {"a": row(1.0), "b": row(0.9)}}
    by_cause = report_module.gap_to_human_by_cause(scores)
    assert set(by_cause) == {"pie", "mlp"}
    assert by_cause["pie"]["no_at_fault_collisions"]["points"] == -50.0 and by_cause["pie"]["none"]["points"] == -10.0
    assert list(by_cause["mlp"]) == ["none"] and by_cause["mlp"]["none"]["points"] == -5.0
    lines = report_module.cause_table(by_cause).splitlines()
    assert lines[0].startswith("pie") and "NC -50.00 (1)" in lines[0] and "none -10.00 (1)" in lines[0]
    assert report_module.gap_to_human_by_cause({"pie": scores["pie"]}) == {}  # no human row: nothing to split
