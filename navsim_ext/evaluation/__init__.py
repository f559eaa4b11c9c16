"""Evaluation at scale: score an agent, a submission pickle or a trajectories file over a split (docs/evaluation.md).

``run_evaluation(source, metric_cache_path, output_dir, version="v2", split=..., worker="process")`` writes NAVSIM's
CSV, a JSON summary and a per-token journal (resume), and returns the rows and the summary.
"""
from __future__ import annotations

from navsim_ext.evaluation.backend import PDMBackend
from navsim_ext.evaluation.runner import EvaluationResult, run_evaluation, run_task
from navsim_ext.evaluation.sources import (
    AgentSource,
    SceneSplit,
    SubmissionSource,
    TokenFailure,
    TrajectoryFileSource,
    check_trajectory,
    read_trajectories_file,
)

__all__ = [
    "AgentSource",
    "EvaluationResult",
    "PDMBackend",
    "SceneSplit",
    "SubmissionSource",
    "TokenFailure",
    "TrajectoryFileSource",
    "check_trajectory",
    "read_trajectories_file",
    "run_evaluation",
    "run_task",
]
