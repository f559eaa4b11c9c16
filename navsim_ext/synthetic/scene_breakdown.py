"""Scores by scenario label of the synthetic world: which kinds of scene an agent gets wrong.

``<world>/metadata/scenes.csv`` (written by the generator, labels from ``scene_stats.py``) flags every scene as
``lead_brakes``, ``red_light_ahead``, ``blocked_lane``, ``crossing_pedestrian``, ``turn_left``, ``turn_right``,
``ego_stops``; an evaluation folder's per-token CSV (``navsim_ext.evaluation.results.write_csv``) holds each
token's score and sub-scores. :func:`scores_by_label` joins the two: for each label (plus ``all`` and ``none``
= no label set), the number of scored scenes and the mean of each metric per agent, in percent.
:func:`read_scene_kinds` turns categorical columns (``site``: curve, straight, intersection3, ...;
``ego_maneuver``: lane change, nudge or none) into one label per value for the same join, and ``reference=``
says how many points of an agent's gap to a reference agent (the human) each group of scenes accounts for.
"""
from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Dict, List, Mapping, Optional, Sequence, Tuple

from navsim_ext.evaluation.compare import read_token_table

SCENE_LABELS = ("lead_brakes", "red_light_ahead", "blocked_lane", "crossing_pedestrian", "turn_left", "turn_right",
                "ego_stops")
KIND_COLUMNS = ("site", "ego_maneuver")  # categorical columns of scenes.csv; an empty value reads as "none"
METRICS = ("score", "no_at_fault_collisions", "drivable_area_compliance", "history_comfort")
_BOOLEANS = {"true": True, "false": False, "1": True, "0": False}


def _scene_rows(world_root: Path, columns: Sequence[str], what: str) -> Tuple[Path, List[Tuple[int, Dict[str, str]]]]:
    """``(path, [(line, row)])`` of ``<world_root>/metadata/scenes.csv``, checked to have ``token`` and ``columns``."""
    path = Path(world_root) / "metadata" / "scenes.csv"
    if not path.is_file():
        raise FileNotFoundError(f"scene {what}: {path} not found (written by navsim_ext.cli.synthetic)")
    with open(path, newline="") as handle:
        reader = csv.DictReader(handle)
        missing = [name for name in ("token", *columns) if name not in (reader.fieldnames or [])]
        if missing:
            raise ValueError(f"scene {what}: {path} lacks column(s) {missing}")
        return path, list(enumerate(reader, start=2))


def read_scene_labels(world_root: Path, labels: Sequence[str] = SCENE_LABELS) -> Dict[str, Dict[str, bool]]:
    """``{token: {label: bool}}`` from ``<world_root>/metadata/scenes.csv``."""
    path, rows = _scene_rows(world_root, labels, "labels")
    out: Dict[str, Dict[str, bool]] = {}
    for line, row in rows:
        try:
            out[row["token"]] = {name: _BOOLEANS[row[name].strip().lower()] for name in labels}
        except KeyError as err:
            raise ValueError(f"scene labels: {path} line {line}: {err.args[0]!r} is not a boolean") from None
    return out


def read_scene_kinds(world_root: Path, columns: Sequence[str] = KIND_COLUMNS) -> Dict[str, Dict[str, bool]]:
    """``{token: {"<column>=<value>": bool}}`` from ``<world_root>/metadata/scenes.csv``: one label per value seen
    in each categorical column (exactly one of them True per token and column), for :func:`scores_by_label`."""
    _, rows = _scene_rows(world_root, columns, "kinds")
    values = {row["token"]: {f"{c}={row[c].strip() or 'none'}" for c in columns} for _, row in rows}
    names = sorted(set().union(*values.values()))
    return {token: {name: name in own for name in names} for token, own in values.items()}


def read_log_kinds(world_root: Path, column: str = "site") -> Dict[str, str]:
    """``{log_name: value}`` of one categorical column of ``<world_root>/metadata/scenes.csv`` (empty -> "none"),
    for grouping per-log caches such as training samples; a log whose scenes disagree is an error."""
    path, rows = _scene_rows(world_root, ("log_name", column), "kinds")
    out: Dict[str, str] = {}
    for line, row in rows:
        value = row[column].strip() or "none"
        if out.setdefault(row["log_name"], value) != value:
            raise ValueError(f"scene kinds: {path} line {line}: log {row['log_name']} has {column} {value!r} "
                             f"and {out[row['log_name']]!r}")
    return out


def read_token_scores(score_dir: Path, metrics: Sequence[str] = METRICS) -> Dict[str, Dict[str, float]]:
    """``{token: {metric: value}}`` of the valid tokens in the newest per-token CSV of an evaluation folder
    (NaN where a metric does not apply; the summary row is skipped): :func:`navsim_ext.evaluation.compare.
    read_token_table` with these ``metrics``."""
    return read_token_table(score_dir, metrics)[1]


def _mean_percent(values: Sequence[float]) -> float:
    finite = [v for v in values if math.isfinite(v)]
    return round(100.0 * sum(finite) / len(finite), 2) if finite else math.nan


def _gap_points(pairs: Sequence[Tuple[float, float]], total: int) -> float:
    """Sum of (reference - agent) over the finite pairs, per scene of the whole split, in points."""
    gaps = [r - a for r, a in pairs if math.isfinite(r) and math.isfinite(a)]
    return round(100.0 * sum(gaps) / total, 2) if total else math.nan


def scores_by_label(labels: Mapping[str, Mapping[str, bool]], scores: Mapping[str, Mapping[str, Mapping[str, float]]],
                    metrics: Sequence[str] = METRICS, reference: Optional[str] = None,
                    with_none: bool = True) -> Dict[str, Dict[str, object]]:
    """labels ``{token: {label: bool}}``, scores ``{agent: {token: {metric: value}}}`` ->
    ``{group: {"scenes": n, metric: {agent: mean in percent}}}`` over the tokens every agent has scored.

    Groups: ``all``, each label, ``none`` (scenes with no label set; left out with ``with_none=False``). With
    ``reference`` (an agent name), each group also gets ``"gap_points": {agent: sum over its scenes of
    (reference score - agent score) / all scenes, in points}``: the share of the agent's mean-score gap to the
    reference that these scenes account for (``all`` holds the whole gap). A token without labels raises
    ValueError, as does a reference that is not among the agents.
    """
    if not scores:
        raise ValueError("scores_by_label: no agents given")
    if reference is not None and reference not in scores:
        raise ValueError(f"scores_by_label: reference {reference!r} is not one of the agents {sorted(scores)}")
    tokens = sorted(set.intersection(*(set(per_token) for per_token in scores.values())))
    unlabelled = [t for t in tokens if t not in labels]
    if unlabelled:
        raise ValueError(f"scores_by_label: {len(unlabelled)} scored token(s) have no scene labels, e.g. {unlabelled[0]}"
                         " (scores and labels from different worlds?)")
    names = list(next(iter(labels.values()), {}))
    groups = {"all": tokens, **{name: [t for t in tokens if labels[t][name]] for name in names}}
    if with_none:
        groups["none"] = [t for t in tokens if not any(labels[t].values())]
    out: Dict[str, Dict[str, object]] = {}
    for group, members in groups.items():
        entry: Dict[str, object] = {"scenes": len(members)}
        for metric in metrics:
            entry[metric] = {agent: _mean_percent([per_token[t][metric] for t in members])
                             for agent, per_token in scores.items()}
        if reference is not None:
            ref = scores[reference]
            entry["gap_points"] = {agent: _gap_points([(ref[t]["score"], per_token[t]["score"]) for t in members],
                                                      len(tokens))
                                   for agent, per_token in scores.items()}
        out[group] = entry
    return out


def label_table(breakdown: Mapping[str, Mapping[str, object]], metric: str = "score") -> str:
    """Markdown table: one row per group, one column per agent (mean ``metric`` in percent, or ``"gap_points"``)."""
    agents = list(next(iter(breakdown.values()))[metric])
    lines = ["| scenes | n | " + " | ".join(agents) + " |", "|---|---:|" + "---:|" * len(agents)]
    for group, entry in breakdown.items():
        # round first, then + 0.0: a tiny negative gap would print as "-0.0"
        cells = ["-" if not math.isfinite(entry[metric][a]) else f"{round(entry[metric][a], 1) + 0.0:.1f}"
                 for a in agents]
        lines.append(f"| {group} | {entry['scenes']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


__all__ = ["SCENE_LABELS", "KIND_COLUMNS", "METRICS", "read_scene_labels", "read_scene_kinds", "read_log_kinds",
           "read_token_scores", "scores_by_label", "label_table"]
