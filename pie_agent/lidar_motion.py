"""What the LiDAR saw move: an earlier frame's returns against the current ones - inputs of the candidate re-ranker
(:mod:`pie_agent.candidate_scorer`), not in the paper, and off by default (``PIEConfig.motion_lidar_frames_back``;
the feature builder then also writes ``previous_lidar_feature``, :func:`pie_agent.features.previous_lidar_histogram`).

One frame of LiDAR cannot tell a parked car from one about to leave, and that is where the re-ranker's picks still
collide: they drive through current returns that a safe candidate avoids, while elsewhere candidates that pass as
close are safe because the lead vehicle drives on. With the returns of a frame ``n`` steps (0.5 s each) earlier,
moved into the current ego frame by the ego's own motion, each current return that has an earlier return within
``tolerance`` cells is *static* (it stood still, or moved less than ~``tolerance`` cells in ``n / 2`` s), every
other one *moving*. The clearance of each candidate pose to the two kinds (:func:`pie_agent.lidar_clearance.
lidar_clearance`) lets the re-ranker learn to keep away from what stands still and to follow what moves. Caveat: a
vehicle moving along one of its own long sides keeps that side's returns on the same line, so side returns of a
passing car can read static; its front and rear faces move along their normal and read moving.
"""
from __future__ import annotations

from typing import Tuple

import torch
import torch.nn.functional as F

from pie_agent.lidar_clearance import CLEARANCE_CAP, lidar_clearance

MOTION_TOLERANCE_CELLS = 1  # an earlier return within this many cells (0.25 m each at 256 over 64 m) = static
MOTION_BLOCKED = 1.0  # metres, as pie_agent.lidar_clearance.LIDAR_BLOCKED
NUM_POSES = 8
MOTION_NAMES = ("static_min_clearance", "static_blocked_steps", "moving_min_clearance", "moving_blocked_steps") + \
    tuple(f"{kind}_{i}" for kind in ("static", "moving") for i in range(NUM_POSES))


def split_returns(current: torch.Tensor, previous: torch.Tensor,
                  tolerance: int = MOTION_TOLERANCE_CELLS) -> Tuple[torch.Tensor, torch.Tensor]:
    """(B, 1, R, R) current and earlier histograms (same frame and grid) -> (static, moving), each (B, 1, R, R)
    float 0/1: current returns with / without an earlier return within ``tolerance`` cells (Chebyshev)."""
    if current.shape != previous.shape or current.dim() != 4 or current.shape[1] != 1:
        raise ValueError(f"split_returns: current {tuple(current.shape)} and previous {tuple(previous.shape)} must "
                         "both be (B, 1, R, R)")
    now = current > 0
    near_before = F.max_pool2d((previous > 0).float(), 2 * tolerance + 1, stride=1, padding=tolerance) > 0
    return (now & near_before).float(), (now & ~near_before).float()


def motion_features(current: torch.Tensor, previous: torch.Tensor, poses: torch.Tensor,
                    bev_radius: float) -> torch.Tensor:
    """(B, 1, R, R) current and earlier histograms and (B, K, P, 3) candidate poses -> (B, K, len(MOTION_NAMES))
    float32: for static and for moving returns, the smallest footprint clearance over the poses and the share of
    poses closer than :data:`MOTION_BLOCKED`, then the per-pose clearances; metres / :data:`CLEARANCE_CAP`."""
    if poses.shape[2] != NUM_POSES:
        raise ValueError(f"motion_features: candidates have {poses.shape[2]} poses, laid out for {NUM_POSES}")
    static, moving = split_returns(current, previous)
    summary, profile = [], []
    for returns in (static, moving):
        clearance = lidar_clearance(returns, poses, bev_radius)  # (B, K, P) metres
        summary += [clearance.amin(dim=-1) / CLEARANCE_CAP, (clearance < MOTION_BLOCKED).float().mean(dim=-1)]
        profile.append(clearance / CLEARANCE_CAP)
    return torch.cat([torch.stack(summary, dim=-1), *profile], dim=-1).float()


__all__ = ["MOTION_NAMES", "MOTION_TOLERANCE_CELLS", "split_returns", "motion_features"]
