"""The candidates as the scorer will drive them: re-ranker features on the tracked path - not in the paper.

The PDM scorer never judges a candidate's poses. It tracks them with an LQR controller on a kinematic bicycle that
starts from the current ego state, and judges the driven path at 10 Hz: drivable area on the box corners of every
state, collisions, progress. A candidate whose first poses disagree with the current speed or yaw rate is driven
wide of them (on the scored candidates of the learning bench the poses' footprints and the driven ones disagree
about leaving the map's drivable area for 18 % of the candidates). The start state is the agent's own status, so a
planner can run the same simulation (:func:`navsim_ext.pdm.ego_comfort.simulate_candidates`) and read its own
perception along the path the scorer will see. The columns of :data:`TRACKED_FEATURE_NAMES`, each roughly in
[-3, 3]; shapes in each docstring.
"""
from __future__ import annotations

from typing import Mapping, Optional

import numpy as np
import torch

from navsim_ext.pdm.context import DT as STEP_S  # the simulation's step, 0.1 s
from navsim_ext.pdm.ego_comfort import simulate_candidates
from pie_agent.agent_clearance import agent_clearance
from pie_agent.lidar_clearance import CLEARANCE_CAP, LIDAR_BLOCKED, footprint_grid, lidar_clearance
from pie_agent.model.drivable_check import EDGE_CAP, drivable_margin, drivable_probability, footprint_points, \
    sample_bev

TRACKED_FEATURE_NAMES = ("tracked_error_max", "tracked_error_final", "tracked_heading_error_max",
                         "tracked_off_drivable", "tracked_off_steps", "tracked_edge_min_margin",
                         "tracked_min_clearance", "tracked_overlap_steps", "tracked_lidar_min_clearance",
                         "tracked_lidar_blocked_steps", "tracked_progress", "tracked_progress_vs_best",
                         "tracked_final_lateral", "tracked_final_speed")


def simulate_batch(candidates: torch.Tensor, ego_history: torch.Tensor, interval: float = 0.5) -> np.ndarray:
    """(B, K, P, 3) candidates in the current rear-axle frame and (B, H, 7) ego histories
    (:data:`pie_agent.candidate_comfort.EGO_HISTORY_KEY`) -> (B, K, T + 1, 11) float64 simulated states, 0.1 s
    apart, the first the current one (one CPU simulation of the K candidates per sample, ~5 ms for 20)."""
    if candidates.ndim != 4 or ego_history.ndim != 3 or len(candidates) != len(ego_history):
        raise ValueError(f"simulate_batch: candidates {tuple(candidates.shape)} must be (B, K, P, 3) and "
                         f"ego_history {tuple(ego_history.shape)} (B, H, 7)")
    poses = candidates.detach().double().cpu().numpy()
    history = ego_history.detach().double().cpu().numpy()
    return np.stack([simulate_candidates(p, h, interval) for p, h in zip(poses, history)])


def tracked_features(simulated: np.ndarray, candidates: torch.Tensor, pred: Mapping[str, torch.Tensor],
                     lidar: torch.Tensor, bev_radius: float, threshold: float = 0.5,
                     agent_threshold: float = 0.5, interval: float = 0.5,
                     lidar_distance: Optional[torch.Tensor] = None,
                     edge_distance: Optional[torch.Tensor] = None) -> torch.Tensor:
    """(B, K, T + 1, 11) states of :func:`simulate_batch` and the (B, K, P, 3) candidates they track -> (B, K, 14)
    float32 :data:`TRACKED_FEATURE_NAMES`: how far the path strays from the poses (metres / 5, heading in rad), its
    footprint (centre and corners, every state after the first) on PIE's predicted drivable area (share of points
    off it, share of states with one off, margin to the predicted edge), clearance to the predicted agents and to
    the current LiDAR returns along it, its length (absolute / 40 m and against the longest of the sample), final
    lateral offset (/ 10 m) and speed (/ 10 m/s). ``pred`` and ``lidar`` as in
    :func:`pie_agent.candidate_scorer.candidate_features`, which passes the distance maps it computed already
    (:func:`pie_agent.lidar_clearance.return_distance`, :func:`pie_agent.model.drivable_check.edge_distance`)."""
    b, k, p = candidates.shape[:3]
    device = candidates.device
    path = torch.as_tensor(simulated[:, :, 1:, :3], dtype=torch.float32, device=device)  # (B, K, T, 3)
    steps = path.shape[2]
    every = int(round(interval / STEP_S))
    at_poses = path[:, :, every - 1::every][:, :, :p]  # the states at the candidates' pose times
    if at_poses.shape[2] != p:
        raise ValueError(f"tracked_features: {steps} simulated steps do not cover {p} poses {interval} s apart")
    cand = candidates.float()
    error = (at_poses[..., :2] - cand[..., :2]).norm(dim=-1)  # (B, K, P)
    heading_error = torch.atan2(torch.sin(at_poses[..., 2] - cand[..., 2]), torch.cos(at_poses[..., 2] - cand[..., 2]))
    corners = footprint_points(path).reshape(b, k * steps * 5, 2)
    drivable, inside = sample_bev(drivable_probability(pred["bev_semantic_map"]), corners, bev_radius)
    off = ((drivable < threshold) & inside).reshape(b, k, steps, 5)
    edge = drivable_margin(pred["bev_semantic_map"], footprint_grid(path).reshape(b, -1, 2), bev_radius, threshold,
                           EDGE_CAP, edge_distance).reshape(b, k, -1)
    clearance = agent_clearance(path, pred, agent_threshold, STEP_S)  # (B, K, T)
    to_returns = lidar_clearance(lidar, path, bev_radius, distance=lidar_distance)  # (B, K, T)
    full = torch.as_tensor(simulated[:, :, :, :2], dtype=torch.float32, device=device)
    length = (full[:, :, 1:] - full[:, :, :-1]).norm(dim=-1).sum(dim=-1)  # (B, K)
    speed = torch.as_tensor(np.hypot(simulated[:, :, -1, 3], simulated[:, :, -1, 4]), dtype=torch.float32,
                            device=device)
    columns = [error.amax(dim=-1) / 5.0, error[..., -1] / 5.0, heading_error.abs().amax(dim=-1),
               off.float().mean(dim=(-1, -2)), off.any(dim=-1).float().mean(dim=-1), edge.amin(dim=-1) / EDGE_CAP,
               clearance.amin(dim=-1).clamp(-5.0, 20.0) / 10.0, (clearance < 0).float().mean(dim=-1),
               to_returns.amin(dim=-1) / CLEARANCE_CAP, (to_returns < LIDAR_BLOCKED).float().mean(dim=-1),
               length / 40.0, length / length.max(dim=-1, keepdim=True).values.clamp(min=1.0),
               path[:, :, -1, 1] / 10.0, speed / 10.0]
    return torch.stack(columns, dim=-1).float()
