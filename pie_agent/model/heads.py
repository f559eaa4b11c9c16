"""Perception and auxiliary heads: agent boxes + classes (Transfuser ``AgentHead``), per-agent velocity
(paper Sec. III-C "Velocity Prediction"), the A-Head (left / straight / right, Sec. III-C "Action
Re-extraction") and the BEV semantic head (Transfuser)."""
from __future__ import annotations

import math
from typing import Dict, Tuple

import torch
import torch.nn.functional as F
from torch import nn


def mlp(in_dim: int, hidden_dim: int, out_dim: int) -> nn.Sequential:
    """Linear -> ReLU -> Linear (the two-layer MLP every Transfuser head uses)."""
    return nn.Sequential(nn.Linear(in_dim, hidden_dim), nn.ReLU(inplace=True), nn.Linear(hidden_dim, out_dim))


class AgentHead(nn.Module):
    """Agent queries (B, N, D) -> ``agent_states`` (B, N, 5) [x, y, heading, length, width] and logits (B, N)."""

    def __init__(self, d_model: int, d_ffn: int, bev_radius: float = 32.0) -> None:
        super().__init__()
        self.mlp_states = mlp(d_model, d_ffn, 5)
        self.mlp_label = nn.Linear(d_model, 1)
        self.bev_radius = bev_radius

    def forward(self, agent_queries: torch.Tensor) -> Dict[str, torch.Tensor]:
        states = self.mlp_states(agent_queries)
        # Bounded outputs as in Transfuser: centre inside the BEV square, heading in (-pi, pi).
        xy = states[..., :2].tanh() * self.bev_radius
        heading = states[..., 2:3].tanh() * math.pi
        states = torch.cat([xy, heading, states[..., 3:]], dim=-1)
        return {"agent_states": states, "agent_labels": self.mlp_label(agent_queries).squeeze(-1)}


class VelocityHead(nn.Module):
    """Agent velocity features (B, N, D) -> ``agent_velocities`` (B, N, 2) (vx, vy) in m/s, ego frame."""

    def __init__(self, d_model: int, d_ffn: int) -> None:
        super().__init__()
        self.mlp = mlp(d_model, d_ffn, 2)

    def forward(self, velocity_features: torch.Tensor) -> torch.Tensor:
        return self.mlp(velocity_features)


class ActionHead(nn.Module):
    """A-Head: action feature (B, D) -> logits (B, 3) over (left, straight, right)."""

    def __init__(self, d_model: int, d_ffn: int) -> None:
        super().__init__()
        self.mlp = mlp(d_model, d_ffn, 3)

    def forward(self, action_feature: torch.Tensor) -> torch.Tensor:
        return self.mlp(action_feature)


class BEVSemanticHead(nn.Module):
    """BEV feature (B, C, h, w) -> class logits (B, num_classes, H, W) resized to the target frame.

    The feature's rows span x in [-R, R), the target's only [0, R). Transfuser resizes the whole square onto the
    target, so the network has to learn that warp; with ``front_crop`` (not in the paper) the head reads rows
    h/2.. (x >= 0) and the resize is geometric (columns already agree: y from -R to R)."""

    def __init__(self, in_channels: int, num_classes: int, frame: Tuple[int, int], front_crop: bool = False) -> None:
        super().__init__()
        self.conv = nn.Conv2d(in_channels, in_channels, 3, padding=1)
        self.classifier = nn.Conv2d(in_channels, num_classes, 1)
        self.frame = tuple(frame)
        self.front_crop = front_crop

    def forward(self, bev_feature: torch.Tensor) -> torch.Tensor:
        logits = self.classifier(F.relu(self.conv(bev_feature)))
        if self.front_crop:  # after the conv, so the rows at x = 0 still see the context behind them
            logits = logits[:, :, logits.shape[2] // 2:]
        return F.interpolate(logits, size=self.frame, mode="bilinear", align_corners=False)


__all__ = ["AgentHead", "VelocityHead", "ActionHead", "BEVSemanticHead", "mlp"]
