"""From per-token rows to NAVSIM's outputs: EC pairs, final scores, the CSV, a JSON summary and a breakdown table.

Mirrors ``run_pdm_score_one_stage.py`` (v2: ``infer_start_adjacent_mapping``, ``create_scene_aggregators``,
``compute_final_scores``, summary row ``average_all_frames``) and v1 ``run_pdm_score.py`` (summary row ``average``).
Rows are plain dicts (see ``runner.py``); failed tokens keep NaN sub-scores and are skipped by the means.
"""
from __future__ import annotations

import csv
import json
import math
import os
from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence

import numpy as np

V2_SUBSCORES = (
    "no_at_fault_collisions",
    "drivable_area_compliance",
    "driving_direction_compliance",
    "traffic_light_compliance",
    "ego_progress",
    "time_to_collision_within_bound",
    "lane_keeping",
    "history_comfort",
)
V1_SUBSCORES = (
    "no_at_fault_collisions",
    "drivable_area_compliance",
    "ego_progress",
    "time_to_collision_within_bound",
    "comfort",
    "driving_direction_compliance",
)
EC = "two_frame_extended_comfort"
V2_CSV_COLUMNS = ("token", "valid") + V2_SUBSCORES + (EC, "score")
V1_CSV_COLUMNS = ("token", "valid") + V1_SUBSCORES + ("score",)
SUMMARY_TOKEN = {"v2": "average_all_frames", "v1": "average"}
EC_WEIGHT_INDEX = 4  # WeightedMetricIndex.TWO_FRAME_EXTENDED_COMFORT
ORIGINAL = 0  # SceneFrameType.ORIGINAL
ADJACENT_GAP_S = 0.55  # infer_start_adjacent_mapping(time_gap_threshold)
SHORT_NAMES = {
    "no_at_fault_collisions": "NC",
    "drivable_area_compliance": "DAC",
    "driving_direction_compliance": "DDC",
    "traffic_light_compliance": "TLC",
    "ego_progress": "EP",
    "time_to_collision_within_bound": "TTC",
    "lane_keeping": "LK",
    "history_comfort": "HC",
    "comfort": "C",
    EC: "EC",
    "score": "score",
}


def _nan(value: Any) -> float:
    return float("nan") if value is None else float(value)


def adjacent_pairs(rows: Sequence[Mapping[str, Any]], gap_s: float = ADJACENT_GAP_S) -> Dict[str, str]:
    """{current token: previous token}: valid ORIGINAL scenes of one log, sorted by start time, <= 0.55 s apart.

    Same rule as ``infer_start_adjacent_mapping``; failed rows take no part (NAVSIM gives them no log/type).
    """
    by_log: Dict[str, List[Mapping[str, Any]]] = {}
    for row in rows:
        if row.get("valid") and row.get("frame_type") == ORIGINAL and row.get("log_name") is not None:
            by_log.setdefault(row["log_name"], []).append(row)
    mapping: Dict[str, str] = {}
    for log_name in sorted(by_log):
        group = sorted(by_log[log_name], key=lambda r: (r["start_time"], r["token"]))
        for previous, current in zip(group[:-1], group[1:]):
            if abs(current["start_time"] - previous["start_time"]) <= gap_s:
                mapping[current["token"]] = previous["token"]
    return mapping


def attach_two_frame_comfort(
    rows: List[Dict[str, Any]],
    two_frame_comfort: Callable[[np.ndarray, np.ndarray, float], float],
) -> Dict[str, str]:
    """Set ``rows[i][EC]`` for the later scene of every adjacent pair (NaN elsewhere); returns the pairs.

    ``two_frame_comfort(prev_states, cur_states, gap_s)`` gets the two full simulated (41, 11) state arrays and
    the start-time gap; it compares their overlap (``cur[:-k]`` with ``prev[k:]``, ``k = round(gap / 0.1)``) as
    ``SceneAggregator._compute_two_frame_comfort`` does.
    """
    by_token = {row["token"]: row for row in rows}
    for row in rows:
        row[EC] = float("nan")
    pairs = adjacent_pairs(rows)
    for current_token, previous_token in pairs.items():
        current, previous = by_token[current_token], by_token[previous_token]
        gap = current["start_time"] - previous["start_time"]
        if not 0 < gap < ADJACENT_GAP_S:
            raise ValueError(f"scenes {previous_token} -> {current_token}: invalid start-time gap {gap} s for EC")
        cur_states = np.asarray(current["simulated_states"], dtype=np.float64)
        prev_states = np.asarray(previous["simulated_states"], dtype=np.float64)
        current[EC] = float(two_frame_comfort(prev_states, cur_states, gap))
    return pairs


def final_score_v2(row: Mapping[str, Any]) -> float:
    """EPDMS of one row: product x weighted mean, EC weight dropped where EC is NaN (``compute_final_scores``)."""
    if not row.get("valid"):
        return float("nan")
    metrics = np.asarray(row["weighted_metrics"], dtype=np.float64).copy()
    weights = np.asarray(row["weighted_metrics_array"], dtype=np.float64).copy()
    ec = _nan(row.get(EC))
    if math.isnan(ec):
        metrics[EC_WEIGHT_INDEX] = 0.0
        weights[EC_WEIGHT_INDEX] = 0.0
    else:
        metrics[EC_WEIGHT_INDEX] = ec
    total = weights.sum()
    if total == 0.0:
        return float("nan")
    return float(row["multiplicative_metrics_prod"]) * float((metrics * weights).sum() / total)


def finalize_rows(rows: List[Dict[str, Any]], version: str, two_frame_comfort=None) -> None:
    """Fill ``score`` (and EC for v2) of every row in place."""
    if version == "v2":
        if two_frame_comfort is None:
            raise ValueError("v2 final scores need a two_frame_comfort function")
        attach_two_frame_comfort(rows, two_frame_comfort)
        for row in rows:
            row["score"] = final_score_v2(row)
    elif version == "v1":
        for row in rows:
            row["score"] = _nan(row.get("score")) if row.get("valid") else float("nan")
    else:
        raise ValueError(f"version must be 'v1' or 'v2', got {version!r}")


def _mean(values: Sequence[float]) -> float:
    finite = [v for v in values if not math.isnan(v)]
    return float(sum(finite) / len(finite)) if finite else float("nan")


def csv_table(rows: Sequence[Mapping[str, Any]], version: str) -> List[List[Any]]:
    """NAVSIM's CSV as a list of records: pandas index column, the columns, then the summary row."""
    columns = V2_CSV_COLUMNS if version == "v2" else V1_CSV_COLUMNS
    numeric = columns[2:]
    table: List[List[Any]] = [[""] + list(columns)]
    for index, row in enumerate(rows):
        values = [_nan(row.get(c)) if row.get("valid") else float("nan") for c in numeric]
        table.append([index, row["token"], bool(row.get("valid"))] + values)
    averages = [_mean([_nan(r.get(c)) for r in rows]) for c in numeric]
    table.append([len(rows), SUMMARY_TOKEN[version], all(bool(r.get("valid")) for r in rows)] + averages)
    return table


def _cell(value: Any) -> str:
    if isinstance(value, bool):
        return "True" if value else "False"
    if isinstance(value, float):
        return "" if math.isnan(value) else repr(value)  # pandas writes NaN as an empty field, floats as repr
    return str(value)


def write_csv(path: str, rows: Sequence[Mapping[str, Any]], version: str) -> str:
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path, "w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle, lineterminator="\n")
        for record in csv_table(rows, version):
            writer.writerow([_cell(v) for v in record])
    return path


def summarize(rows: Sequence[Mapping[str, Any]], version: str, extra: Optional[Mapping[str, Any]] = None) -> Dict[str, Any]:
    """JSON-able summary: score (mean over valid rows), per-sub-score means, counts, failures with reasons."""
    columns = (V2_SUBSCORES + (EC,) if version == "v2" else V1_SUBSCORES) + ("score",)
    valid = [r for r in rows if r.get("valid")]
    means = {c: _mean([_nan(r.get(c)) for r in valid]) for c in columns}
    summary: Dict[str, Any] = {
        "version": version,
        "metric": "EPDMS (v2 one-stage)" if version == "v2" else "PDMS (v1)",
        "score": means["score"],
        "num_tokens": len(rows),
        "num_valid": len(valid),
        "num_failed": len(rows) - len(valid),
        "subscores": {c: means[c] for c in columns if c != "score"},
        "failures": [{"token": r["token"], "reason": r.get("reason")} for r in rows if not r.get("valid")],
    }
    if version == "v2":
        summary["num_two_frame_pairs"] = sum(1 for r in valid if not math.isnan(_nan(r.get(EC))))
    summary.update(dict(extra or {}))
    return summary


def write_summary_json(path: str, summary: Mapping[str, Any]) -> str:
    def clean(value):
        if isinstance(value, float) and not math.isfinite(value):
            return None  # strict JSON: NaN -> null
        if isinstance(value, dict):
            return {k: clean(v) for k, v in value.items()}
        if isinstance(value, (list, tuple)):
            return [clean(v) for v in value]
        return value

    with open(path, "w", encoding="utf-8") as handle:
        json.dump(clean(dict(summary)), handle, indent=2, sort_keys=False)
        handle.write("\n")
    return path


def breakdown_table(summary: Mapping[str, Any]) -> str:
    """The per-sub-score table printed at the end of a run (percent, like the papers' tables)."""
    lines = [f"{summary['metric']}: {100 * summary['score']:.2f}  "
             f"({summary['num_valid']} valid / {summary['num_tokens']} tokens, {summary['num_failed']} failed)"]
    names = list(summary["subscores"]) + ["score"]
    values = dict(summary["subscores"], score=summary["score"])
    header = " | ".join(f"{SHORT_NAMES.get(n, n):>6}" for n in names)
    row = " | ".join(f"{100 * values[n]:6.2f}" if not math.isnan(values[n]) else f"{'-':>6}" for n in names)
    lines += [header, "-" * len(header), row]
    if summary["num_failed"]:
        reasons: Dict[str, int] = {}
        for failure in summary["failures"]:
            key = (failure["reason"] or "unknown").split(":")[0]
            reasons[key] = reasons.get(key, 0) + 1
        lines.append("failed tokens by reason: " + ", ".join(f"{k} x{v}" for k, v in sorted(reasons.items())))
    for key, label in (("source_only_tokens", "tokens in the source but not in the split"),
                       ("split_only_tokens", "split tokens without a prediction"),
                       ("unused_cache_tokens", "metric caches not in the split")):
        if summary.get(key):
            lines.append(f"{label}: {len(summary[key])}")
    return "\n".join(lines)
