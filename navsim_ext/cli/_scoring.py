"""Helpers shared by the scoring CLIs: Hydra config -> split, backend and run_evaluation arguments."""
from __future__ import annotations

import logging
from typing import Any, Dict, Optional

from omegaconf import DictConfig, OmegaConf

from navsim_ext.evaluation import PDMBackend, SceneSplit

logger = logging.getLogger(__name__)


def container(node: Any) -> Any:
    return OmegaConf.to_container(node, resolve=True) if isinstance(node, DictConfig) else node


def build_split(cfg: DictConfig) -> SceneSplit:
    return SceneSplit(
        navsim_log_path=str(cfg.navsim_log_path),
        scene_filter=container(cfg.train_test_split.scene_filter),
        original_sensor_path=str(cfg.original_sensor_path) if cfg.get("original_sensor_path") else None,
    )


def build_backend(cfg: DictConfig) -> PDMBackend:
    if str(cfg.get("traffic_agents", "non_reactive")) != "non_reactive":
        raise ValueError(f"traffic_agents={cfg.traffic_agents}: only non_reactive (log replay) is implemented")
    return PDMBackend(str(cfg.version), container(cfg.get("scorer")) or None)


def evaluation_kwargs(cfg: DictConfig) -> Dict[str, Any]:
    workers: Optional[int] = cfg.get("max_number_of_workers")
    return dict(
        metric_cache_path=str(cfg.metric_cache_path), output_dir=str(cfg.output_dir), version=str(cfg.version),
        worker=str(cfg.worker), num_workers=int(workers) if workers else None, resume=bool(cfg.resume),
        max_tokens_per_task=cfg.get("max_tokens_per_task"), start_method=str(cfg.get("start_method", "spawn")),
        ray_address=cfg.get("ray_address"), show_progress=bool(cfg.get("verbose", True)),
    )


def log_result(result) -> None:
    summary = result.summary
    logger.info("Finished: %d valid, %d failed; %s = %.4f. Results: %s, %s", summary["num_valid"],
                summary["num_failed"], summary["metric"], summary["score"], result.csv_path, result.summary_path)
    if summary["num_failed"]:
        logger.info("Failed tokens: %s", [f["token"] for f in summary["failures"]])
    for key in ("source_only_tokens", "split_only_tokens"):
        if summary.get(key):
            logger.warning("%s: %d (%s...)", key, len(summary[key]), summary[key][:5])
