"""Synthetic feature / target batches for the PIE model tests (shapes follow docs/pie_model.md)."""
from __future__ import annotations

import math
from typing import Dict, Tuple

import torch

from pie_agent.config import PIEConfig


def synthetic_batch(config: PIEConfig, batch: int, seed: int = 0) -> Tuple[Dict[str, torch.Tensor], Dict[str, torch.Tensor]]:
    """Random but structured features and targets: arcs for the ego, a few boxes, striped BEV maps."""
    gen = torch.Generator().manual_seed(seed)
    h, w, r = config.camera_height, config.camera_width, config.lidar_resolution
    command = torch.arange(batch) % 4  # left, straight, right, unknown, ...
    status = torch.zeros(batch, config.status_dim)
    status[torch.arange(batch), command] = 1.0
    status[:, 4:] = torch.randn(batch, config.status_dim - 4, generator=gen)
    features = {
        "camera_feature": torch.rand(batch, 3, h, w, generator=gen),
        "lidar_feature": (torch.rand(batch, 1, r, r, generator=gen) > 0.9).float(),
        "status_feature": status,
    }
    t = 0.5 * torch.arange(1, config.num_poses + 1, dtype=torch.float32)
    speed = 3.0 + 8.0 * torch.rand(batch, 1, generator=gen)
    curvature = torch.tensor([0.05, 0.0, -0.05, 0.0])[command % 4].unsqueeze(1)
    s = speed * t
    heading = curvature * s
    safe = torch.where(curvature == 0, torch.ones_like(curvature), curvature)
    turning = curvature != 0
    x = torch.where(turning, torch.sin(heading) / safe, s)
    y = torch.where(turning, (1 - torch.cos(heading)) / safe, torch.zeros_like(s))
    n = config.num_bounding_boxes
    valid = torch.zeros(batch, n, dtype=torch.bool)
    valid[:, : max(1, n // 3)] = True
    states = torch.zeros(batch, n, 5)
    states[..., :2] = (torch.rand(batch, n, 2, generator=gen) - 0.5) * 40
    states[..., 2] = (torch.rand(batch, n, generator=gen) - 0.5) * 2 * math.pi * 0.9
    states[..., 3], states[..., 4] = 4.5, 1.9
    states[~valid] = 0.0
    velocities = torch.randn(batch, n, 2, generator=gen) * 3 * valid[..., None]
    bev = torch.zeros(batch, config.bev_semantic_height, config.bev_semantic_width, dtype=torch.long)
    third = config.bev_semantic_width // 3
    for b in range(batch):
        bev[b, :, third:2 * third] = 1 + b % 3
        bev[b, : config.bev_semantic_height // 2, :third] = 4
    action = torch.where(command < 3, command, torch.full_like(command, -1))
    targets = {
        "trajectory": torch.stack([x, y, heading], dim=-1),
        "agent_states": states, "agent_labels": valid, "agent_velocities": velocities,
        "bev_semantic_map": bev, "action_label": action,
    }
    return features, targets
