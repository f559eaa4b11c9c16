"""Deliverables of the demo on top of the core pipeline: summary table, submission pickle, pictures.

Summary table: one row per agent, columns EPDMS, PDMS and the sub-scores NC, DAC, DDC, TLC, EP, TTC, LK, HC, EC
of the EPDMS (v2) run plus C (comfort) of the PDMS (v1) run, in percent like the NAVSIM papers. EC needs two
consecutive scenes of a log, which a world of one scene per log does not have, so it is empty ("-") there.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np

# column -> (metric run, key in that run's summary; "score" = the aggregate)
TABLE_COLUMNS: Tuple[Tuple[str, str, str], ...] = (
    ("EPDMS", "EPDMS", "score"),
    ("PDMS", "PDMS", "score"),
    ("NC", "EPDMS", "no_at_fault_collisions"),
    ("DAC", "EPDMS", "drivable_area_compliance"),
    ("DDC", "EPDMS", "driving_direction_compliance"),
    ("TLC", "EPDMS", "traffic_light_compliance"),
    ("EP", "EPDMS", "ego_progress"),
    ("TTC", "EPDMS", "time_to_collision_within_bound"),
    ("LK", "EPDMS", "lane_keeping"),
    ("HC", "EPDMS", "history_comfort"),
    ("EC", "EPDMS", "two_frame_extended_comfort"),
    ("C", "PDMS", "comfort"),
)
AGENT_LABELS = {"pie": "PIE (small preset)", "constant_velocity": "constant velocity",
                "ego_status_mlp": "ego-status MLP", "human": "human (log replay)"}
TABLE_ORDER = ("pie", "constant_velocity", "ego_status_mlp", "human")


def _percent(value: Any) -> Optional[float]:
    if value is None:
        return None
    value = float(value)
    return round(100.0 * value, 2) if math.isfinite(value) else None


def summary_rows(scores: Mapping[str, Mapping[str, Any]], order: Sequence[str] = TABLE_ORDER) -> List[Dict[str, Any]]:
    """``scores[agent][EPDMS|PDMS] = {score, subscores}`` -> rows ``{agent, label, EPDMS, PDMS, NC, ...}`` in percent.

    A missing metric run or sub-score becomes None; an agent of ``order`` absent from ``scores`` raises KeyError.
    """
    rows = []
    for agent in order:
        if agent not in scores:
            raise KeyError(f"summary table: no scores for agent {agent!r} (have {sorted(scores)})")
        row: Dict[str, Any] = {"agent": agent, "label": AGENT_LABELS.get(agent, agent)}
        for column, metric, key in TABLE_COLUMNS:
            run = scores[agent].get(metric) or {}
            row[column] = _percent(run.get("score") if key == "score" else (run.get("subscores") or {}).get(key))
        rows.append(row)
    return rows


def _cell(value: Optional[float]) -> str:
    return "-" if value is None else f"{value:.1f}"


def text_table(rows: Sequence[Mapping[str, Any]]) -> str:
    """Fixed-width table for the terminal."""
    width = max([len("agent")] + [len(r["label"]) for r in rows]) + 2
    lines = [f"{'agent':<{width}}" + "".join(f"{c:>7}" for c, _, _ in TABLE_COLUMNS)]
    lines.append("-" * len(lines[0]))
    for row in rows:
        lines.append(f"{row['label']:<{width}}" + "".join(f"{_cell(row[c]):>7}" for c, _, _ in TABLE_COLUMNS))
    return "\n".join(lines)


def markdown_table(rows: Sequence[Mapping[str, Any]]) -> str:
    """GitHub markdown table of the same rows."""
    header = "| agent | " + " | ".join(c for c, _, _ in TABLE_COLUMNS) + " |"
    rule = "|---|" + "---:|" * len(TABLE_COLUMNS)
    body = ["| " + row["label"] + " | " + " | ".join(_cell(row[c]) for c, _, _ in TABLE_COLUMNS) + " |" for row in rows]
    return "\n".join([header, rule, *body])


def choose_picture_tokens(tokens: Sequence[str], labels: Sequence[int], count: int) -> List[str]:
    """Up to ``count`` tokens: the first of each driving command (left, straight, right) first, then in order."""
    if len(tokens) != len(labels):
        raise ValueError(f"choose_picture_tokens: {len(tokens)} tokens but {len(labels)} labels")
    chosen: List[str] = []
    for wanted in (0, 1, 2):
        for token, label in zip(tokens, labels):
            if int(label) == wanted:
                chosen.append(token)
                break
    chosen = chosen[:count]
    chosen += [t for t in tokens if t not in chosen][: max(0, count - len(chosen))]
    return chosen


def write_trajectories_submission(trajectories_file: str, path: str, metadata: Mapping[str, Any],
                                  version: str = "v2") -> Dict[str, Any]:
    """A trajectories ``.npz`` (tokens, poses (N, 8, 3)) -> NAVSIM submission pickle via ``navsim_ext.submission``."""
    from navsim_ext.submission import build_submission, write_submission

    with np.load(trajectories_file, allow_pickle=False) as data:
        tokens = [str(t) for t in data["tokens"]]
        poses = np.asarray(data["poses"], dtype=np.float32)
    submission = build_submission({t: poses[i] for i, t in enumerate(tokens)}, metadata=metadata, version=version)
    return {"path": write_submission(path, submission), "tokens": len(tokens), "version": version}


def rescore_submission(path: str, metric_cache: str, output_dir: str, split) -> Dict[str, Any]:
    """EPDMS of the submission's first stage (checks that the pickle holds what was scored from the file)."""
    from navsim_ext.evaluation import PDMBackend, SubmissionSource, run_evaluation

    result = run_evaluation(SubmissionSource(path), metric_cache_path=metric_cache, output_dir=output_dir,
                            version="v2", split=split, worker="sequential", resume=False,
                            backend=PDMBackend("v2"), show_progress=False)
    return {"score": result.summary["score"], "valid": result.summary["num_valid"],
            "failed": result.summary["num_failed"]}


def draw_pictures(root: Path, checkpoint: str, anchors: str, tokens: Sequence[str], out_dir: Path) -> List[str]:
    """BEV + camera PNG per token through ``pie_agent.cli.visualize`` (config read from the checkpoint)."""
    import contextlib
    import io
    import json

    from pie_agent.cli import visualize

    argv = ["--data-path", str(root / "navsim_logs" / "synthetic"), "--sensor-path", str(root / "sensor_blobs" / "synthetic"),
            "--maps-root", str(root / "maps"), "--checkpoint", checkpoint, "--anchors", anchors, "--out-dir", str(out_dir)]
    for token in tokens:
        argv += ["--token", token]
    captured = io.StringIO()
    with contextlib.redirect_stdout(captured):
        visualize.main(argv)
    return list(json.loads(captured.getvalue().strip().splitlines()[-1])["pictures"])


def list_files(folder: Path, skip: Sequence[str] = ()) -> List[Tuple[str, int]]:
    """(relative path, bytes) of the files directly in ``folder`` and one level below, skipping named subfolders."""
    folder = Path(folder)
    out = []
    for path in sorted(folder.glob("*")) + sorted(folder.glob("*/*")):
        if path.is_file() and path.relative_to(folder).parts[0] not in skip:
            out.append((str(path.relative_to(folder)), path.stat().st_size))
    return out


__all__ = ["TABLE_COLUMNS", "summary_rows", "text_table", "markdown_table", "choose_picture_tokens",
           "write_trajectories_submission", "rescore_submission", "draw_pictures", "list_files", "AGENT_LABELS"]
