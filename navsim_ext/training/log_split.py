"""Train/validation split by log name (NAVSIM's ``train_logs`` / ``val_logs`` in ``run_training``).

NAVSIM ships fixed lists for the real logs. For any other data (synthetic worlds, ``mini``) a split is
derived here: deterministic, independent of the seed and of the order logs are listed in (so training and
caching runs agree on it), and adding a log does not move another one between train and val.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Iterable, List, Optional, Sequence, Tuple, Union


def list_log_names(navsim_log_path: Union[str, Path]) -> List[str]:
    """Stems of the ``*.pkl`` log files in ``navsim_log_path``, sorted."""
    path = Path(navsim_log_path)
    if not path.is_dir():
        raise FileNotFoundError(f"log folder {path} does not exist (check navsim_log_path / OPENSCENE_DATA_ROOT)")
    return sorted(p.stem for p in path.glob("*.pkl"))


def _hash_unit(log_name: str) -> float:
    """A stable pseudo-random number in [0, 1) per log name."""
    return int(hashlib.md5(log_name.encode("utf-8")).hexdigest()[:15], 16) / float(16 ** 15)


def split_log_names(
    available: Iterable[str],
    train_logs: Optional[Sequence[str]] = None,
    val_logs: Optional[Sequence[str]] = None,
    val_fraction: float = 0.1,
) -> Tuple[List[str], List[str]]:
    """Return ``(train, val)`` log names, both subsets of ``available``, disjoint when derived.

    - both lists given: each intersected with ``available`` (NAVSIM's behaviour);
    - one given: the other is the rest of ``available``;
    - none given: a log goes to val iff its name hashes below ``val_fraction`` (so adding logs never moves
      another one), except that train always keeps one log and, with n >= 2 logs, val gets at least one.
    """
    available = sorted(set(available))
    if not 0.0 <= val_fraction < 1.0:
        raise ValueError(f"val_log_fraction must be in [0, 1), got {val_fraction}")
    if train_logs is not None and val_logs is not None:
        train_set, val_set = set(train_logs), set(val_logs)
        return [n for n in available if n in train_set], [n for n in available if n in val_set]
    if train_logs is not None:
        train_set = set(train_logs)
        return [n for n in available if n in train_set], [n for n in available if n not in train_set]
    if val_logs is not None:
        val_set = set(val_logs)
        return [n for n in available if n not in val_set], [n for n in available if n in val_set]
    val_set = {n for n in available if _hash_unit(n) < val_fraction}
    by_hash = sorted(available, key=_hash_unit)
    if len(available) >= 2 and val_fraction > 0 and not val_set:
        val_set = {by_hash[0]}
    if available and len(val_set) == len(available):  # training needs at least one log
        val_set.discard(by_hash[-1])
    return [n for n in available if n not in val_set], [n for n in available if n in val_set]
