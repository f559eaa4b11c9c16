"""Score a split: per-log tasks on a process pool (default), in this process, or on Ray; journal; NAVSIM outputs.

Like ``run_pdm_score_one_stage.py`` the work is cut into one task per log (optionally smaller chunks), each task
builds its own scene loader and scores its tokens; unlike it, a failing token becomes a ``valid=False`` row with
the reason and the run goes on, finished rows are journaled at once (``resume.py``), and a killed run resumes.
"""
from __future__ import annotations

import json
import logging
import os
from collections import OrderedDict
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any, Dict, Iterable, List, Optional

from navsim_ext.evaluation.backend import PDMBackend, cache_log_and_token
from navsim_ext.evaluation.resume import ResultsJournal, journal_path
from navsim_ext.evaluation.results import (
    breakdown_table, finalize_rows, summarize, write_csv, write_summary_json, V1_SUBSCORES, V2_SUBSCORES,
)
from navsim_ext.evaluation.workers import run_tasks
from navsim_ext.evaluation.sources import AgentSource, SceneSplit, TokenFailure, TrajectorySource, open_source

logger = logging.getLogger(__name__)


@dataclass
class ScoringTask:
    """One unit of work: some tokens of one log, with their cache files (None = no cache for that token)."""

    log_name: str
    tokens: List[str]
    cache_files: Dict[str, Optional[str]]
    source: TrajectorySource
    backend: Any


@dataclass
class EvaluationResult:
    rows: List[Dict[str, Any]]
    summary: Dict[str, Any]
    csv_path: str
    summary_path: str
    table: str = ""
    extra: Dict[str, Any] = field(default_factory=dict)


def _failure_row(token: str, log_name: str, reason: str, version: str) -> Dict[str, Any]:
    row: Dict[str, Any] = {"token": token, "valid": False, "reason": reason, "log_name": log_name}
    for key in V2_SUBSCORES if version == "v2" else V1_SUBSCORES:
        row[key] = float("nan")
    return row


def run_task(task: ScoringTask) -> List[Dict[str, Any]]:
    """Score the task's tokens; never raises for a token's problem (it becomes a failure row)."""
    version = task.backend.version
    rows: List[Dict[str, Any]] = []
    for token, trajectory in open_source(task.source).trajectories(task.log_name, task.tokens):
        path = task.cache_files.get(token)
        if isinstance(trajectory, TokenFailure):
            rows.append(_failure_row(token, task.log_name, trajectory.reason, version))
            continue
        if path is None:
            rows.append(_failure_row(token, task.log_name, f"missing metric cache: no cache file for token {token}", version))
            continue
        try:
            cache = task.backend.load(path)
        except Exception as error:
            reason = f"unreadable metric cache: {path}: {type(error).__name__}: {error}"
            rows.append(_failure_row(token, task.log_name, reason, version))
            continue
        facts = task.backend.describe(cache)
        try:
            scored = task.backend.score(cache, trajectory)
        except Exception as error:
            row = _failure_row(token, task.log_name, f"scoring failed: {type(error).__name__}: {error}", version)
            row.update(facts)
            rows.append(row)
            continue
        row = {"token": token, "valid": True, "reason": None}
        row.update(facts)
        row.update(scored)
        rows.append(row)
    return rows


def _chunks(tokens: List[str], size: Optional[int]) -> Iterable[List[str]]:
    if not size or size <= 0:
        yield tokens
        return
    for start in range(0, len(tokens), size):
        yield tokens[start:start + size]


def _split_tokens(source: TrajectorySource, split: Optional[SceneSplit], cache_index: Dict[str, str]) -> "OrderedDict":
    """Tokens to score per log: the scene split if given, else the tokens the source provides (grouped by cache log)."""
    if split is not None:
        return split.tokens_per_log()
    provided = source.provided_tokens()
    if provided is None:
        raise ValueError("an agent source needs a split (navsim_log_path + scene_filter) to know which scenes to plan")
    per_log: Dict[str, List[str]] = {}
    for token in provided:
        log = cache_log_and_token(cache_index[token])[0] if token in cache_index else "<no metric cache>"
        per_log.setdefault(log, []).append(token)
    return OrderedDict((log, sorted(per_log[log])) for log in sorted(per_log))


def run_evaluation(
    source: TrajectorySource,
    metric_cache_path: str,
    output_dir: str,
    version: str = "v2",
    split: Optional[SceneSplit] = None,
    worker: str = "process",
    num_workers: Optional[int] = None,
    resume: bool = True,
    backend: Any = None,
    max_tokens_per_task: Optional[int] = None,
    start_method: str = "spawn",
    ray_address: Optional[str] = None,
    ray_local_mode: bool = False,
    show_progress: bool = True,
    timestamp: Optional[str] = None,
) -> EvaluationResult:
    """Score every split token; write ``<output_dir>/<timestamp>.csv``, ``summary.json``; print the breakdown."""
    backend = backend if backend is not None else PDMBackend(version)
    if backend.version != version:
        raise ValueError(f"backend scores {backend.version} but version={version}")
    if isinstance(source, AgentSource) and split is None:
        split = source.split
    cache_index = backend.cache_index(metric_cache_path)
    per_log = _split_tokens(source, split, cache_index)
    split_tokens = [t for tokens in per_log.values() for t in tokens]
    split_set = set(split_tokens)
    provided = source.provided_tokens()
    extra: Dict[str, Any] = {
        "source": source.fingerprint(),
        "metric_cache_path": os.path.abspath(metric_cache_path),
        "unused_cache_tokens": sorted(set(cache_index) - split_set),
        "missing_cache_tokens": sorted(split_set - set(cache_index)),
    }
    if provided is not None:
        extra["source_only_tokens"] = sorted(set(provided) - split_set)
        extra["split_only_tokens"] = sorted(split_set - set(provided))
    if hasattr(source, "second_stage_tokens"):
        extra["second_stage_tokens_not_scored"] = len(source.second_stage_tokens())

    run_info = {"version": version, "source": source.fingerprint(), "backend": backend.fingerprint(),
                "metric_cache_path": os.path.abspath(metric_cache_path),
                "split": split.fingerprint() if split is not None else None}
    os.makedirs(output_dir, exist_ok=True)
    with ResultsJournal(journal_path(output_dir), run_info, resume=resume) as journal:
        tasks = [
            ScoringTask(log, chunk, {t: cache_index.get(t) for t in chunk}, source, backend)
            for log, tokens in per_log.items()
            for chunk in _chunks([t for t in tokens if t not in journal.rows], max_tokens_per_task)
            if chunk
        ]
        if journal.resumed_rows or journal.retried_tokens:
            logger.info("resuming: %d rows already in %s; %d failed tokens scored again", journal.resumed_rows,
                        journal.path, len(journal.retried_tokens))
        progress = _progress(len(split_tokens), journal.resumed_rows, show_progress)

        def on_rows(rows: List[Dict[str, Any]]) -> None:
            for row in rows:
                journal.append(row)
            progress.update(len(rows))

        try:
            run_tasks(run_task, tasks, worker, num_workers, on_rows, start_method, ray_address, ray_local_mode)
        finally:
            progress.close()
        rows = journal.ordered_rows(split_tokens)

    finalize_rows(rows, version, getattr(backend, "two_frame_comfort", None))
    extra["resumed_rows"] = journal.resumed_rows
    summary = summarize(rows, version, extra)
    stamp = timestamp or datetime.now().strftime("%Y.%m.%d.%H.%M.%S")
    csv_path = write_csv(os.path.join(output_dir, f"{stamp}.csv"), rows, version)
    summary["csv_path"] = csv_path
    summary_path = write_summary_json(os.path.join(output_dir, "summary.json"), summary)
    table = breakdown_table(summary)
    if show_progress:
        print(table)
    return EvaluationResult(rows, summary, csv_path, summary_path, table, extra)


class _NoProgress:
    def update(self, n: int) -> None:
        pass

    def close(self) -> None:
        pass


def _progress(total: int, initial: int, show: bool):
    if not show:
        return _NoProgress()
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, desc="PDM scoring", unit="token")


def load_rows_json(path: str) -> List[Dict[str, Any]]:  # small helper for notebooks / tests
    with open(path, encoding="utf-8") as handle:
        return [json.loads(line) for line in handle.read().splitlines()[1:] if line.strip()]
