"""Transfuser's MLP trajectory head (navsim ``TrajectoryHead``), used when ``diffusion_head=False``."""
from __future__ import annotations

import math

import torch
from torch import nn

from pie_agent.model.heads import mlp


class TrajectoryMLPHead(nn.Module):
    """Trajectory query (B, D) -> poses (B, P, 3); x, y unbounded, heading = tanh * pi."""

    def __init__(self, d_model: int, d_ffn: int, num_poses: int = 8) -> None:
        super().__init__()
        self.num_poses = num_poses
        self.mlp = mlp(d_model, d_ffn, num_poses * 3)

    def forward(self, trajectory_query: torch.Tensor) -> torch.Tensor:
        poses = self.mlp(trajectory_query).view(-1, self.num_poses, 3)
        return torch.cat([poses[..., :2], poses[..., 2:].tanh() * math.pi], dim=-1)


__all__ = ["TrajectoryMLPHead"]
