"""Datasets from a Hydra config (NAVSIM ``run_training.build_datasets`` and the cache-only branch of ``main``).

Keys read: ``train_test_split.scene_filter``, ``navsim_log_path``, ``original_sensor_path``,
``synthetic_sensor_path``/``synthetic_scenes_path`` (optional), ``cache_path``, ``force_cache_computation``,
``use_cache_without_dataset``, ``train_logs``, ``val_logs``, ``val_log_fraction``.
"""

from __future__ import annotations

import inspect
import logging
from pathlib import Path
from typing import Any, List, Optional, Tuple

import torch
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from navsim_ext.training.dataset import CacheOnlyDataset, Dataset
from navsim_ext.training.log_split import list_log_names, split_log_names

logger = logging.getLogger(__name__)


def _scene_loader_class() -> Any:
    # Through the seam: with navsim installed its SceneLoader goes with its SceneFilter and dataclasses, except for
    # logs on our vector maps, which navsim's Scene cannot open (compat.scene_loader_class).
    # Imported late: the loader pulls in the whole data layer, which the cache-only path never needs.
    from navsim_ext.compat import scene_loader_class

    return scene_loader_class()


def _optional_list(cfg: DictConfig, key: str) -> Optional[List[str]]:
    value = cfg.get(key, None)
    return None if value is None else [str(v) for v in OmegaConf.to_container(value, resolve=True)]


def _optional_path(cfg: DictConfig, key: str) -> Optional[Path]:
    value = cfg.get(key, None)
    return None if value is None else Path(str(value))


def build_scene_loader(cfg: DictConfig, scene_filter: Any, sensor_config: Any) -> Any:
    """A ``SceneLoader`` over ``cfg.navsim_log_path`` with the given filter and sensors."""
    loader_class = _scene_loader_class()
    parameters = inspect.signature(loader_class.__init__).parameters
    # NAVSIM v1's loader calls the sensor folder sensor_blobs_path; v2 (and ours) original_sensor_path.
    sensor_key = "original_sensor_path" if "original_sensor_path" in parameters else "sensor_blobs_path"
    kwargs = {
        "data_path": Path(cfg.navsim_log_path),
        sensor_key: Path(cfg.original_sensor_path),
        "scene_filter": scene_filter,
        "sensor_config": sensor_config,
    }
    # v2 loaders also take the two-stage synthetic paths; pass them only where they exist on disk.
    for key in ("synthetic_sensor_path", "synthetic_scenes_path"):
        path = _optional_path(cfg, key)
        if key in parameters and path is not None and path.exists():
            kwargs[key] = path
    return loader_class(**kwargs)


def train_val_log_names(cfg: DictConfig, available: List[str]) -> Tuple[List[str], List[str]]:
    """``(train, val)`` log names from the config's lists (or the derived split) over ``available``."""
    train, val = split_log_names(
        available,
        train_logs=_optional_list(cfg, "train_logs"),
        val_logs=_optional_list(cfg, "val_logs"),
        val_fraction=float(cfg.get("val_log_fraction", 0.1)),
    )
    logger.info("train/val split: %d train logs, %d val logs", len(train), len(val))
    return train, val


def _instantiate_filter(cfg: DictConfig, log_names: List[str]) -> Any:
    scene_filter = instantiate(cfg.train_test_split.scene_filter)
    scene_filter.log_names = list(log_names)
    return scene_filter


def build_datasets(cfg: DictConfig, agent: Any, show_progress: bool = True) -> Tuple[torch.utils.data.Dataset, ...]:
    """``(train, val)`` datasets for ``agent``; val may be empty (one log only, or val_logs empty)."""
    feature_builders, target_builders = agent.get_feature_builders(), agent.get_target_builders()
    cache_path = cfg.get("cache_path", None)
    if cfg.get("use_cache_without_dataset", False):
        if cfg.get("force_cache_computation", False):
            raise ValueError("force_cache_computation must be false with use_cache_without_dataset=true")
        if cache_path is None:
            raise ValueError("use_cache_without_dataset=true needs cache_path")
        if not Path(cache_path).is_dir():
            raise FileNotFoundError(f"feature cache folder {cache_path} does not exist (use_cache_without_dataset)")
        available = sorted(p.name for p in Path(cache_path).iterdir() if p.is_dir())
        train_logs, val_logs = train_val_log_names(cfg, available)
        return tuple(
            CacheOnlyDataset(cache_path, feature_builders, target_builders, log_names=logs, show_progress=show_progress)
            for logs in (train_logs, val_logs)
        )

    filter_logs = instantiate(cfg.train_test_split.scene_filter).log_names
    available = list(filter_logs) if filter_logs is not None else list_log_names(cfg.navsim_log_path)
    train_logs, val_logs = train_val_log_names(cfg, available)
    datasets = []
    for logs in (train_logs, val_logs):
        loader = build_scene_loader(cfg, _instantiate_filter(cfg, logs), agent.get_sensor_config()) if logs else None
        datasets.append(
            Dataset(
                scene_loader=loader if loader is not None else _EmptyLoader(),
                feature_builders=feature_builders,
                target_builders=target_builders,
                cache_path=cache_path,
                force_cache_computation=bool(cfg.get("force_cache_computation", False)),
                show_progress=show_progress,
            )
        )
    return tuple(datasets)


class _EmptyLoader:
    """Stands in for a loader over zero logs (an empty log list means *no* logs, not *all* logs)."""

    tokens: List[str] = []

    def get_scene_from_token(self, token: str) -> Any:
        raise KeyError(f"token {token} not in an empty split")
