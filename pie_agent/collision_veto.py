"""Collision veto: pick among the candidates that do not hit PIE's own boxes - not in the paper.

EPDMS multiplies by NC, so one at-fault collision zeroes a scene, while the learned re-ranker reads PIE's boxes only
through soft clearance columns it learns to trust (:mod:`pie_agent.agent_clearance`). This module makes the hard
check a planner can make with its own perception, and nothing else:

- every candidate is driven as the scorer will drive it (LQR + kinematic bicycle from the current ego status,
  :func:`navsim_ext.pdm.ego_comfort.simulate_candidates`), 0-4 s at 10 Hz;
- PIE's confident boxes (dense vehicle head, ``sigmoid(logit) >= threshold``) move under two hypotheses: straight
  on at their velocity, and the same with the *leads* - the vehicles ahead along the head's own pick - braking at
  ``lead_brake`` m/s^2 to a stop (a braking lead is where a mean-velocity forecast is least safe, session 28);
- NAVSIM's at-fault rules judge each contact (:func:`navsim_ext.pdm.metrics.no_at_fault_collisions.
  no_at_fault_collisions`: an ego that stands still or is hit from behind is not at fault). Without the map the
  lateral rule's "ego in several lanes or off the road" is unknown: ``lateral_at_fault`` says which way to err.

A candidate that collides in either hypothesis is vetoed: :func:`veto_scores` ranks every vetoed candidate below
every other and keeps the order within each group; a scene where all collide keeps its scores. Shapes in each
docstring; ego-frame quantities are in the current rear-axle frame.
"""
from __future__ import annotations

from typing import Optional

import numpy as np
import torch

from navsim_ext.maps.geometry import arc_length, box_corners, project
from navsim_ext.pdm.context import DT, NUM_POSES
from navsim_ext.pdm.ego_comfort import simulate_candidates
from navsim_ext.pdm.geometry import corner_bounds, ego_corners, polygons_from_corners
from navsim_ext.pdm.metrics.ego_areas import MULTIPLE_LANES
from navsim_ext.pdm.metrics.no_at_fault_collisions import STOPPED_SPEED, no_at_fault_collisions

LEAD_BRAKE = 3.0  # m/s^2: a firm stop, not an emergency one (bench/reranker_ceilings.py's BRAKE)
LEAD_MAX_LATERAL = 2.0  # m from the own path's line: a box this close and aligned is a lead
LEAD_MAX_HEADING = np.pi / 4
OWN_PATH_REACH = 60.0  # m the own path is extended straight on, so a lead beyond its 4 s still counts
TIMES = np.arange(NUM_POSES + 1) * DT  # (41,) s: the scorer's states, the first the current one


def travelled(speed: np.ndarray, times: np.ndarray, deceleration: float) -> np.ndarray:
    """(K,) speeds, (T,) times -> (T, K) distance covered when slowing at ``deceleration`` m/s^2 to a stop
    (0: constant speed)."""
    if deceleration <= 0.0:
        return times[:, None] * speed[None]
    moving = np.minimum(times[:, None], speed[None] / deceleration)  # (T, K) time until the stop
    return speed[None] * moving - 0.5 * deceleration * moving ** 2


def own_path_leads(states: np.ndarray, path: np.ndarray, max_lateral: float = LEAD_MAX_LATERAL,
                   max_heading: float = LEAD_MAX_HEADING) -> np.ndarray:
    """(N, 5) boxes x, y, heading, length, width and the (P, 3) poses of one candidate -> (N,) bool: the boxes
    ahead of the ego along that path (extended :data:`OWN_PATH_REACH` m straight on along its last heading): centre
    within ``max_lateral`` m of the line, past the ego's own projection, heading within ``max_heading`` of it."""
    states, path = np.asarray(states, dtype=np.float64).reshape(-1, 5), np.asarray(path, dtype=np.float64)
    line = np.vstack([np.zeros((1, 3)), path])
    if np.linalg.norm(np.diff(line[:, :2], axis=0), axis=1).sum() < 1.0:  # barely moving: straight on from here
        line = line[:1]
    end = line[-1]
    line = np.vstack([line, end + [OWN_PATH_REACH * np.cos(end[2]), OWN_PATH_REACH * np.sin(end[2]), 0.0]])
    line = line[np.concatenate([[True], np.linalg.norm(np.diff(line[:, :2], axis=0), axis=1) > 1e-3])]
    if not len(states):
        return np.zeros(0, dtype=bool)
    s_line = arc_length(line[:, :2])
    s_ego, _ = project(line[:, :2], np.zeros((1, 2)), s_line)
    s, lateral = project(line[:, :2], states[:, :2], s_line)
    error = states[:, 2] - np.interp(s, s_line, np.unwrap(line[:, 2]))
    aligned = np.abs((error + np.pi) % (2 * np.pi) - np.pi) < max_heading
    return (np.abs(lateral) < max_lateral) & (s > s_ego[0]) & aligned


def forecast_corners(states: np.ndarray, velocities: np.ndarray, braking: Optional[np.ndarray] = None,
                     deceleration: float = LEAD_BRAKE, times: np.ndarray = TIMES) -> np.ndarray:
    """(N, 5) boxes and (N, 2) velocities (m/s) -> (T, N, 4, 2) FL, RL, RR, FR corners at ``times``: each box
    straight on along its velocity, its heading kept; the ``braking`` (N,) ones slow at ``deceleration`` to a stop."""
    states = np.asarray(states, dtype=np.float64).reshape(-1, 5)
    velocities = np.asarray(velocities, dtype=np.float64).reshape(-1, 2)
    speed = np.linalg.norm(velocities, axis=-1)
    distance = travelled(speed, times, 0.0)
    if braking is not None:
        distance = np.where(np.asarray(braking, dtype=bool)[None], travelled(speed, times, deceleration), distance)
    direction = np.divide(velocities, speed[:, None], out=np.zeros_like(velocities), where=speed[:, None] > 0)
    corners = box_corners(*states.T)  # (N, 4, 2)
    return corners[None] + (distance[..., None] * direction[None])[:, :, None, :]


def at_fault_contact_times(simulated: np.ndarray, corners: np.ndarray, speeds: np.ndarray,
                           lateral_at_fault: bool = True) -> np.ndarray:
    """(K, T, 11) simulated ego states, (T, N, 4, 2) object corners and (N,) their speeds -> (K,) seconds from now
    of each candidate's first at-fault collision by NAVSIM's rules (inf: none; objects slower than 0.05 m/s are
    stopped tracks: any contact with a moving ego is its fault). ``lateral_at_fault``: count side contacts, which
    NAVSIM blames on the ego only in several lanes or off the road - unknown without the map, so True errs towards
    caution."""
    k, t = simulated.shape[:2]
    if corners.shape[1] == 0:
        return np.full(k, np.inf)
    ego = ego_corners(simulated)  # (K, T, 5, 2)
    areas = np.zeros((k, t, 3), dtype=bool)
    areas[..., MULTIPLE_LANES] = lateral_at_fault
    n = corners.shape[1]
    _, first = no_at_fault_collisions(simulated, ego, polygons_from_corners(ego), corner_bounds(ego[..., :4, :]),
                                      areas, polygons_from_corners(corners[:t]), corner_bounds(corners[:t]),
                                      np.asarray(speeds) <= STOPPED_SPEED, np.ones(n, dtype=bool))
    # every box is a vehicle here, so any at-fault contact zeroes NC: a finite time is exactly the scorer's verdict
    return first * DT  # step index -> seconds


def contact_times(candidates: np.ndarray, history: np.ndarray, states: np.ndarray, velocities: np.ndarray,
                  lead_path: Optional[np.ndarray] = None, brakes=(0.0, LEAD_BRAKE), lateral_at_fault: bool = True,
                  interval: float = 0.5, simulated: Optional[np.ndarray] = None) -> np.ndarray:
    """(K, P, 3) candidates, the (H, 7) ego history (:data:`navsim_ext.pdm.ego_comfort.HISTORY_COLUMNS`), PIE's
    (N, 5) confident boxes and (N, 2) velocities -> (len(brakes), K) seconds of each candidate's first at-fault
    contact (inf: none) under each hypothesis: ``0`` every box straight on at its velocity; ``b > 0`` the sooner of
    that and the contact when the leads along ``lead_path`` (P, 3; default: the first candidate) brake at ``b``
    m/s^2 to a stop (no lead: the constant-velocity times), so a finite time is the veto's verdict for that brake.
    Boxes that overlap the ego now are dropped, as the scorer drops such tracks. ``simulated``: the caller's
    (K, 41, 11) :func:`simulate_candidates` of the same inputs."""
    candidates = np.asarray(candidates, dtype=np.float64)
    states = np.asarray(states, dtype=np.float64).reshape(-1, 5)
    velocities = np.asarray(velocities, dtype=np.float64).reshape(-1, 2)
    brakes = np.asarray(brakes, dtype=np.float64).reshape(-1)
    if len(states) != len(velocities) or candidates.ndim != 3:
        raise ValueError(f"contact_times: candidates {candidates.shape} must be (K, P, 3), boxes "
                         f"{states.shape} and velocities {velocities.shape} the same N")
    if not (np.isfinite(brakes).all() and (brakes >= 0.0).all()):
        raise ValueError(f"contact_times: every brake must be a finite deceleration >= 0, got {brakes.tolist()}")
    simulated = simulate_candidates(candidates, history, interval) if simulated is None else simulated
    out = np.full((len(brakes), len(candidates)), np.inf)
    if len(states):
        import shapely

        now = shapely.intersects(polygons_from_corners(box_corners(*states.T)),
                                 polygons_from_corners(ego_corners(simulated[0, 0])))
        states, velocities = states[~now], velocities[~now]
    if not len(states):
        return out
    speeds = np.linalg.norm(velocities, axis=-1)
    straight = at_fault_contact_times(simulated, forecast_corners(states, velocities), speeds, lateral_at_fault)
    leads = own_path_leads(states, candidates[0] if lead_path is None else lead_path) if (brakes > 0).any() else None
    for row, brake in enumerate(brakes):
        if brake == 0.0 or not leads.any():
            out[row] = straight
        else:  # a braking lead can only make a contact earlier: the sooner of the two
            braking = forecast_corners(states, velocities, leads, brake)
            out[row] = np.minimum(straight, at_fault_contact_times(simulated, braking, speeds, lateral_at_fault))
    return out


def colliding_candidates(candidates: np.ndarray, history: np.ndarray, states: np.ndarray, velocities: np.ndarray,
                         lead_path: Optional[np.ndarray] = None, lead_brake: float = LEAD_BRAKE,
                         lateral_at_fault: bool = True, interval: float = 0.5,
                         simulated: Optional[np.ndarray] = None) -> np.ndarray:
    """(K, P, 3) candidates, the (H, 7) ego history, PIE's (N, 5) confident boxes and (N, 2) velocities -> (K,)
    bool: collides at fault under constant velocity, or with the leads along ``lead_path`` (default: the first
    candidate) braking at ``lead_brake`` (0: no braking hypothesis); :func:`contact_times` of both is finite."""
    if not (np.isfinite(lead_brake) and lead_brake >= 0.0):
        raise ValueError(f"colliding_candidates: lead_brake must be a finite deceleration >= 0, got {lead_brake}")
    brakes = (0.0, lead_brake) if lead_brake > 0.0 else (0.0,)
    return np.isfinite(contact_times(candidates, history, states, velocities, lead_path, brakes, lateral_at_fault,
                                     interval, simulated)).any(axis=0)


def veto_scores(scores, vetoed):
    """(..., K) scores and (..., K) bool vetoes -> the scores with every vetoed candidate below every other, the
    order within each group kept (numpy or torch, same type back); a sample with every candidate vetoed keeps its
    scores: the veto never empties a choice."""
    if isinstance(scores, torch.Tensor):
        vetoed = torch.as_tensor(vetoed, dtype=torch.bool, device=scores.device)
        spread = scores.max(dim=-1, keepdim=True).values - scores.min(dim=-1, keepdim=True).values + 1.0
        return scores - spread * (vetoed & ~vetoed.all(dim=-1, keepdim=True))
    scores, vetoed = np.asarray(scores, dtype=np.float64), np.asarray(vetoed, dtype=bool)
    spread = np.ptp(scores, axis=-1, keepdims=True) + 1.0
    return scores - spread * (vetoed & ~vetoed.all(axis=-1, keepdims=True))


def colliding_batch(pred, ego_history: torch.Tensor, threshold: float, lead_brake: float = LEAD_BRAKE,
                    lateral_at_fault: bool = True, simulated: Optional[np.ndarray] = None) -> torch.Tensor:
    """PIE's prediction dict (``trajectory_candidates`` (B, K, P, 3), ``trajectory_mode`` (B,) the head's pick whose
    path the leads follow, ``dense_agent_states`` (B, N, 5), ``dense_agent_labels`` (B, N) logits,
    ``dense_agent_velocities`` (B, N, 2)) and the (B, H, 7) ego histories -> (B, K) bool
    :func:`colliding_candidates` of each sample with its boxes of ``sigmoid(logit) >= threshold``; ``simulated``:
    the caller's (B, K, 41, 11) :func:`pie_agent.tracked_path.simulate_batch` of the same inputs."""
    candidates = pred["trajectory_candidates"].detach().double().cpu().numpy()
    head = pred["trajectory_mode"].detach().cpu().numpy()
    states = pred["dense_agent_states"].detach().double().cpu().numpy()
    confident = (pred["dense_agent_labels"].detach().float().sigmoid() >= threshold).cpu().numpy()
    velocities = pred["dense_agent_velocities"].detach().double().cpu().numpy()
    history = ego_history.detach().double().cpu().numpy()
    rows = [colliding_candidates(candidates[b], history[b], states[b][confident[b]], velocities[b][confident[b]],
                                 candidates[b, int(head[b])], lead_brake, lateral_at_fault,
                                 simulated=None if simulated is None else simulated[b])
            for b in range(len(candidates))]
    return torch.from_numpy(np.stack(rows)).to(pred["trajectory_candidates"].device)


__all__ = ["LEAD_BRAKE", "travelled", "own_path_leads", "forecast_corners", "at_fault_contact_times",
           "contact_times", "colliding_candidates", "colliding_batch", "veto_scores"]
