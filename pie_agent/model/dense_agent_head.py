"""Dense vehicle head on the BEV feature, CenterPoint-style - not in the paper.

PIE's agent head regresses 30 boxes from queries that read an 8x8 token grid (16 m cells at ``bev_radius`` 64), and
its Hungarian matching makes each query's meaning drift between steps (docs/learning_bench.md: recall swings
11-46 % between epochs). This head instead predicts, per cell of the (B, C, h, w) BEV feature (rows x, columns y,
both over [-R, R)), a centre heatmap and the box and velocity of a vehicle centred there (Zhou et al. 2019,
"Objects as Points"; Yin et al. 2021, CenterPoint): no matching, a fixed meaning per cell. Its decoded boxes have
the agent head's layout under ``dense_*`` keys; :func:`pie_agent.agent_clearance.agent_clearance` (the re-ranker's
clearance columns) reads them when present. PIE's own agent head and the AMI stay as they are.

Regression channels per cell: centre offset (2, in cells, from the cell centre), log length, log width, sin and
cos of the heading, velocity (2, in units of :data:`VELOCITY_SCALE` m/s).
"""
from __future__ import annotations

import math
from typing import Dict, Mapping

import torch
import torch.nn.functional as F
from torch import nn

Tensor = torch.Tensor
REGRESSION_CHANNELS = 8
VELOCITY_SCALE = 5.0  # m/s per regression unit: the velocity L1 weighs like a 5 m/s-sized box term
HEATMAP_PRIOR = 0.01  # initial P(centre) per cell (the focal-loss prior of Lin et al. 2017)


class DenseAgentHead(nn.Module):
    """(B, C, h, w) BEV feature -> ``dense_heatmap`` (B, 1, h, w) logits, ``dense_regression`` (B, 8, h, w), and the
    decoded ``dense_agent_states`` (B, K, 5), ``dense_agent_labels`` (B, K) logits, ``dense_agent_velocities``
    (B, K, 2) of the K strongest local maxima (:func:`decode`)."""

    def __init__(self, in_channels: int, bev_radius: float, max_agents: int, hidden_channels: int = 0,
                 convs: int = 1, suppression_radius_m: float = 0.0) -> None:
        """``hidden_channels`` (0: ``in_channels``) and ``convs`` set the shared 3x3 conv + ReLU trunk before the two
        1x1 outputs; the defaults are the first version's head (its checkpoints load unchanged).
        ``suppression_radius_m``: how :func:`decode` picks the peaks (0: 3x3 max-pool); it adds no weights."""
        super().__init__()
        if convs < 1:
            raise ValueError(f"DenseAgentHead: convs must be >= 1, got {convs}")
        hidden = hidden_channels or in_channels
        layers = []
        for i in range(convs):
            layers += [nn.Conv2d(in_channels if i == 0 else hidden, hidden, 3, padding=1), nn.ReLU(inplace=True)]
        self.shared = nn.Sequential(*layers)
        self.heatmap = nn.Conv2d(hidden, 1, 1)
        self.regression = nn.Conv2d(hidden, REGRESSION_CHANNELS, 1)
        nn.init.constant_(self.heatmap.bias, math.log(HEATMAP_PRIOR / (1 - HEATMAP_PRIOR)))
        self.bev_radius, self.max_agents, self.suppression_radius_m = bev_radius, max_agents, suppression_radius_m

    def forward(self, bev_feature: Tensor) -> Dict[str, Tensor]:
        x = self.shared(bev_feature.float())
        out = {"dense_heatmap": self.heatmap(x), "dense_regression": self.regression(x)}
        out.update(decode(out["dense_heatmap"], out["dense_regression"], self.bev_radius, self.max_agents,
                          self.suppression_radius_m))
        return out


def cell_size(grid: int, bev_radius: float) -> float:
    return 2.0 * bev_radius / grid


def decode(heatmap: Tensor, regression: Tensor, bev_radius: float, max_agents: int,
           suppression_radius_m: float = 0.0) -> Dict[str, Tensor]:
    """Local maxima of the (B, 1, h, w) heatmap logits (3x3 max-pool), the ``max_agents`` strongest per sample ->
    boxes [x, y, heading, length, width] in the ego frame, logits (cells that are no maximum: -30) and velocities.

    ``suppression_radius_m`` > 0 replaces the max-pool by a greedy suppression on the *decoded* centres (CenterPoint's
    circle NMS): a cell is dropped when a stronger one's centre lies within the radius. At 2 m cells the max-pool
    merges vehicles side by side in adjacent lanes (~3.5 m apart); the centres keep them apart."""
    b, _, h, w = heatmap.shape
    logits = heatmap[:, 0]
    k = min(max_agents, h * w)
    if suppression_radius_m > 0:
        return _decode_by_centre_distance(logits.flatten(1), regression, bev_radius, k, suppression_radius_m)
    peak = logits == F.max_pool2d(logits[:, None], 3, stride=1, padding=1)[:, 0]
    scores = logits.masked_fill(~peak, -30.0).flatten(1)  # (B, h*w)
    top, index = scores.topk(k, dim=1)
    return _boxes(top, index, regression, bev_radius)


def _decode_by_centre_distance(logits: Tensor, regression: Tensor, bev_radius: float, k: int,
                               radius: float) -> Dict[str, Tensor]:
    """Greedy suppression over the 4k strongest cells of (B, h*w) logits by decoded-centre distance -> the k kept."""
    candidates = min(logits.shape[1], 4 * k)
    top, index = logits.topk(candidates, dim=1)
    boxes = _boxes(top, index, regression, bev_radius)
    distance = torch.cdist(boxes["dense_agent_states"][..., :2], boxes["dense_agent_states"][..., :2])
    suppressed = torch.zeros_like(top, dtype=torch.bool)
    later = torch.arange(candidates, device=top.device)[None, :]
    for j in range(candidates):  # in score order: a kept cell suppresses the weaker ones near its centre
        suppressed |= (~suppressed[:, j])[:, None] & (distance[:, j] < radius) & (later > j)
    kept, order = top.masked_fill(suppressed, -30.0).topk(k, dim=1)
    return {"dense_agent_states": boxes["dense_agent_states"].gather(1, order[..., None].expand(-1, -1, 5)),
            "dense_agent_labels": kept,
            "dense_agent_velocities": boxes["dense_agent_velocities"].gather(1, order[..., None].expand(-1, -1, 2))}


def _boxes(top: Tensor, index: Tensor, regression: Tensor, bev_radius: float) -> Dict[str, Tensor]:
    """(B, k) logits at (B, k) flat cell indices of the (B, 8, h, w) regression -> the decoded box dict."""
    h, w = regression.shape[2:]
    reg = regression.flatten(2).gather(2, index[:, None].expand(-1, REGRESSION_CHANNELS, -1)).transpose(1, 2)
    rows, cols = (index // w).float(), (index % w).float()
    cell = cell_size(h, bev_radius)
    x = -bev_radius + (rows + 0.5 + reg[..., 0]) * cell
    y = -bev_radius + (cols + 0.5 + reg[..., 1]) * cell
    size = reg[..., 2:4].clamp(-3.0, 3.0).exp()
    heading = torch.atan2(reg[..., 4], reg[..., 5])
    states = torch.stack([x, y, heading, size[..., 0], size[..., 1]], dim=-1)
    return {"dense_agent_states": states, "dense_agent_labels": top,
            "dense_agent_velocities": reg[..., 6:8] * VELOCITY_SCALE}


def dense_targets(states: Tensor, valid: Tensor, velocities: Tensor, grid: int, bev_radius: float) -> Dict[str, Tensor]:
    """Agent targets (B, N, 5) [x, y, heading, length, width], (B, N) bool, (B, N, 2) m/s -> ``heatmap`` (B, h, w):
    max over the agents of a Gaussian around each centre's cell (1 there; sigma = a quarter of the box's mean side
    in cells, at least half a cell), ``centre_cell`` (B, N) flat cell index, ``inside`` (B, N) bool (valid and in the
    grid), ``regression`` (B, N, 8) what the centre cell should predict."""
    cell = cell_size(grid, bev_radius)
    fx = (states[..., 0] + bev_radius) / cell  # continuous cell coordinates
    fy = (states[..., 1] + bev_radius) / cell
    row, col = fx.floor(), fy.floor()
    inside = valid & (row >= 0) & (row < grid) & (col >= 0) & (col < grid)
    row, col = row.clamp(0, grid - 1), col.clamp(0, grid - 1)
    sigma = (0.125 * (states[..., 3] + states[..., 4]) / cell).clamp(min=0.5)  # (B, N)
    axis = torch.arange(grid, dtype=states.dtype, device=states.device)
    dr = (axis[None, None, :, None] - row[..., None, None]) ** 2  # (B, N, h, 1)
    dc = (axis[None, None, None, :] - col[..., None, None]) ** 2  # (B, N, 1, w)
    gauss = torch.exp(-(dr + dc) / (2 * sigma[..., None, None] ** 2)) * inside[..., None, None]
    heatmap = gauss.amax(dim=1) if states.shape[1] else states.new_zeros(states.shape[0], grid, grid)
    regression = torch.stack([fx - row - 0.5, fy - col - 0.5, states[..., 3].clamp(min=0.1).log(),
                              states[..., 4].clamp(min=0.1).log(), states[..., 2].sin(), states[..., 2].cos(),
                              velocities[..., 0] / VELOCITY_SCALE, velocities[..., 1] / VELOCITY_SCALE], dim=-1)
    return {"heatmap": heatmap, "centre_cell": (row * grid + col).long(), "inside": inside, "regression": regression}


def centre_focal_loss(logits: Tensor, target: Tensor, alpha: float = 2.0, beta: float = 4.0) -> Tensor:
    """CenterNet's penalty-reduced focal loss: (B, h, w) logits and Gaussian targets, summed, over the number of
    centres (target == 1; at least 1)."""
    logits, target = logits.float(), target.float()
    prob = logits.sigmoid().clamp(1e-4, 1 - 1e-4)
    centre = target >= 1.0 - 1e-6
    positive = -((1 - prob) ** alpha) * prob.log() * centre
    negative = -((1 - target) ** beta) * prob ** alpha * (1 - prob).log() * ~centre
    return (positive.sum() + negative.sum()) / centre.sum().clamp(min=1)


def dense_agent_loss(pred: Mapping[str, Tensor], targets: Mapping[str, Tensor], bev_radius: float) -> Tensor:
    """Centre focal loss plus the L1 of the 8 regression channels at the target centres (mean over the agents in the
    grid); targets as :func:`pie_agent.loss.pie_loss` takes them (``agent_velocities`` zero when absent)."""
    heatmap, regression = pred["dense_heatmap"].float(), pred["dense_regression"].float()
    states = targets["agent_states"].float().to(heatmap.device)
    valid = targets["agent_labels"].bool().to(heatmap.device)
    velocities = targets.get("agent_velocities")
    velocities = torch.zeros_like(states[..., :2]) if velocities is None else velocities.float().to(heatmap.device)
    target = dense_targets(states, valid, velocities, heatmap.shape[-1], bev_radius)
    focal = centre_focal_loss(heatmap[:, 0], target["heatmap"])
    index = target["centre_cell"][:, None].expand(-1, REGRESSION_CHANNELS, -1)
    at_centres = regression.flatten(2).gather(2, index).transpose(1, 2)  # (B, N, 8)
    inside = target["inside"].float()
    l1 = ((at_centres - target["regression"]).abs().sum(dim=-1) * inside).sum() / inside.sum().clamp(min=1)
    return focal + l1


__all__ = ["DenseAgentHead", "decode", "dense_targets", "centre_focal_loss", "dense_agent_loss", "VELOCITY_SCALE"]
