"""Planning anchors: three command-specific sets (left / straight / right) of K trajectories (paper Sec. III-B,
"Anchor Selection"), or one DiffusionDrive set, and their selection per sample.

File format (written by the anchor clustering tool):
  * ``.npz`` with arrays ``left``, ``straight``, ``right``, each ``(K, P, 2)`` or ``(K, P, 3)`` float (x, y[, heading])
    in metres / radians, ego rear-axle frame (x forward, y left), P = 8 poses at 0.5 s. An optional array
    ``all`` ``(K, P, 2|3)`` (K-means over every trajectory) is the single set used when anchor selection is off.
  * ``.npy`` of shape ``(K, P, 2|3)``: one set (DiffusionDrive's ``kmeans_navsim_traj_20.npy``); with anchor
    selection on, the same set is used for all three commands.
Headings are dropped: only (x, y) are diffused.
"""
from __future__ import annotations

import os
from typing import Optional

import numpy as np
import torch
from torch import nn

ACTION_NAMES = ("left", "straight", "right")


def fallback_anchor_sets(num_anchors: int = 20, num_poses: int = 8, dt: float = 0.5) -> np.ndarray:
    """Deterministic constant-speed, constant-curvature arcs: (3, K, P, 2) for left / straight / right.

    Speeds span 1..15 m/s; over the horizon a left (right) arc turns by +0.15..+1.5 rad (negative), a
    straight one by at most 0.06 rad either way; curvature is capped at 0.2 1/m (5 m radius). Used for
    tests and when no clustered file is available.
    """
    speeds = np.linspace(1.0, 15.0, 5)
    per_speed = int(np.ceil(num_anchors / len(speeds)))
    t = dt * np.arange(1, num_poses + 1)
    turn = np.linspace(0.15, 1.5, per_speed)
    sets = []
    for heading_changes in (turn, np.linspace(-0.06, 0.06, per_speed), -turn):
        arcs = []
        for speed in speeds:
            s = speed * t
            for change in heading_changes:
                kappa = float(np.clip(change / s[-1], -0.2, 0.2))
                if abs(kappa) < 1e-9:
                    arcs.append(np.stack([s, np.zeros_like(s)], axis=-1))
                else:
                    arcs.append(np.stack([np.sin(kappa * s) / kappa, (1 - np.cos(kappa * s)) / kappa], axis=-1))
        sets.append(np.stack(arcs[:num_anchors]))
    return np.stack(sets).astype(np.float32)


def _check_set(name: str, array: np.ndarray, path: str, num_anchors: int, num_poses: int) -> np.ndarray:
    array = np.asarray(array, dtype=np.float32)
    if array.ndim != 3 or array.shape[0] != num_anchors or array.shape[1] != num_poses or array.shape[2] not in (2, 3):
        raise ValueError(f"{path}: anchor array {name!r} has shape {array.shape}, "
                         f"expected ({num_anchors}, {num_poses}, 2 or 3)")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{path}: anchor array {name!r} contains non-finite values")
    return array[..., :2]


def load_anchor_sets(path: Optional[str], selection: bool, num_anchors: int = 20, num_poses: int = 8) -> np.ndarray:
    """Anchors as ``(3, K, P, 2)`` when ``selection`` else ``(1, K, P, 2)``; ``path=None`` -> fallback arcs."""
    if path is None:
        sets = fallback_anchor_sets(num_anchors, num_poses)
        # Single-set fallback: anchor k from command set k % 3, so every direction and speed is represented.
        return sets if selection else sets[np.arange(num_anchors) % 3, np.arange(num_anchors)][None]
    if not os.path.isfile(path):
        raise FileNotFoundError(f"anchor file not found: {path}")
    if path.endswith(".npy"):
        single = _check_set("<npy>", np.load(path), path, num_anchors, num_poses)
        return np.stack([single] * 3) if selection else single[None]
    if not path.endswith(".npz"):
        raise ValueError(f"{path}: anchor file must be .npz (left/straight/right[/all]) or .npy (one set)")
    with np.load(path) as data:
        keys = set(data.files)
        if selection:
            missing = [k for k in ACTION_NAMES if k not in keys]
            if missing:
                raise ValueError(f"{path}: anchor file lacks array(s) {missing} (has {sorted(keys)})")
            return np.stack([_check_set(k, data[k], path, num_anchors, num_poses) for k in ACTION_NAMES])
        if "all" not in keys:
            raise ValueError(f"{path}: single-set mode (use_anchor_selection=False) needs an 'all' array "
                             f"(has {sorted(keys)})")
        return _check_set("all", data["all"], path, num_anchors, num_poses)[None]


def command_to_action(status_feature: torch.Tensor) -> torch.Tensor:
    """Driving command one-hot in ``status_feature[:, :4]`` -> action index (B,) in {0, 1, 2}, -1 for unknown."""
    command = status_feature[:, :4]
    index = command.argmax(dim=-1)
    known = (command[:, :3].max(dim=-1).values > 0.5) & (index < 3)
    return torch.where(known, index, torch.full_like(index, -1))


class AnchorBank(nn.Module):
    """Frozen anchor sets (S, K, P, 2) (a non-trainable Parameter, counted like DiffusionDrive's) and selection."""

    def __init__(self, anchors: np.ndarray) -> None:
        super().__init__()
        self.anchors = nn.Parameter(torch.as_tensor(anchors, dtype=torch.float32), requires_grad=False)

    @property
    def num_sets(self) -> int:
        return self.anchors.shape[0]

    def select(self, action_index: torch.Tensor) -> torch.Tensor:
        """action_index (B,) in {0, 1, 2} (ignored with one set) -> anchors (B, K, P, 2)."""
        if self.num_sets == 1:
            return self.anchors[0].unsqueeze(0).expand(action_index.shape[0], -1, -1, -1)
        return self.anchors[action_index.clamp(0, self.num_sets - 1)]


__all__ = ["AnchorBank", "ACTION_NAMES", "fallback_anchor_sets", "load_anchor_sets", "command_to_action"]
