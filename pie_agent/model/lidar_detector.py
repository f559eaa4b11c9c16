"""A LiDAR-only vehicle detector: the dense vehicle head on its own trunk - not in the paper.

PIE's dense vehicle head (:mod:`pie_agent.model.dense_agent_head`) reads the fused BEV feature, which the planning
loss mostly trains. Session 24 measured that it misses half of the vehicles the LiDAR sees well and that neither a
bigger head nor head-only training on the frozen feature finds them (docs/learning_bench.md, "Which vehicles the
dense head misses"): the feature does not hold them. This block gives the same head a trunk of its own on the LiDAR
histograms alone, trained by the detection loss only: a stride-4 stem to the BEV feature's grid (R/4 cells, 2 m at
``bev_radius`` 64 and R = 256), then residual 3x3 blocks (He et al. 2016) and the CenterPoint-style head
(Yin et al. 2021). Rows are x, columns y, as in :func:`pie_agent.features.lidar_bev_histogram`.
"""
from __future__ import annotations

from typing import Dict

import torch
from torch import nn

from pie_agent.model.dense_agent_head import DenseAgentHead

Tensor = torch.Tensor


def _conv_bn_relu(in_channels: int, out_channels: int, kernel: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(in_channels, out_channels, kernel, stride, padding=kernel // 2, bias=False),
                         nn.BatchNorm2d(out_channels), nn.ReLU(inplace=True))


class ResidualBlock(nn.Module):
    """Two 3x3 conv + BN with an identity skip (ResNet's basic block at constant width and stride 1)."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.body = nn.Sequential(_conv_bn_relu(channels, channels, 3),
                                  nn.Conv2d(channels, channels, 3, padding=1, bias=False), nn.BatchNorm2d(channels))

    def forward(self, x: Tensor) -> Tensor:
        return torch.relu(x + self.body(x))


class LidarDetector(nn.Module):
    """(B, C, R, R) LiDAR histograms (the current sweep, optionally earlier ones moved into the current frame) ->
    the :class:`DenseAgentHead` outputs on the (R/4, R/4) grid: ``dense_heatmap``, ``dense_regression`` and the
    decoded ``dense_agent_states`` / ``dense_agent_labels`` / ``dense_agent_velocities``.

    Receptive field of a grid cell with the defaults: 65 histogram pixels (32 m at 0.5 m pixels): a cell sees a
    whole vehicle and the street around it."""

    def __init__(self, in_channels: int, bev_radius: float, max_agents: int, width: int = 64, blocks: int = 3) -> None:
        super().__init__()
        if in_channels < 1 or width < 2 or blocks < 0:
            raise ValueError(f"LidarDetector: in_channels {in_channels} must be >= 1, width {width} >= 2, "
                             f"blocks {blocks} >= 0")
        self.stem = nn.Sequential(_conv_bn_relu(in_channels, width // 2, 5, stride=2),
                                  _conv_bn_relu(width // 2, width, 3, stride=2))
        self.blocks = nn.Sequential(*[ResidualBlock(width) for _ in range(blocks)])
        self.head = DenseAgentHead(width, bev_radius, max_agents)

    def forward(self, lidar: Tensor) -> Dict[str, Tensor]:
        return self.head(self.blocks(self.stem(lidar.float())))


__all__ = ["LidarDetector", "ResidualBlock"]
