"""On-disk feature/target cache in NAVSIM's layout (``navsim.planning.training.dataset`` helpers).

Layout, identical to NAVSIM v1/v2 so caches are interchangeable::

    <cache_path>/<log_name>/<initial_token>/<builder.get_unique_name()>.gz

Each file is ``gzip`` (compresslevel 1) around a ``pickle`` of the dict of tensors the builder returned.
Unlike NAVSIM, files are written atomically (temporary file in the same folder + ``os.replace``), so a
caching run killed half way never leaves a truncated ``.gz`` that a later run would take as valid.
"""

from __future__ import annotations

import gzip
import os
import pickle
import uuid
import zlib
from pathlib import Path
from typing import Dict, Iterable, List, Optional, Set, Union

import torch
from tqdm import tqdm

CACHE_FILE_SUFFIX = ".gz"
_TMP_MARKER = ".tmp-"


class CorruptCacheFileError(RuntimeError):
    """A cache file exists but cannot be read back as a dict of tensors."""

    def __init__(self, path: Union[str, Path], reason: str):
        self.path = Path(path)
        super().__init__(
            f"corrupt feature/target cache file {self.path}: {reason}. Delete it (or the token folder) or rerun "
            f"with force_cache_computation=true to recompute it."
        )


def cache_file_path(token_path: Union[str, Path], builder_name: str) -> Path:
    """Path of one builder's file inside a token folder: ``<token_path>/<builder_name>.gz``."""
    return Path(token_path) / (builder_name + CACHE_FILE_SUFFIX)


def dump_feature_target_to_pickle(path: Union[str, Path], data_dict: Dict[str, torch.Tensor]) -> None:
    """Write ``data_dict`` as gzip(level 1)+pickle to ``path`` atomically (tmp file + rename)."""
    path = Path(path)
    if not isinstance(data_dict, dict):
        raise TypeError(f"builder output for {path} must be a dict of tensors, got {type(data_dict).__name__}")
    # The temporary name does not end in ".gz", so scans never mistake a half-written file for a cache entry.
    tmp_path = path.with_name(f"{path.name}{_TMP_MARKER}{os.getpid()}-{uuid.uuid4().hex[:8]}")
    try:
        with gzip.open(tmp_path, "wb", compresslevel=1) as f:
            pickle.dump(data_dict, f)
        os.replace(tmp_path, path)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def load_feature_target_from_pickle(path: Union[str, Path]) -> Dict[str, torch.Tensor]:
    """Read one cache file; raise :class:`CorruptCacheFileError` (naming the file) if it is unreadable."""
    path = Path(path)
    try:
        with gzip.open(path, "rb") as f:
            data_dict = pickle.load(f)
    except FileNotFoundError:
        raise
    except (EOFError, OSError, zlib.error, pickle.UnpicklingError, AttributeError, ImportError, ValueError) as error:
        raise CorruptCacheFileError(path, f"{type(error).__name__}: {error}") from error
    if not isinstance(data_dict, dict):
        raise CorruptCacheFileError(path, f"expected a dict of tensors, found {type(data_dict).__name__}")
    return data_dict


def load_token_dicts(token_path: Union[str, Path], builder_names: Iterable[str]) -> Dict[str, torch.Tensor]:
    """Merge the dicts of several builders' files of one token (later builders overwrite earlier keys)."""
    merged: Dict[str, torch.Tensor] = {}
    for name in builder_names:
        merged.update(load_feature_target_from_pickle(cache_file_path(token_path, name)))
    return merged


def scan_cache(
    cache_path: Union[str, Path],
    log_names: Optional[Iterable[str]] = None,
    show_progress: bool = True,
) -> Dict[str, Path]:
    """Map every token folder under ``cache_path`` (two levels: log/token) to its path.

    :param log_names: restrict to these log folders (missing ones are skipped), default all.
    :return: ``{token: <cache_path>/<log>/<token>}``, logs and tokens in sorted order.
    """
    cache_path = Path(cache_path)
    if not cache_path.is_dir():
        return {}
    if log_names is None:
        log_dirs = sorted(p for p in cache_path.iterdir() if p.is_dir())
    else:
        log_dirs = [cache_path / name for name in sorted(set(log_names)) if (cache_path / name).is_dir()]
    token_paths: Dict[str, Path] = {}
    for log_dir in tqdm(log_dirs, desc="Scanning feature cache", unit="log", disable=not show_progress, leave=False):
        for entry in sorted(os.scandir(log_dir), key=lambda e: e.name):
            if entry.is_dir():
                token_paths[entry.name] = Path(entry.path)
    return token_paths


def missing_builder_names(token_path: Union[str, Path], builder_names: List[str]) -> List[str]:
    """Names of the builders whose ``.gz`` file is absent from ``token_path`` (all of them if it does not exist)."""
    try:
        present: Set[str] = set(os.listdir(token_path))
    except FileNotFoundError:
        return list(builder_names)
    return [name for name in builder_names if name + CACHE_FILE_SUFFIX not in present]


def check_unique_builder_names(builder_names: List[str]) -> None:
    """Two builders of one agent sharing a unique name would overwrite each other's cache file."""
    seen: Set[str] = set()
    for name in builder_names:
        if name in seen:
            raise ValueError(f"two feature/target builders share the unique name {name!r}; cache files would collide")
        seen.add(name)
