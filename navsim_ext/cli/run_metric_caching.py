"""Build metric caches from our scenes and vector maps (NAVSIM's ``run_metric_caching.py``).

    NUPLAN_MAPS_ROOT=/data/world/maps python -m navsim_ext.cli.run_metric_caching train_test_split=synthetic \
        navsim_log_path=/data/world/navsim_logs/synthetic metric_cache_path=/data/metric_cache [version=v1]

Existing valid caches are kept (``force_feature_computation=true`` rebuilds them); scenes that cannot be cached
(no map, empty route) are reported and left out of the index.
"""
from __future__ import annotations

import logging
from typing import Any, Dict

import hydra
from omegaconf import DictConfig

from navsim_ext.cli._scoring import build_split
from navsim_ext.pdm.caching import cache_split

logger = logging.getLogger(__name__)
CONFIG_PATH = "../configs/metric_caching"
CONFIG_NAME = "default_metric_caching"


def run_metric_caching(cfg: DictConfig) -> Dict[str, Any]:
    workers = cfg.get("max_number_of_workers")
    summary = cache_split(
        build_split(cfg), str(cfg.metric_cache_path), worker=str(cfg.worker), num_workers=int(workers) if workers else None,
        force=bool(cfg.force_feature_computation), show_progress=bool(cfg.get("verbose", True)),
        ray_address=cfg.get("ray_address"), version=str(cfg.version),
    )
    logger.info("metric caching done: %d built, %d kept, %d failed; index %s", summary["built"], summary["kept"],
                len(summary["failed"]), summary["metadata_csv"])
    for token, reason in sorted(summary["failed"].items()):
        logger.warning("not cached: %s: %s", token, reason)
    return summary


@hydra.main(config_path=CONFIG_PATH, config_name=CONFIG_NAME, version_base=None)
def main(cfg: DictConfig) -> None:
    run_metric_caching(cfg)


if __name__ == "__main__":
    main()
