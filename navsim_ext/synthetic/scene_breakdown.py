"""Scores by scenario label of the synthetic world: which kinds of scene an agent gets wrong.

``<world>/metadata/scenes.csv`` (written by the generator, labels from ``scene_stats.py``) flags every scene as
``lead_brakes``, ``red_light_ahead``, ``blocked_lane``, ``crossing_pedestrian``, ``turn_left``, ``turn_right``,
``ego_stops``; an evaluation folder's per-token CSV (``navsim_ext.evaluation.results.write_csv``) holds each
token's score and sub-scores. :func:`scores_by_label` joins the two: for each label (plus ``all`` and ``none``
= no label set), the number of scored scenes and the mean of each metric per agent, in percent.
"""
from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Dict, Mapping, Sequence

from navsim_ext.evaluation.results import SUMMARY_TOKEN

SCENE_LABELS = ("lead_brakes", "red_light_ahead", "blocked_lane", "crossing_pedestrian", "turn_left", "turn_right",
                "ego_stops")
METRICS = ("score", "no_at_fault_collisions", "drivable_area_compliance", "history_comfort")
SUMMARY_ROWS = set(SUMMARY_TOKEN.values())  # the CSV's last row is the average, not a token
_BOOLEANS = {"true": True, "false": False, "1": True, "0": False}


def read_scene_labels(world_root: Path, labels: Sequence[str] = SCENE_LABELS) -> Dict[str, Dict[str, bool]]:
    """``{token: {label: bool}}`` from ``<world_root>/metadata/scenes.csv``."""
    path = Path(world_root) / "metadata" / "scenes.csv"
    if not path.is_file():
        raise FileNotFoundError(f"scene labels: {path} not found (written by navsim_ext.cli.synthetic)")
    with open(path, newline="") as handle:
        reader = csv.DictReader(handle)
        missing = [name for name in ("token", *labels) if name not in (reader.fieldnames or [])]
        if missing:
            raise ValueError(f"scene labels: {path} lacks column(s) {missing}")
        out: Dict[str, Dict[str, bool]] = {}
        for line, row in enumerate(reader, start=2):
            try:
                out[row["token"]] = {name: _BOOLEANS[row[name].strip().lower()] for name in labels}
            except KeyError as err:
                raise ValueError(f"scene labels: {path} line {line}: {err.args[0]!r} is not a boolean") from None
    return out


def read_token_scores(score_dir: Path, metrics: Sequence[str] = METRICS) -> Dict[str, Dict[str, float]]:
    """``{token: {metric: value}}`` of the valid tokens in the newest per-token CSV of an evaluation folder
    (NaN where a metric does not apply; the summary row is skipped)."""
    files = sorted(Path(score_dir).glob("*.csv"))
    if not files:
        raise FileNotFoundError(f"token scores: no per-token CSV in {score_dir}")
    path = files[-1]  # names are the run's timestamp: the newest is the last
    with open(path, newline="") as handle:
        reader = csv.DictReader(handle)
        missing = [name for name in ("token", "valid", *metrics) if name not in (reader.fieldnames or [])]
        if missing:
            raise ValueError(f"token scores: {path} lacks column(s) {missing}")
        out: Dict[str, Dict[str, float]] = {}
        for row in reader:
            if row["token"] in SUMMARY_ROWS or row["valid"].strip().lower() != "true":
                continue
            out[row["token"]] = {m: float(row[m]) if row[m].strip() else math.nan for m in metrics}
    return out


def _mean_percent(values: Sequence[float]) -> float:
    finite = [v for v in values if math.isfinite(v)]
    return round(100.0 * sum(finite) / len(finite), 2) if finite else math.nan


def scores_by_label(labels: Mapping[str, Mapping[str, bool]], scores: Mapping[str, Mapping[str, Mapping[str, float]]],
                    metrics: Sequence[str] = METRICS) -> Dict[str, Dict[str, object]]:
    """labels ``{token: {label: bool}}``, scores ``{agent: {token: {metric: value}}}`` ->
    ``{group: {"scenes": n, metric: {agent: mean in percent}}}`` over the tokens every agent has scored.

    Groups: ``all``, each label, ``none`` (scenes with no label set). A token without labels raises ValueError.
    """
    if not scores:
        raise ValueError("scores_by_label: no agents given")
    tokens = sorted(set.intersection(*(set(per_token) for per_token in scores.values())))
    unlabelled = [t for t in tokens if t not in labels]
    if unlabelled:
        raise ValueError(f"scores_by_label: {len(unlabelled)} scored token(s) have no scene labels, e.g. {unlabelled[0]}"
                         " (scores and labels from different worlds?)")
    names = list(next(iter(labels.values()), {}))
    groups = {"all": tokens, **{name: [t for t in tokens if labels[t][name]] for name in names},
              "none": [t for t in tokens if not any(labels[t].values())]}
    out: Dict[str, Dict[str, object]] = {}
    for group, members in groups.items():
        entry: Dict[str, object] = {"scenes": len(members)}
        for metric in metrics:
            entry[metric] = {agent: _mean_percent([per_token[t][metric] for t in members])
                             for agent, per_token in scores.items()}
        out[group] = entry
    return out


def label_table(breakdown: Mapping[str, Mapping[str, object]], metric: str = "score") -> str:
    """Markdown table: one row per group, one column per agent (mean ``metric`` in percent)."""
    agents = list(next(iter(breakdown.values()))[metric])
    lines = ["| scenes | n | " + " | ".join(agents) + " |", "|---|---:|" + "---:|" * len(agents)]
    for group, entry in breakdown.items():
        cells = ["-" if not math.isfinite(entry[metric][a]) else f"{entry[metric][a]:.1f}" for a in agents]
        lines.append(f"| {group} | {entry['scenes']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


__all__ = ["SCENE_LABELS", "METRICS", "read_scene_labels", "read_token_scores", "scores_by_label", "label_table"]
