"""NAVSIM's one-stage aggregation: EC pairs, final EPDMS, CSV layout (on hand-made rows, the real EC metric)."""
from __future__ import annotations

import math

import numpy as np

from navsim_ext.evaluation.backend import PDMBackend
from navsim_ext.evaluation.results import adjacent_pairs, csv_table, finalize_rows
from navsim_ext.pdm import one_stage_score, two_frame_extended_comfort


def _states(speed, t0=0.0, wobble=0.0):
    t = t0 + np.arange(41) * 0.1
    states = np.zeros((41, 11))
    states[:, 0] = speed * t
    states[:, 2] = 0.3 * wobble * np.sin(3.0 * t)  # EC compares heading rates and speed changes
    states[:, 3] = speed + wobble * np.sin(3.0 * t)
    return states


def _row(token, start, states, frame_type=0, valid=True, log="log"):
    return {"token": token, "valid": valid, "log_name": log, "frame_type": frame_type, "start_time": start,
            "simulated_states": states.tolist(), "multiplicative_metrics_prod": 1.0,
            "weighted_metrics": [0.8, 1.0, 1.0, 1.0, 0.0], "weighted_metrics_array": [5.0, 5.0, 2.0, 2.0, 2.0],
            **{k: 1.0 for k in ("no_at_fault_collisions", "drivable_area_compliance", "driving_direction_compliance",
                                 "traffic_light_compliance", "time_to_collision_within_bound", "lane_keeping",
                                 "history_comfort")}, "ego_progress": 0.8}


def test_pairs_follow_the_one_stage_rules():
    rows = [_row("a", 0.0, _states(5)), _row("b", 0.5, _states(5, 0.5)), _row("c", 1.5, _states(5, 1.5)),
            _row("d", 2.0, _states(5, 2.0), frame_type=1), _row("e", 2.5, _states(5), valid=False),
            _row("f", 0.5, _states(5), log="other"), _row("g", 3.0, _states(5, 3.0))]
    # a->b paired; c has no neighbour within 0.55 s; synthetic d and invalid e take no part; other log separate
    assert adjacent_pairs(rows) == {"b": "a"}


def test_ec_and_final_score_match_the_scorer():
    smooth_prev, smooth_cur = _states(5.0), _states(5.0, 0.5)
    jerky_cur = _states(5.0, 0.5, wobble=1.5)
    rows = [_row("a", 0.0, smooth_prev), _row("b", 0.5, smooth_cur), _row("x", 10.0, smooth_prev),
            _row("y", 10.5, jerky_cur)]
    finalize_rows(rows, "v2", PDMBackend().two_frame_comfort)
    by = {r["token"]: r for r in rows}
    assert math.isnan(by["a"]["two_frame_extended_comfort"])
    assert by["b"]["two_frame_extended_comfort"] == two_frame_extended_comfort(smooth_prev, smooth_cur, 0.5) == 1.0
    assert by["y"]["two_frame_extended_comfort"] == two_frame_extended_comfort(smooth_prev, jerky_cur, 0.5) == 0.0
    for token in "aby":
        ec = by[token]["two_frame_extended_comfort"]
        assert by[token]["score"] == one_stage_score(by[token], None if math.isnan(ec) else ec)
    assert by["a"]["score"] == (5 * 0.8 + 5 + 2 + 2) / 14 and by["b"]["score"] == (5 * 0.8 + 5 + 2 + 2 + 2) / 16


def test_csv_summary_row_skips_nan():
    rows = [_row("a", 0.0, _states(5)), dict(_row("b", 0.5, _states(5)), valid=False)]
    finalize_rows(rows, "v2", PDMBackend().two_frame_comfort)
    table = csv_table(rows, "v2")
    assert table[0][:3] == ["", "token", "valid"] and table[0][-2:] == ["two_frame_extended_comfort", "score"]
    assert table[-1][1] == "average_all_frames" and table[-1][2] is False
    assert table[-1][-1] == rows[0]["score"]  # the failed row does not pull the mean down
    v1 = csv_table([dict(rows[0], comfort=1.0, score=0.5)], "v1")
    assert v1[0][1:] == ["token", "valid", "no_at_fault_collisions", "drivable_area_compliance", "ego_progress",
                         "time_to_collision_within_bound", "comfort", "driving_direction_compliance", "score"]
    assert v1[-1][1] == "average"
