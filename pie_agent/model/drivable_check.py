"""Candidate check on the predicted drivable area - not in the paper, off by default (``PIEConfig.drivable_check``).

The diffusion head proposes K candidates and picks the highest-scoring one. This check asks PIE's own BEV semantic
head (road, centre line and vehicle pixels count as drivable: vehicles are painted over the road in the target)
whether each candidate's ego footprint stays on the drivable area, and picks the highest-scoring candidate among
those with the fewest footprint points off it. It uses no privileged input: only what the network predicts from
the sensors. Points outside the BEV frame (behind the ego, beyond ``bev_radius``) are not judged.
"""
from __future__ import annotations

from typing import Optional, Sequence, Tuple

import numpy as np
import torch
import torch.nn.functional as F
from scipy.ndimage import distance_transform_edt

from pie_agent.bev_semantic import CENTERLINE, ROAD, VEHICLE

DRIVABLE_CLASSES = (ROAD, CENTERLINE, VEHICLE)
# nuPlan's Pacifica (navsim_ext.pdm.vehicle.PACIFICA): the footprint the scorer's DAC tests
EGO_LENGTH, EGO_WIDTH, EGO_REAR_AXLE_TO_CENTER = 5.176, 2.297, 1.461
EDGE_CAP = 5.0  # metres: margins to the predicted road edge beyond this are all "far"


def footprint_points(poses: torch.Tensor, length: float = EGO_LENGTH, width: float = EGO_WIDTH,
                     rear_axle_to_center: float = EGO_REAR_AXLE_TO_CENTER) -> torch.Tensor:
    """Rear-axle poses (..., 3) [x, y, heading] -> (..., 5, 2) box centre and four corners in the same frame."""
    heading = poses[..., 2:3]
    cos, sin = heading.cos(), heading.sin()
    offsets = poses.new_tensor([[0.0, 0.0], [0.5, 0.5], [0.5, -0.5], [-0.5, 0.5], [-0.5, -0.5]]) \
        * poses.new_tensor([length, width])
    lon = offsets[:, 0] + rear_axle_to_center  # (5,)
    lat = offsets[:, 1]
    x = poses[..., 0:1] + cos * lon - sin * lat
    y = poses[..., 1:2] + sin * lon + cos * lat
    return torch.stack([x, y], dim=-1)


def drivable_probability(bev_logits: torch.Tensor, classes: Sequence[int] = DRIVABLE_CLASSES) -> torch.Tensor:
    """(B, C, H, W) BEV semantic logits -> (B, H, W) summed softmax probability of ``classes``."""
    return bev_logits.float().softmax(dim=1)[:, list(classes)].sum(dim=1)


def sample_bev(values: torch.Tensor, points: torch.Tensor, bev_radius: float) -> Tuple[torch.Tensor, torch.Tensor]:
    """(B, H, W) map in the BEV frame of pie_agent.bev_semantic (rows = x in [0, bev_radius), columns = y in
    (-bev_radius, bev_radius), left = larger column) at (B, M, 2) ego-frame points -> (values (B, M) of the pixel
    each point falls in, inside (B, M) bool; 0 outside the frame)."""
    # grid_sample's grid is (column, row) in [-1, 1]: column <- y, row <- x.
    grid = torch.stack([points[..., 1] / bev_radius, 2.0 * points[..., 0] / bev_radius - 1.0], dim=-1)
    inside = (grid.abs() < 1.0).all(dim=-1)
    sampled = F.grid_sample(values[:, None].float(), grid[:, None].float(), mode="nearest",
                            align_corners=False)[:, 0, 0]
    return sampled, inside


def off_drivable_counts(candidates: torch.Tensor, bev_logits: torch.Tensor, bev_radius: float,
                        threshold: float = 0.5) -> torch.Tensor:
    """(B, K, P, 3) candidate poses (ego frame) + (B, C, H, W) logits -> (B, K) footprint points with a drivable
    probability below ``threshold``, counted over the points inside the BEV frame (:func:`sample_bev`)."""
    b, k, p = candidates.shape[:3]
    points = footprint_points(candidates.float()).reshape(b, k * p * 5, 2)
    probability, inside = sample_bev(drivable_probability(bev_logits), points, bev_radius)
    return ((probability < threshold) & inside).reshape(b, k, p * 5).sum(dim=-1)


def capped_distance(targets: np.ndarray, spacing: Tuple[float, float], cap: float) -> np.ndarray:
    """(B, H, W) bool -> (B, H, W) float32 metres from each pixel to the nearest True one (pixel ``spacing`` in
    metres per row / column), at most ``cap``; ``cap`` everywhere in a frame without one."""
    distance = np.full(targets.shape, cap, dtype=np.float32)
    for i, grid in enumerate(targets):
        if grid.any():  # the transform measures to the nearest zero of its input: the targets are its zeros
            distance[i] = np.minimum(distance_transform_edt(~grid, sampling=spacing), cap)
    return distance


def edge_distance(bev_logits: torch.Tensor, bev_radius: float, threshold: float = 0.5,
                  cap: float = EDGE_CAP) -> torch.Tensor:
    """(B, C, H, W) logits -> (B, H, W) metres from each pixel to the nearest one whose drivable probability is
    below ``threshold`` (0 on such a pixel), at most ``cap``."""
    off = (drivable_probability(bev_logits) < threshold).cpu().numpy()  # (B, H, W)
    height, width = off.shape[1:]
    spacing = (bev_radius / height, 2.0 * bev_radius / width)  # rows cover x in [0, r), columns y in (-r, r)
    return torch.from_numpy(capped_distance(off, spacing, cap)).to(bev_logits.device)


def drivable_margin(bev_logits: torch.Tensor, points: torch.Tensor, bev_radius: float, threshold: float = 0.5,
                    cap: float = EDGE_CAP, distance: Optional[torch.Tensor] = None) -> torch.Tensor:
    """(B, C, H, W) logits and (B, M, 2) ego-frame points -> (B, M) metres from each point to the nearest pixel
    whose drivable probability is below ``threshold`` (0 on such a pixel), at most ``cap``; ``cap`` outside the
    BEV frame (not judged). A margin, where the off-drivable count is only a yes / no. ``distance``: the caller's
    :func:`edge_distance` of the same logits, threshold and cap (it is most of the cost)."""
    if distance is None:
        distance = edge_distance(bev_logits, bev_radius, threshold, cap)
    margin, inside = sample_bev(distance.to(points.device), points, bev_radius)
    return torch.where(inside, margin, torch.full_like(margin, cap))


def select_on_drivable(scores: torch.Tensor, off_counts: torch.Tensor) -> torch.Tensor:
    """(B, K) scores and off-drivable counts -> (B,) index of the best-scoring candidate among the fewest-off ones."""
    fewest = off_counts == off_counts.min(dim=-1, keepdim=True).values
    return scores.float().masked_fill(~fewest, float("-inf")).argmax(dim=-1)


__all__ = ["DRIVABLE_CLASSES", "footprint_points", "drivable_probability", "sample_bev", "off_drivable_counts",
           "capped_distance", "drivable_margin", "select_on_drivable"]
