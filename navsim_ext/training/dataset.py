"""Training datasets over a feature/target cache (mirrors ``navsim.planning.training.dataset``).

``Dataset`` wraps a ``SceneLoader``; ``CacheOnlyDataset`` reads a finished cache without one. Both return
``(features, targets)`` dicts exactly as NAVSIM's do, and read/write the same on-disk layout
(see :mod:`navsim_ext.training.feature_cache`). Deliberate differences from NAVSIM:

* reuse is per file: only the builder files that are missing are computed, so a second run over the same
  cache computes nothing, and adding a builder to an agent only computes that builder;
* files are written atomically, and a corrupt file is recomputed (``Dataset``) or reported by name
  (``CacheOnlyDataset``) instead of failing deep inside ``pickle``;
* token order is fixed (sorted) when scanning, so a cache-only run is reproducible.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple

import torch
from tqdm import tqdm

from navsim_ext.training.feature_cache import (
    CorruptCacheFileError,
    cache_file_path,
    check_unique_builder_names,
    dump_feature_target_to_pickle,
    load_token_dicts,
    missing_builder_names,
    scan_cache,
)

logger = logging.getLogger(__name__)

Sample = Tuple[Dict[str, torch.Tensor], Dict[str, torch.Tensor]]


def _builder_names(builders: Sequence[Any]) -> List[str]:
    return [builder.get_unique_name() for builder in builders]


class Dataset(torch.utils.data.Dataset):
    """Samples of a ``SceneLoader``, computed by the agent's builders, optionally through a disk cache.

    :param scene_loader: any object with ``tokens`` and ``get_scene_from_token(token)`` (NAVSIM's or ours).
    :param feature_builders: builders run on ``scene.get_agent_input()``.
    :param target_builders: builders run on the ``Scene``.
    :param cache_path: cache root; ``None`` computes every sample on the fly.
    :param force_cache_computation: recompute every token's files even if present (NAVSIM's default is
        ``True`` in its YAML; ours is ``False``: reuse).
    :param show_progress: tqdm bars for scanning and caching.
    """

    def __init__(
        self,
        scene_loader: Any,
        feature_builders: List[Any],
        target_builders: List[Any],
        cache_path: Optional[str] = None,
        force_cache_computation: bool = False,
        show_progress: bool = True,
    ):
        super().__init__()
        self._scene_loader = scene_loader
        self._feature_builders = list(feature_builders)
        self._target_builders = list(target_builders)
        self._feature_names = _builder_names(self._feature_builders)
        self._target_names = _builder_names(self._target_builders)
        check_unique_builder_names(self._feature_names + self._target_names)
        # NAVSIM's loader rebuilds its token list on every ``tokens`` access; take it once.
        self.tokens: List[str] = list(scene_loader.tokens)
        self._cache_path: Optional[Path] = Path(cache_path) if cache_path else None
        self._force_cache_computation = force_cache_computation
        self._show_progress = show_progress
        self._token_paths: Dict[str, Path] = {}
        self.num_reused_tokens = 0
        self.num_computed_tokens = 0
        if self._cache_path is not None:
            self._token_paths = scan_cache(self._cache_path, show_progress=show_progress)
            self.cache_dataset()

    @property
    def cache_path(self) -> Optional[Path]:
        return self._cache_path

    def _all_names(self) -> List[str]:
        return self._feature_names + self._target_names

    def _names_to_compute(self, token: str) -> List[str]:
        """Builder names whose file must be (re)computed for ``token``."""
        if self._force_cache_computation or token not in self._token_paths:
            return self._all_names()
        return missing_builder_names(self._token_paths[token], self._all_names())

    def _cache_scene_with_token(self, token: str, names: Optional[List[str]] = None) -> None:
        """Compute the builders named in ``names`` (default all) for ``token`` and write their files."""
        names = self._all_names() if names is None else names
        scene = self._scene_loader.get_scene_from_token(token)
        metadata = scene.scene_metadata
        token_path = self._cache_path / metadata.log_name / metadata.initial_token
        token_path.mkdir(parents=True, exist_ok=True)
        if any(name in names for name in self._feature_names):
            agent_input = scene.get_agent_input()
            for builder, name in zip(self._feature_builders, self._feature_names):
                if name in names:
                    dump_feature_target_to_pickle(cache_file_path(token_path, name), builder.compute_features(agent_input))
        for builder, name in zip(self._target_builders, self._target_names):
            if name in names:
                dump_feature_target_to_pickle(cache_file_path(token_path, name), builder.compute_targets(scene))
        self._token_paths[token] = token_path

    def cache_dataset(self) -> None:
        """Write every missing (or, when forced, every) builder file of the loader's tokens."""
        if self._cache_path is None:
            raise ValueError("Dataset.cache_dataset() needs a cache_path")
        self._cache_path.mkdir(parents=True, exist_ok=True)
        work = [(token, self._names_to_compute(token)) for token in self.tokens]
        work = [(token, names) for token, names in work if names]
        self.num_computed_tokens = len(work)
        self.num_reused_tokens = len(self.tokens) - len(work)
        logger.info(
            "feature cache %s: %d of %d tokens already cached, computing %d",
            self._cache_path, self.num_reused_tokens, len(self.tokens), len(work),
        )
        for token, names in tqdm(work, desc="Caching features/targets", unit="scene", disable=not self._show_progress):
            self._cache_scene_with_token(token, names)

    def _load_cached(self, token: str) -> Sample:
        token_path = self._token_paths[token]
        return load_token_dicts(token_path, self._feature_names), load_token_dicts(token_path, self._target_names)

    def _compute(self, token: str) -> Sample:
        scene = self._scene_loader.get_scene_from_token(token)
        agent_input = scene.get_agent_input()
        features: Dict[str, torch.Tensor] = {}
        targets: Dict[str, torch.Tensor] = {}
        for builder in self._feature_builders:
            features.update(builder.compute_features(agent_input))
        for builder in self._target_builders:
            targets.update(builder.compute_targets(scene))
        return features, targets

    def __len__(self) -> int:
        return len(self.tokens)

    def __getitem__(self, idx: int) -> Sample:
        token = self.tokens[idx]
        if self._cache_path is None:
            return self._compute(token)
        if token not in self._token_paths:
            raise KeyError(f"token {token} has not been cached under {self._cache_path}; call cache_dataset() first")
        try:
            return self._load_cached(token)
        except CorruptCacheFileError as error:
            # We hold the scene loader, so a damaged file is repairable: recompute this token and go on.
            logger.warning("%s -- recomputing token %s", error, token)
            self._cache_scene_with_token(token)
            return self._load_cached(token)


class CacheOnlyDataset(torch.utils.data.Dataset):
    """Samples read from a finished cache, no ``SceneLoader`` needed (``use_cache_without_dataset=true``).

    :param cache_path: cache root; must exist.
    :param log_names: only these log folders (those that exist); default every folder.
    """

    def __init__(
        self,
        cache_path: str,
        feature_builders: List[Any],
        target_builders: List[Any],
        log_names: Optional[List[str]] = None,
        show_progress: bool = True,
    ):
        super().__init__()
        self._cache_path = Path(cache_path)
        if not self._cache_path.is_dir():
            raise FileNotFoundError(f"feature cache folder {self._cache_path} does not exist")
        self._feature_names = _builder_names(feature_builders)
        self._target_names = _builder_names(target_builders)
        check_unique_builder_names(self._feature_names + self._target_names)
        all_names = self._feature_names + self._target_names
        token_paths = scan_cache(self._cache_path, log_names=log_names, show_progress=show_progress)
        self._token_paths = {t: p for t, p in token_paths.items() if not missing_builder_names(p, all_names)}
        self.log_names = sorted({p.parent.name for p in self._token_paths.values()})
        self.tokens: List[str] = list(self._token_paths)
        incomplete = len(token_paths) - len(self._token_paths)
        if incomplete:
            logger.warning("%s: skipping %d token folders that lack some of %s", self._cache_path, incomplete, all_names)

    def __len__(self) -> int:
        return len(self.tokens)

    def __getitem__(self, idx: int) -> Sample:
        token_path = self._token_paths[self.tokens[idx]]
        return load_token_dicts(token_path, self._feature_names), load_token_dicts(token_path, self._target_names)
