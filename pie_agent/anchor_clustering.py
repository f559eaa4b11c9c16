"""Command-specific planning anchors (paper Sec. III-B "Anchor Selection"): K-means (K = 20) of training GT
trajectories (x, y), separately for the left / straight / right driving commands, plus one set over all of them.

Output: the ``.npz`` format read by :func:`pie_agent.model.anchors.load_anchor_sets` - arrays ``left``,
``straight``, ``right``, ``all`` of shape (K, P, 2) float32 (ego frame, metres), and ``counts`` (4,) int64 =
trajectories per group (left, straight, right, all). Deterministic for a seed (k-means++ init, Lloyd iterations).
Trajectories come from a ``SceneLoader`` (the scene's future + the current driving command) or from a feature
cache written by the PIE target builder (``trajectory`` + ``action_label``).
"""
from __future__ import annotations

import gzip
import pickle
from pathlib import Path
from typing import Dict, Iterable, Optional, Tuple

import numpy as np

from pie_agent.model.anchors import ACTION_NAMES
from pie_agent.targets import action_label

GROUPS = ACTION_NAMES + ("all",)


def squared_distances(points: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """(M, D), (C, D) -> (M, C) squared Euclidean distances, without an (M, C, D) temporary."""
    d2 = (points ** 2).sum(1)[:, None] - 2.0 * points @ centres.T + (centres ** 2).sum(1)[None]
    return np.maximum(d2, 0.0)


def kmeans(points: np.ndarray, k: int, seed: int = 0, iterations: int = 100) -> np.ndarray:
    """Lloyd's k-means with k-means++ seeding. points (M, D) with M >= k -> centres (k, D) sorted by norm."""
    points = np.asarray(points, dtype=np.float64)
    if len(points) < k:
        raise ValueError(f"kmeans: {len(points)} points are fewer than k={k}")
    rng = np.random.default_rng(seed)
    centres = [points[rng.integers(len(points))]]
    nearest = squared_distances(points, centres[0][None])[:, 0]
    for _ in range(1, k):
        total = nearest.sum()
        index = rng.choice(len(points), p=nearest / total) if total > 0 else rng.integers(len(points))
        centres.append(points[index])
        nearest = np.minimum(nearest, squared_distances(points, points[index][None])[:, 0])
    centres = np.asarray(centres)
    for _ in range(iterations):
        distance = squared_distances(points, centres)
        assignment = distance.argmin(1)
        updated = centres.copy()
        for j in range(k):
            members = points[assignment == j]
            if len(members):
                updated[j] = members.mean(0)
            else:  # an empty cluster restarts at the point worst served by the current centres
                updated[j] = points[distance.min(1).argmax()]
        if np.allclose(updated, centres):
            break
        centres = updated
    order = np.lexsort((centres[:, 1], np.linalg.norm(centres, axis=1)))
    return centres[order]


def trajectories_from_loader(scene_loader, num_poses: int = 8, progress: bool = True) -> Tuple[np.ndarray, np.ndarray]:
    """GT futures (M, P, 2) and action labels (M,) (-1 unknown) of every scene of a ``SceneLoader``."""
    tokens = list(scene_loader.tokens)
    iterator: Iterable[str] = tokens
    if progress:
        from tqdm import tqdm

        iterator = tqdm(tokens, desc="anchor trajectories", unit="scene")
    trajectories, labels = [], []
    for token in iterator:
        scene = scene_loader.get_scene_from_token(token)
        trajectories.append(np.asarray(scene.get_future_trajectory(num_poses).poses, dtype=np.float64)[:, :2])
        current = scene.frames[scene.scene_metadata.num_history_frames - 1]
        labels.append(action_label(current.ego_status.driving_command))
    return np.asarray(trajectories).reshape(-1, num_poses, 2), np.asarray(labels, dtype=np.int64)


def trajectories_from_cache(cache_path: str, pattern: str = "pie_target*.gz") -> Tuple[np.ndarray, np.ndarray]:
    """Same from ``<cache>/<log>/<token>/pie_target*.gz`` files (the PIE target builder's cache)."""
    files = sorted(Path(cache_path).glob(f"*/*/{pattern}"))
    if not files:
        raise FileNotFoundError(f"no {pattern} files under {cache_path}/<log>/<token>/ (cache the PIE targets first)")
    trajectories, labels = [], []
    for path in files:
        try:
            with gzip.open(path, "rb") as handle:
                data = pickle.load(handle)
            trajectories.append(np.asarray(data["trajectory"], dtype=np.float64)[:, :2])
            labels.append(int(data["action_label"]))
        except Exception as error:
            raise ValueError(f"cannot read trajectory/action_label from cache file {path}: {error}") from error
    return np.asarray(trajectories), np.asarray(labels, dtype=np.int64)


def cluster_anchor_sets(trajectories: np.ndarray, labels: np.ndarray, k: int = 20, seed: int = 0,
                        fill_small_groups: bool = False) -> Dict[str, np.ndarray]:
    """{left, straight, right, all: (k, P, 2) float32, counts: (4,)} from (M, P, 2) trajectories and labels.

    A group with fewer than ``k`` trajectories raises ValueError naming it, unless ``fill_small_groups``: then
    the group keeps its own trajectories and is completed with the ``all`` centres nearest to its mean
    (a group with none gets the ``all`` set).
    """
    trajectories = np.asarray(trajectories, dtype=np.float64)
    if trajectories.ndim != 3 or trajectories.shape[-1] != 2:
        raise ValueError(f"cluster_anchor_sets: trajectories must be (M, P, 2), got {trajectories.shape}")
    labels = np.asarray(labels).reshape(-1)
    if len(labels) != len(trajectories):
        raise ValueError(f"cluster_anchor_sets: {len(trajectories)} trajectories but {len(labels)} labels")
    num_poses = trajectories.shape[1]
    flat = trajectories.reshape(len(trajectories), -1)
    out: Dict[str, np.ndarray] = {"all": kmeans(flat, k, seed)}
    counts = []
    for index, name in enumerate(ACTION_NAMES):
        members = flat[labels == index]
        counts.append(len(members))
        if len(members) >= k:
            out[name] = kmeans(members, k, seed)
            continue
        if not fill_small_groups:
            raise ValueError(f"anchor group {name!r} has {len(members)} trajectories, fewer than k={k} "
                             f"(group sizes left/straight/right: {[int((labels == i).sum()) for i in range(3)]}); "
                             "use more scenes or fill_small_groups=True (CLI: --fill-small-groups)")
        reference = members.mean(0) if len(members) else flat.mean(0)
        nearest = np.argsort(((out["all"] - reference) ** 2).sum(-1))[: k - len(members)]
        out[name] = np.concatenate([members, out["all"][nearest]])
    result = {name: out[name].reshape(k, num_poses, 2).astype(np.float32) for name in GROUPS}
    result["counts"] = np.asarray(counts + [len(flat)], dtype=np.int64)
    return result


def save_anchor_sets(anchor_sets: Dict[str, np.ndarray], path: str) -> str:
    """Write the ``.npz`` (creating the folder); the file re-loads with ``load_anchor_sets``."""
    if not str(path).endswith(".npz"):
        raise ValueError(f"anchor file {path} must end with .npz")
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, **anchor_sets)
    return str(path)


def plot_anchor_sets(anchor_sets: Dict[str, np.ndarray], path: str, title: Optional[str] = None) -> str:
    """PNG with one panel per command set (x forward = up, y left = left)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    counts = anchor_sets.get("counts", np.zeros(4, dtype=np.int64))
    fig, axes = plt.subplots(1, 3, figsize=(12, 5), sharey=True)
    for index, (ax, name) in enumerate(zip(axes, ACTION_NAMES)):
        for anchor in anchor_sets[name]:
            ax.plot(-anchor[:, 1], anchor[:, 0], "o-", ms=2, lw=1.0)
        ax.plot([0], [0], "k^", ms=8)
        ax.set_title(f"{name} ({int(counts[index])} trajectories)", fontsize=10)
        ax.set_xlabel("lateral [m] (left <-)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("forward [m]")
    if title:
        fig.suptitle(title, fontsize=10)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100, bbox_inches="tight")
    plt.close(fig)
    return str(path)


__all__ = ["kmeans", "cluster_anchor_sets", "trajectories_from_loader", "trajectories_from_cache",
           "save_anchor_sets", "plot_anchor_sets", "GROUPS"]
