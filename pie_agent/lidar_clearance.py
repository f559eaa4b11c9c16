"""How close each candidate pose comes to what the LiDAR sees now - an input of the candidate re-ranker
(:mod:`pie_agent.candidate_scorer`), not in the paper.

PIE's agent head finds only part of the vehicles, so a clearance computed from its boxes misses obstacles. The
LiDAR histogram the network reads (``lidar_feature``, :func:`pie_agent.features.lidar_bev_histogram`: returns
above the 0.2 m ground split) shows every object that is there *now*; the distance from a candidate's footprint to
the nearest such return is exact for what stands still and a prior for what moves (the re-ranker also gets the
time of each pose, and learns how far to trust it). Unlike the network's outputs it needs no training.
"""
from __future__ import annotations

from typing import Optional

import torch
import torch.nn.functional as F

from pie_agent.model.drivable_check import EGO_LENGTH, EGO_REAR_AXLE_TO_CENTER, EGO_WIDTH, capped_distance

CLEARANCE_CAP = 10.0  # metres: farther than this counts as free (and outside the LiDAR frame)
# a 5 x 3 grid over the footprint (1.3 m x 1.15 m apart): every point of it is within 0.86 m of a grid point, so a
# return under the car reads as nearly 0 - the centre and the corners alone would leave 1.3 m gaps unseen
LIDAR_BLOCKED = 1.0  # metres from the footprint grid to a LiDAR return: a blocked pose (grid spacing ~1.2 m)
GRID_LONGITUDINAL = (-0.5, -0.25, 0.0, 0.25, 0.5)
GRID_LATERAL = (-0.5, 0.0, 0.5)


def footprint_grid(poses: torch.Tensor) -> torch.Tensor:
    """Rear-axle poses (..., 3) -> (..., 15, 2) points of the ego box (nuPlan's Pacifica) on the 5 x 3 grid."""
    lon = torch.tensor(GRID_LONGITUDINAL, dtype=poses.dtype, device=poses.device) * EGO_LENGTH + \
        EGO_REAR_AXLE_TO_CENTER
    lat = torch.tensor(GRID_LATERAL, dtype=poses.dtype, device=poses.device) * EGO_WIDTH
    lon, lat = lon[:, None].expand(-1, len(GRID_LATERAL)).reshape(-1), lat.repeat(len(GRID_LONGITUDINAL))
    cos, sin = poses[..., 2:3].cos(), poses[..., 2:3].sin()
    return torch.stack([poses[..., 0:1] + cos * lon - sin * lat, poses[..., 1:2] + sin * lon + cos * lat], dim=-1)


def return_distance(lidar: torch.Tensor, bev_radius: float, cap: float = CLEARANCE_CAP) -> torch.Tensor:
    """(B, 1, R, R) LiDAR histogram (rows = x, columns = y, both over [-bev_radius, bev_radius]) -> (B, R, R)
    metres from each cell to the nearest cell holding a return, at most ``cap`` (``cap`` everywhere without one)."""
    if lidar.dim() != 4 or lidar.shape[1] != 1 or lidar.shape[2] != lidar.shape[3]:
        raise ValueError(f"return_distance: lidar of shape {tuple(lidar.shape)}, expected (B, 1, R, R)")
    occupied = (lidar[:, 0] > 0).cpu().numpy()
    cell = 2.0 * bev_radius / occupied.shape[-1]
    return torch.from_numpy(capped_distance(occupied, (cell, cell), cap)).to(lidar.device)


def lidar_clearance(lidar: torch.Tensor, poses: torch.Tensor, bev_radius: float,
                    cap: float = CLEARANCE_CAP, distance: Optional[torch.Tensor] = None) -> torch.Tensor:
    """(B, 1, R, R) LiDAR histogram and (B, K, P, 3) rear-axle poses (ego frame) -> (B, K, P) metres from the
    ego footprint (:func:`footprint_grid`) at each pose to the nearest current return, the distance map sampled
    bilinearly between cell centres; near 0 = a return under the car, ``cap`` for points outside the frame.
    ``distance``: :func:`return_distance` of the same inputs when the caller has it (it is most of the cost)."""
    b, k, p = poses.shape[:3]
    distance = return_distance(lidar, bev_radius, cap) if distance is None else distance
    points = footprint_grid(poses.float()).reshape(b, -1, 2)
    # grid_sample's grid is (column, row) in [-1, 1]: column <- y, row <- x, both centred on the ego
    grid = torch.stack([points[..., 1] / bev_radius, points[..., 0] / bev_radius], dim=-1)
    sampled = F.grid_sample(distance[:, None], grid[:, None].to(distance.dtype), mode="bilinear",
                            padding_mode="border", align_corners=False)[:, 0, 0]
    sampled = torch.where((grid.abs() < 1.0).all(dim=-1), sampled, torch.full_like(sampled, cap))
    return sampled.reshape(b, k, p, -1).amin(dim=-1)


__all__ = ["CLEARANCE_CAP", "footprint_grid", "return_distance", "lidar_clearance"]
