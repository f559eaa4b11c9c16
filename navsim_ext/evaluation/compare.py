"""Is agent A better than agent B on these scenes? A paired bootstrap over the scored tokens.

EPDMS / PDMS of a split is the mean of per-scene scores, so two agents scored on the same scenes differ by the
mean of their per-scene differences. Resampling the scenes (with replacement, the same draw for both agents)
gives a confidence interval of that difference: it says how much of a gap the choice of test scenes alone could
produce. It does not cover training noise (another seed of the same recipe); that needs more training runs.

:func:`read_token_table` reads a per-token score CSV (ours, ``navsim_ext.evaluation.results.write_csv``, or the
official ``run_pdm_score.py``'s: the same columns plus ``log_name`` / ``frame_type`` / ``start_time``);
:func:`compare_score_tables` pairs two of them on every metric they share (CLI: ``navsim_ext.cli.compare_scores``).
"""
from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any, Dict, Mapping, Optional, Sequence, Tuple

import numpy as np
from scipy import stats

from navsim_ext.evaluation.results import SUMMARY_TOKEN


def paired_score_difference(scores_a: Mapping[str, float], scores_b: Mapping[str, float], confidence: float = 0.95,
                            resamples: int = 10_000, seed: int = 0) -> Dict[str, float]:
    """``{token: score}`` of agents A and B -> mean of (A - B) over the tokens both scored, in points (x100), with
    a BCa bootstrap ``confidence`` interval (``low``, ``high``) and the number of ``scenes`` used.

    Tokens with a non-finite score in either agent are left out. ValueError when fewer than two tokens remain
    or ``confidence`` is not in (0, 1)."""
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence={confidence}: must be in (0, 1)")
    tokens = sorted(t for t in set(scores_a) & set(scores_b)
                    if math.isfinite(scores_a[t]) and math.isfinite(scores_b[t]))
    if len(tokens) < 2:
        raise ValueError(f"paired_score_difference: {len(tokens)} token(s) scored by both agents, need at least 2")
    differences = 100.0 * (np.array([scores_a[t] for t in tokens]) - np.array([scores_b[t] for t in tokens]))
    mean = float(differences.mean())
    if np.ptp(differences) == 0.0:  # identical per-scene gaps: the bootstrap distribution is a point
        low = high = mean
    else:
        result = stats.bootstrap((differences,), np.mean, confidence_level=confidence, n_resamples=resamples,
                                 method="BCa", random_state=np.random.default_rng(seed))
        low, high = float(result.confidence_interval.low), float(result.confidence_interval.high)
    return {"mean_difference": round(mean, 2), "low": round(low, 2), "high": round(high, 2),
            "confidence": confidence, "scenes": len(tokens)}


# Columns of a per-token CSV that are not scores: pandas' index, the key, and the official scorer's metadata.
NON_METRIC_COLUMNS = frozenset({"", "Unnamed: 0", "token", "valid", "log_name", "frame_type", "start_time", "weight"})
SUMMARY_ROW_TOKENS = frozenset(SUMMARY_TOKEN.values())  # the last row of a v2 / v1 CSV: the mean


def _csv_in(path: Path) -> Path:
    """A CSV path as given, or the newest ``*.csv`` of an evaluation folder (names are the run's timestamp)."""
    if path.is_dir():
        files = sorted(path.glob("*.csv"))
        if not files:
            raise FileNotFoundError(f"token scores: no per-token CSV in {path}")
        return files[-1]
    if not path.is_file():
        raise FileNotFoundError(f"token scores: {path} not found (a per-token CSV or an evaluation folder)")
    return path


def read_token_table(path, metrics: Optional[Sequence[str]] = None) -> Tuple[Path, Dict[str, Dict[str, float]]]:
    """``(csv_path, {token: {metric: value}})`` of the valid tokens of a per-token score CSV (or the newest one in
    an evaluation folder); the summary row is skipped, an empty cell reads as NaN.

    ``metrics=None`` takes every score column (all but :data:`NON_METRIC_COLUMNS`); named ``metrics`` must all be
    columns. A missing file, a CSV without ``token`` / ``valid`` / the metrics, a token listed twice or a cell that
    is not a number raises an error naming the file (and line)."""
    csv_path = _csv_in(Path(path))
    with open(csv_path, newline="") as handle:
        reader = csv.DictReader(handle)
        fields = list(reader.fieldnames or [])
        columns = [c for c in fields if c not in NON_METRIC_COLUMNS] if metrics is None else list(metrics)
        missing = [name for name in ("token", "valid", *columns) if name not in fields]
        if missing:
            raise ValueError(f"token scores: {csv_path} lacks column(s) {missing}")
        out: Dict[str, Dict[str, float]] = {}
        for line, row in enumerate(reader, start=2):
            token = row["token"]
            if token in SUMMARY_ROW_TOKENS or str(row["valid"]).strip().lower() != "true":
                continue
            if token in out:
                raise ValueError(f"token scores: {csv_path} line {line}: token {token!r} is listed twice")
            try:
                out[token] = {c: float(row[c]) if (row[c] or "").strip() else math.nan for c in columns}
            except ValueError:
                bad = next(c for c in columns if (row[c] or "").strip() and not _is_number(row[c]))
                raise ValueError(f"token scores: {csv_path} line {line}: column {bad!r} = {row[bad]!r} is not a "
                                 f"number") from None
    return csv_path, out


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


# The multiplicative sub-scores of each version, in the order a failure is attributed: a scene is counted under the
# first one its agent fails (< 1). v2 EPDMS multiplies four; v1 PDMS two (its DDC has weight 0).
MULTIPLICATIVE_V2 = ("no_at_fault_collisions", "drivable_area_compliance", "driving_direction_compliance",
                     "traffic_light_compliance")
MULTIPLICATIVE_V1 = ("no_at_fault_collisions", "drivable_area_compliance")
PASSES_ALL = "none"  # the cause of a scene whose agent passes every multiplicative metric: the weighted part


def gap_by_cause(table_a: Mapping[str, Mapping[str, float]], table_b: Mapping[str, Mapping[str, float]],
                 tokens: Sequence[str]) -> Optional[Dict[str, Dict[str, Any]]]:
    """Where A's score differs from B's: each token is attributed to the first multiplicative metric A fails
    (:data:`MULTIPLICATIVE_V2` when the tables hold v2 columns, else :data:`MULTIPLICATIVE_V1`), or to
    :data:`PASSES_ALL`. Per cause: ``scenes``, the mean ``score`` of A and B there (percent) and ``points``, that
    group's share of the overall mean A - B (points; the shares add up to it). The :data:`PASSES_ALL` group also
    lists A's and B's mean of every other sub-score (``subscores``: {metric: [a, b]}). None when the tables lack
    ``score`` or the multiplicative columns, or no token has a finite score in both."""
    first = next(iter(table_a.values()), {})
    causes = MULTIPLICATIVE_V2 if "traffic_light_compliance" in first else MULTIPLICATIVE_V1
    if not tokens or any(name not in first for name in ("score", *causes)):
        return None
    tokens = [t for t in tokens if math.isfinite(table_a[t]["score"]) and math.isfinite(table_b[t]["score"])]
    if not tokens:
        return None
    groups: Dict[str, list] = {}
    for token in tokens:
        failed = next((c for c in causes if table_a[token][c] < 1.0), PASSES_ALL)  # NaN compares False: not failed
        groups.setdefault(failed, []).append(token)
    out: Dict[str, Dict[str, Any]] = {}
    for cause in (*causes, PASSES_ALL):
        members = groups.get(cause, [])
        if not members:
            continue
        a = np.array([table_a[t]["score"] for t in members])
        b = np.array([table_b[t]["score"] for t in members])
        out[cause] = {"scenes": len(members), "a": round(100.0 * float(a.mean()), 2),
                      "b": round(100.0 * float(b.mean()), 2),
                      "points": round(100.0 * float((a - b).sum()) / len(tokens), 2)}
        if cause == PASSES_ALL:
            rest = [m for m in first if m != "score" and m not in causes and m in table_b[members[0]]]
            out[cause]["subscores"] = {m: [round(100.0 * float(np.nanmean([table_a[t][m] for t in members])), 2),
                                           round(100.0 * float(np.nanmean([table_b[t][m] for t in members])), 2)]
                                       for m in rest if np.isfinite([table_a[t][m] for t in members]).any()}
    return out


def compare_score_tables(path_a, path_b, metrics: Optional[Sequence[str]] = None, confidence: float = 0.95,
                         resamples: int = 10_000, seed: int = 0) -> Dict[str, Any]:
    """Per-token CSVs (or evaluation folders) of agents A and B -> per metric the mean of each (in percent) over the
    tokens both scored, and :func:`paired_score_difference` of A - B.

    ``metrics=None`` compares every score column the two files share in A's column order, ``score`` (EPDMS or
    PDMS) first. A metric that is NaN for some tokens (e.g. EC outside two-frame pairs) is compared on the tokens
    where both are finite; one finite in fewer than two shared tokens is reported with ``"difference": None``.
    ``by_cause``: :func:`gap_by_cause` of the shared tokens (None when ``metrics`` leaves out what it needs)."""
    csv_a, table_a = read_token_table(path_a, metrics)
    csv_b, table_b = read_token_table(path_b, metrics)
    shared = sorted(set(table_a) & set(table_b))
    if len(shared) < 2:
        raise ValueError(f"compare: {csv_a} and {csv_b} share {len(shared)} valid token(s), need at least 2")
    if metrics is None:
        in_b = set(next(iter(table_b.values())))
        metrics = [m for m in next(iter(table_a.values())) if m in in_b]  # A's column order (NAVSIM's)
        metrics.sort(key=lambda m: m != "score")  # stable: score first, the rest as in the file
    rows: Dict[str, Any] = {}
    for metric in metrics:
        a = {t: table_a[t][metric] for t in shared}
        b = {t: table_b[t][metric] for t in shared}
        both = [t for t in shared if math.isfinite(a[t]) and math.isfinite(b[t])]
        entry: Dict[str, Any] = {"scenes": len(both),
                                 "a": round(100.0 * float(np.mean([a[t] for t in both])), 2) if both else None,
                                 "b": round(100.0 * float(np.mean([b[t] for t in both])), 2) if both else None,
                                 "difference": None}
        if len(both) >= 2:
            entry["difference"] = paired_score_difference(a, b, confidence, resamples, seed)
        rows[metric] = entry
    return {"a": str(csv_a), "b": str(csv_b), "tokens_a": len(table_a), "tokens_b": len(table_b),
            "shared_tokens": len(shared), "only_a": len(set(table_a) - set(table_b)),
            "only_b": len(set(table_b) - set(table_a)), "confidence": confidence, "metrics": rows,
            "by_cause": gap_by_cause(table_a, table_b, shared)}


__all__ = ["paired_score_difference", "read_token_table", "compare_score_tables", "gap_by_cause",
           "NON_METRIC_COLUMNS", "SUMMARY_ROW_TOKENS", "MULTIPLICATIVE_V2", "MULTIPLICATIVE_V1", "PASSES_ALL"]
