"""Write an agent's feature/target cache only (mirrors ``navsim/planning/script/run_dataset_caching.py``).

    python -m navsim_ext.cli.run_dataset_caching agent=ego_status_mlp_agent train_test_split=mini \
        cache_path=/data/cache caching.num_workers=4

Caches every scene of ``train_test_split`` (train and val logs alike, as NAVSIM does), computing only the
files that are missing unless ``force_cache_computation=true``. NAVSIM distributes logs over a nuPlan/Ray
worker pool; here ``caching.num_workers > 1`` spreads groups of logs over spawned processes.
"""

from __future__ import annotations

import logging
import multiprocessing
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any, Dict, List

import hydra
import pytorch_lightning as pl
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from navsim_ext.training.data_setup import build_scene_loader
from navsim_ext.training.dataset import Dataset
from navsim_ext.training.log_split import list_log_names

logger = logging.getLogger(__name__)

# A path relative to this file, not "pkg://...": Hydra 1.2 (a stock NAVSIM install) resolves only that here.
CONFIG_PATH = "../configs/training"
CONFIG_NAME = "default_training"


def cache_logs(cfg: DictConfig, log_names: List[str], show_progress: bool = True) -> Dict[str, int]:
    """Cache the scenes of ``log_names`` for ``cfg.agent``; returns token counts ``{"computed", "reused"}``."""
    agent = instantiate(cfg.agent)
    scene_filter = instantiate(cfg.train_test_split.scene_filter)
    scene_filter.log_names = list(log_names)
    scene_loader = build_scene_loader(cfg, scene_filter, agent.get_sensor_config())
    dataset = Dataset(
        scene_loader=scene_loader,
        feature_builders=agent.get_feature_builders(),
        target_builders=agent.get_target_builders(),
        cache_path=str(cfg.cache_path),
        force_cache_computation=bool(cfg.force_cache_computation),
        show_progress=show_progress,
    )
    return {"computed": dataset.num_computed_tokens, "reused": dataset.num_reused_tokens}


def _cache_logs_worker(cfg_container: Dict[str, Any], log_names: List[str]) -> Dict[str, int]:
    return cache_logs(OmegaConf.create(cfg_container), log_names, show_progress=False)


def run_dataset_caching(cfg: DictConfig, show_progress: bool = True) -> Dict[str, int]:
    """Cache all scenes of the configured split; returns ``{"computed", "reused"}`` token counts."""
    pl.seed_everything(int(cfg.seed), workers=True)
    if cfg.get("cache_path", None) is None:
        raise ValueError("run_dataset_caching needs cache_path")
    filter_logs = instantiate(cfg.train_test_split.scene_filter).log_names
    log_names = sorted(filter_logs) if filter_logs is not None else list_log_names(cfg.navsim_log_path)
    num_workers = int((cfg.get("caching", {}) or {}).get("num_workers", 0))
    if num_workers <= 1 or len(log_names) <= 1:
        totals = cache_logs(cfg, log_names, show_progress=show_progress)
    else:
        # Resolve once here: ${now:...} and env lookups must give the workers the same values as the parent.
        container = OmegaConf.to_container(cfg, resolve=True)
        groups = [log_names[i::num_workers * 4] for i in range(min(len(log_names), num_workers * 4))]
        totals = {"computed": 0, "reused": 0}
        # spawn: forking a process that already initialised torch's thread pools can deadlock.
        context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=num_workers, mp_context=context) as pool:
            futures = [pool.submit(_cache_logs_worker, container, group) for group in groups]
            for future in tqdm(as_completed(futures), total=len(futures), desc="Caching log groups",
                               disable=not show_progress):
                for key, value in future.result().items():
                    totals[key] += value
    logger.info("feature cache %s: computed %d tokens, reused %d", cfg.cache_path, totals["computed"], totals["reused"])
    return totals


@hydra.main(config_path=CONFIG_PATH, config_name=CONFIG_NAME, version_base=None)
def main(cfg: DictConfig) -> None:
    """Console entry point (suggested name ``pie-navsim-cache``)."""
    run_dataset_caching(cfg)


if __name__ == "__main__":
    main()
