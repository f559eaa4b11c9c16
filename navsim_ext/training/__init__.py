"""Generic agent training, as NAVSIM's ``navsim.planning.training``: feature/target cache, datasets, Lightning module.

``from navsim_ext.training import Dataset, CacheOnlyDataset, AgentLightningModule``. Names are resolved
lazily so that importing e.g. ``navsim_ext.training.checkpoint`` does not import Lightning.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "Dataset": "navsim_ext.training.dataset",
    "CacheOnlyDataset": "navsim_ext.training.dataset",
    "AgentLightningModule": "navsim_ext.training.lightning_module",
    "CorruptCacheFileError": "navsim_ext.training.feature_cache",
    "load_feature_target_from_pickle": "navsim_ext.training.feature_cache",
    "dump_feature_target_to_pickle": "navsim_ext.training.feature_cache",
    "load_agent_state_dict": "navsim_ext.training.checkpoint",
    "split_log_names": "navsim_ext.training.log_split",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'navsim_ext.training' has no attribute {name!r}")
