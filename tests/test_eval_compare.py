"""Paired bootstrap of the per-scene score difference of two agents."""
from __future__ import annotations

import math

import numpy as np
import pytest

from navsim_ext.evaluation.compare import paired_score_difference


def test_interval_covers_the_mean_gap_and_shrinks_with_more_scenes():
    rng = np.random.default_rng(0)
    widths = []
    for n in (50, 800):
        base = rng.random(n)
        a = {f"t{i}": float(v) for i, v in enumerate(base)}
        b = {f"t{i}": float(v - 0.03 + 0.2 * rng.standard_normal()) for i, v in enumerate(base)}
        out = paired_score_difference(a, b, resamples=2000)
        assert out["scenes"] == n and out["low"] <= out["mean_difference"] <= out["high"]
        expected = 100 * np.mean([a[t] - b[t] for t in a])
        assert math.isclose(out["mean_difference"], round(expected, 2))
        widths.append(out["high"] - out["low"])
    assert widths[1] < widths[0] / 2  # ~1/sqrt(n): 4x narrower for 16x the scenes
    assert out["low"] > 0  # 3 points of true gap, 800 scenes, noise 20: clearly positive


def test_only_shared_finite_tokens_count_and_a_constant_gap_is_exact():
    a = {"x": 1.0, "y": 0.5, "z": 0.0, "w": float("nan")}
    b = {"x": 0.75, "y": 0.25, "z": -0.25, "only_b": 1.0}
    out = paired_score_difference(a, b)
    assert out == {"mean_difference": 25.0, "low": 25.0, "high": 25.0, "confidence": 0.95, "scenes": 3}


def test_bad_inputs():
    with pytest.raises(ValueError, match="need at least 2"):
        paired_score_difference({"x": 1.0}, {"x": 0.0, "y": 1.0})
    with pytest.raises(ValueError, match="confidence"):
        paired_score_difference({"x": 1.0, "y": 0.0}, {"x": 0.0, "y": 1.0}, confidence=95)


# ---- per-token CSVs of two runs: read_token_table, compare_score_tables, the CLI ----

import json  # noqa: E402

from navsim_ext.cli import compare_scores  # noqa: E402
from navsim_ext.evaluation.compare import compare_score_tables, read_token_table  # noqa: E402
from navsim_ext.evaluation.results import write_csv  # noqa: E402

OFFICIAL_HEADER = ",token,valid,no_at_fault_collisions,ego_progress,two_frame_extended_comfort,score,log_name," \
                  "frame_type,start_time\n"


def _official_csv(path, rows):
    """A CSV laid out as the official run_pdm_score.py writes it (metadata columns after the scores)."""
    body = "".join(f"{i},{t},{v},{nc},{ep},{ec},{s},log_{i},0,{1000.5 + i}\n"
                   for i, (t, v, nc, ep, ec, s) in enumerate(rows))
    path.write_text(OFFICIAL_HEADER + body + f"{len(rows)},average_all_frames,True,1,1,,0.5,,,\n")
    return path


def test_our_csv_and_the_official_layout_read_alike(tmp_path):
    rows = [{"token": "t1", "valid": True, "score": 0.5, "no_at_fault_collisions": 1.0, "ego_progress": 0.5},
            {"token": "t2", "valid": False}]
    ours = write_csv(str(tmp_path / "run" / "2026.01.01.00.00.00.csv"), rows, "v2")
    path, table = read_token_table(tmp_path / "run")  # a folder: its newest CSV
    assert str(path) == ours and set(table) == {"t1"}  # invalid token and summary row skipped
    assert table["t1"]["score"] == 0.5 and table["t1"]["ego_progress"] == 0.5
    assert math.isnan(table["t1"]["lane_keeping"])  # empty cell
    _, official = read_token_table(_official_csv(tmp_path / "o.csv", [("t1", True, 1.0, 0.5, "", 0.5)]))
    assert set(official["t1"]) == {"no_at_fault_collisions", "ego_progress", "two_frame_extended_comfort", "score"}


def test_compare_score_tables_pairs_shared_tokens_per_metric(tmp_path):
    a = _official_csv(tmp_path / "a.csv", [("x", True, 1, 1.0, 1.0, 1.0), ("y", True, 0, 0.5, "", 0.0),
                                          ("z", True, 1, 0.8, 0.0, 0.8), ("only_a", True, 1, 1, 1, 1)])
    b = _official_csv(tmp_path / "b.csv", [("x", True, 1, 0.5, 1.0, 0.5), ("y", True, 1, 0.5, "", 0.5),
                                          ("z", True, 1, 0.6, 1.0, 0.6), ("w", False, 1, 1, 1, 1)])
    out = compare_score_tables(a, b, resamples=500)
    assert (out["shared_tokens"], out["only_a"], out["only_b"]) == (3, 1, 0)
    assert list(out["metrics"])[0] == "score"
    score = out["metrics"]["score"]
    assert score["a"] == 60.0 and score["b"] == round(100 * 1.6 / 3, 2) and score["scenes"] == 3
    assert score["difference"]["mean_difference"] == round(100 * (0.5 - 0.5 + 0.2) / 3, 2)
    ec = out["metrics"]["two_frame_extended_comfort"]  # NaN for y in both: compared on x and z
    assert ec["scenes"] == 2 and ec["difference"]["mean_difference"] == -50.0
    only = compare_score_tables(a, b, metrics=["ego_progress"], resamples=500)
    assert list(only["metrics"]) == ["ego_progress"]


def test_bad_score_files_name_the_file_and_line(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"missing.csv not found \(a per-token CSV"):
        read_token_table(tmp_path / "missing.csv")
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="no per-token CSV"):
        read_token_table(tmp_path / "empty")
    twice = _official_csv(tmp_path / "twice.csv", [("x", True, 1, 1, 1, 1), ("x", True, 1, 1, 1, 1)])
    with pytest.raises(ValueError, match=r"twice.csv line 3: token 'x' is listed twice"):
        read_token_table(twice)
    bad = _official_csv(tmp_path / "bad.csv", [("x", True, 1, "fast", 1, 1)])
    with pytest.raises(ValueError, match=r"bad.csv line 2: column 'ego_progress' = 'fast' is not a number"):
        read_token_table(bad)
    with pytest.raises(ValueError, match=r"lacks column\(s\) \['lane_keeping'\]"):
        read_token_table(twice, metrics=["lane_keeping"])
    one = _official_csv(tmp_path / "one.csv", [("x", True, 1, 1, 1, 1)])
    with pytest.raises(ValueError, match="share 1 valid token"):
        compare_score_tables(one, one)


def test_cli_prints_the_table_writes_json_and_fails_cleanly(tmp_path, capsys):
    a = _official_csv(tmp_path / "a.csv", [("x", True, 1, 1.0, 1.0, 1.0), ("y", True, 0, 0.5, 1.0, 0.0)])
    b = _official_csv(tmp_path / "b.csv", [("x", True, 1, 0.5, 1.0, 0.5), ("y", True, 1, 0.5, 1.0, 0.5)])
    out_json = tmp_path / "out" / "cmp.json"
    assert compare_scores.main([str(a), str(b), "--resamples", "200", "--json", str(out_json)]) == 0
    printed = capsys.readouterr().out
    assert "paired on 2 tokens" in printed and "score" in printed.splitlines()[4]
    assert json.loads(out_json.read_text())["metrics"]["score"]["difference"]["mean_difference"] == 0.0
    assert compare_scores.main([str(a), str(tmp_path / "nope")]) == 2
    assert "nope" in capsys.readouterr().err


def _v2_row(token, score, nc=1.0, dac=1.0, ddc=1.0, tlc=1.0, ep=1.0):
    return {"token": token, "valid": True, "score": score, "no_at_fault_collisions": nc,
            "drivable_area_compliance": dac, "driving_direction_compliance": ddc, "traffic_light_compliance": tlc,
            "ego_progress": ep, "time_to_collision_within_bound": 1.0, "lane_keeping": 1.0, "history_comfort": 1.0}


def test_gap_by_cause_attributes_each_scene_to_the_first_failed_multiplier(tmp_path, capsys):
    from navsim_ext.evaluation.compare import gap_by_cause

    # A collides in c1 (and leaves the road: NC comes first), leaves the road in d1, drives slower in s1 / s2
    a = write_csv(str(tmp_path / "a" / "1.csv"), [_v2_row("c1", 0.0, nc=0.0, dac=0.0), _v2_row("d1", 0.0, dac=0.0),
                                                  _v2_row("s1", 0.7, ep=0.4), _v2_row("s2", 0.9, ep=0.8)], "v2")
    b = write_csv(str(tmp_path / "b" / "1.csv"), [_v2_row("c1", 1.0), _v2_row("d1", 0.8), _v2_row("s1", 1.0),
                                                  _v2_row("s2", 0.8, nc=0.5)], "v2")
    out = compare_score_tables(a, b, resamples=200)["by_cause"]
    assert list(out) == ["no_at_fault_collisions", "drivable_area_compliance", "none"]  # groups A has, in order
    assert out["no_at_fault_collisions"] == {"scenes": 1, "a": 0.0, "b": 100.0, "points": -25.0}
    assert out["drivable_area_compliance"]["points"] == -20.0
    assert out["none"]["scenes"] == 2 and out["none"]["points"] == round(100 * (-0.3 + 0.1) / 4, 2)
    assert out["none"]["subscores"]["ego_progress"] == [60.0, 100.0]
    total = sum(group["points"] for group in out.values())  # the shares add up to the mean difference
    assert total == pytest.approx(100 * ((0 + 0 + 0.7 + 0.9) - (1 + 0.8 + 1 + 0.8)) / 4, abs=0.02)
    assert compare_scores.main([a, b, "--resamples", "200"]) == 0
    assert "A - B by the first multiplicative metric A fails" in capsys.readouterr().out
    # v1 tables (no TLC / lane keeping): only NC and DAC multiply, a DDC of 0 is not a cause
    v1 = {"t": {"score": 0.5, "no_at_fault_collisions": 1.0, "drivable_area_compliance": 1.0,
                "driving_direction_compliance": 0.0, "ego_progress": 0.5}}
    assert list(gap_by_cause(v1, v1, ["t"])) == ["none"]
    assert gap_by_cause({"t": {"score": 1.0}}, {"t": {"score": 1.0}}, ["t"]) is None  # columns missing
    assert compare_score_tables(a, b, metrics=["score"], resamples=200)["by_cause"] is None
