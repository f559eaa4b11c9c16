"""Clearance from ego poses to PIE's predicted agents - a re-ranker feature, not in the paper.

The agent head predicts boxes (x, y, heading, length, width), confidences and velocities. This module moves the
confident ones at their predicted velocity and measures, per ego pose, the gap between bounding circles: a coarse
proxy that the re-ranker learns to read, not a collision test. Shapes in the docstring.
"""
from __future__ import annotations

from typing import Mapping

import numpy as np
import torch

from pie_agent.model.drivable_check import EGO_LENGTH, EGO_WIDTH

EGO_RADIUS = 0.5 * float(np.hypot(EGO_LENGTH, EGO_WIDTH))
FREE = 20.0  # metres: the gap reported where no confident agent is predicted


def agent_clearance(poses: torch.Tensor, pred: Mapping[str, torch.Tensor], threshold: float,
                    dt: float = 0.5) -> torch.Tensor:
    """(B, K, P, 3) ego poses ``dt``, 2 ``dt``, ... seconds ahead -> (B, K, P) the smallest distance from each
    (rear-axle) pose to the centres of the confident predicted agents at that time, minus both bounding radii.

    pred: ``agent_states`` (B, N, 5), ``agent_labels`` (B, N) logits (confident: sigmoid >= ``threshold``) and
    optional ``agent_velocities`` (B, N, 2; absent: the agents stand still); the same under ``dense_`` keys (the
    dense vehicle head, ``PIEConfig.dense_agent_head``) take precedence."""
    prefix = "dense_" if "dense_agent_states" in pred else ""
    states = pred[f"{prefix}agent_states"].float()  # (B, N, 5)
    confident = pred[f"{prefix}agent_labels"].float().sigmoid() >= threshold  # (B, N)
    velocity = pred.get(f"{prefix}agent_velocities")
    velocity = torch.zeros_like(states[..., :2]) if velocity is None else velocity.float()
    p = poses.shape[2]
    times = torch.arange(1, p + 1, dtype=poses.dtype, device=poses.device) * dt  # (P,)
    future = states[:, None, :, :2] + times[:, None, None] * velocity[:, None]  # (B, P, N, 2)
    radius = 0.5 * states[..., 3:5].norm(dim=-1)  # (B, N)
    gap = (poses[:, :, :, None, :2] - future[:, None]).norm(dim=-1) - radius[:, None, None] - EGO_RADIUS  # (B,K,P,N)
    gap = gap.masked_fill(~confident[:, None, None, :], FREE)
    return gap.amin(dim=-1) if gap.shape[-1] else torch.full(poses.shape[:3], FREE)


def clearance_columns(per_pose: torch.Tensor):
    """(B, K, P) :func:`agent_clearance` -> the re-ranker's scaled columns: ``min_clearance`` (B, K),
    ``overlap_steps`` (B, K: the share of poses with a negative gap) and the per-pose ``clearance_i`` (B, K, P); the
    gap is clamped to [-5, 20] m and divided by 10 so it stays in the features' range."""
    scaled = per_pose.clamp(-5.0, 20.0) / 10.0
    return scaled.amin(dim=-1), (per_pose < 0).float().sum(dim=-1) / per_pose.shape[-1], scaled
