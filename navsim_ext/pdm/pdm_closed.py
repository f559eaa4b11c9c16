"""PDM-Closed (Dauner et al. 2023) as NAVSIM's metric caching runs it once at t0 (``PDMClosedPlanner``).

Paths: the route centerline and copies shifted by ``lateral_offsets`` (left +). Longitudinal policies: IDM with
target speed ``fraction x speed limit`` (``fallback_target_velocity`` without one). Each (path, policy) proposal
is unrolled at 0.1 s against ``PDMObservation``'s forecast of the current objects (constant speed along each
agent's heading, at 5 Hz) plus red lights on the route (``PDMGenerator``: leading object = nearest obstacle ahead
inside the path's corridor, re-searched every 2nd step, one leading-agent row shared by a path's proposals),
simulated with the LQR + bicycle pseudo-simulator, scored with our scorer (EP normalised over all proposals, as
``PDMScorer.score_proposals``), and the best one is continued alone to the full trajectory horizon. Paths follow
``PDMPath``: poses carry the centerline's own headings (offsets along their normals, headings interpolated), so
the plan's headings are the route's, not the segment directions.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
import shapely
import shapely.ops
from shapely.geometry import LineString

from navsim_ext.maps.geometry import arc_length
from navsim_ext.pdm.states import STATE_SIZE, StateIndex
from navsim_ext.pdm.vehicle import PACIFICA


# Bump when the plan for the same inputs changes: pipelines key their metric-cache step on it and rebuild
# caches of an older revision (the plan is the EP normaliser of every score on them). 2: official-planner parity.
PDM_CLOSED_REVISION = 2


@dataclass(frozen=True)
class IDMParameters:
    """``BatchIDMPolicy`` arguments of NAVSIM's ``MetricCacheProcessor``."""

    speed_limit_fraction: Tuple[float, ...] = (0.2, 0.4, 0.6, 0.8, 1.0)
    fallback_target_velocity: float = 15.0  # [m/s]
    min_gap_to_lead_agent: float = 1.0  # [m]
    headway_time: float = 1.5  # [s]
    accel_max: float = 1.5  # [m/s^2]
    decel_max: float = 3.0  # [m/s^2]
    acceleration_exponent: float = 10.0


@dataclass(frozen=True)
class PDMClosedConfig:
    idm: IDMParameters = field(default_factory=IDMParameters)
    lateral_offsets: Tuple[float, ...] = (-1.0, 1.0)  # [m], plus the centerline itself
    proposal_steps: int = 40  # 4 s at 0.1 s (scored)
    trajectory_steps: int = 50  # 5 s: NAVSIM adds 1 s for the TTC look-ahead
    dt: float = 0.1
    leading_agent_update_rate: int = 2


def idm_step(progress: np.ndarray, velocity: np.ndarray, lead_progress: np.ndarray, lead_velocity: np.ndarray,
             lead_rear: np.ndarray, target_velocity: np.ndarray, idm: IDMParameters, dt: float) -> Tuple[np.ndarray, np.ndarray]:
    """One explicit-Euler IDM step along a path (``BatchIDMPolicy.propagate``); all arrays (B,)."""
    s_star = (idm.min_gap_to_lead_agent + velocity * idm.headway_time
              + velocity * (velocity - lead_velocity) / (2.0 * np.sqrt(idm.accel_max * idm.decel_max)))
    s_alpha = np.maximum(lead_progress - progress - lead_rear, idm.min_gap_to_lead_agent)
    accel = idm.accel_max * (1.0 - (velocity / target_velocity) ** idm.acceleration_exponent - (s_star / s_alpha) ** 2)
    accel = np.clip(accel, -idm.decel_max, idm.accel_max)
    return progress + dt * velocity, velocity + dt * accel


@dataclass
class PlannerWorld:
    """What PDM-Closed sees at t0: obstacle polygons per 0.1 s step (objects first, then red lights; the objects'
    forecast is PDMObservation's, recomputed every 0.2 s, see ``observation_builder.forecast_tracks``)."""

    obstacle_polygons: np.ndarray  # (T, K) shapely polygons
    obstacle_tokens: List[str]
    obstacle_velocity: np.ndarray  # (K, 2) global velocity (0 for static objects and red lights)
    obstacle_heading: np.ndarray  # (K,)
    ignored: np.ndarray  # (K,) bool: objects the ego already overlaps at t0 (collided tracks)
    is_red_light: np.ndarray  # (K,) bool: red-light polygons (a leading red light writes no speed)


class ProposalPath:
    """A path as ``PDMPath`` keeps it: poses ``(N, 3)`` with their own (unwrapped) headings, arc length, line.

    Poses along it are linear in (x, y, heading) over the arc length (not the segment direction), clipped to
    [1e-5, length]; repeated points (lane joints of NAVSIM's centerlines) are zero-length segments that are
    never interpolated inside.
    """

    def __init__(self, poses: np.ndarray):
        self.poses = np.array(poses, dtype=np.float64)
        self.poses[:, 2] = np.unwrap(self.poses[:, 2])
        self.progress = arc_length(self.poses[:, :2])
        self.line = LineString(self.poses[:, :2])

    @property
    def length(self) -> float:
        return float(self.progress[-1])

    def interpolate(self, distances: np.ndarray) -> np.ndarray:
        d = np.clip(np.asarray(distances, dtype=np.float64), 1e-5, self.length)
        out = np.stack([np.interp(d, self.progress, self.poses[:, k]) for k in range(3)], axis=-1)
        # PDMPath wraps with atan2(sin, cos); numpy's SIMD sin / cos can differ in the last bit with the memory
        # alignment (seen with NAVSIM's numpy 1.23), which made two builds of one cache differ: wrap exactly instead
        out[..., 2] = np.mod(out[..., 2] + np.pi, 2.0 * np.pi) - np.pi
        return out

    def substring(self, start: float, end: float) -> LineString:
        """``PDMPath.substring``: the path's own points inside [start, end], or shapely's cut when < 2 are."""
        start, end = float(np.clip(start, 0.0, self.length)), float(np.clip(end, 0.0, self.length))
        inside = (start <= self.progress) & (self.progress <= end)
        if inside.sum() > 1:
            return LineString(self.poses[inside, :2])
        return shapely.ops.substring(self.line, start, end)


def parallel_path(path: np.ndarray, lateral: float) -> np.ndarray:
    """``parallel_discrete_path``: every pose shifted by ``lateral`` along its own heading's left normal."""
    shifted = np.array(path, dtype=np.float64)
    shifted[:, 0] -= lateral * np.sin(path[:, 2])
    shifted[:, 1] += lateral * np.cos(path[:, 2])
    return shifted


def proposal_paths(centerline: np.ndarray, lateral_offsets: Sequence[float]) -> List[ProposalPath]:
    """Centerline first (index 0), then its parallel copies."""
    return [ProposalPath(centerline)] + [ProposalPath(parallel_path(centerline, lateral)) for lateral in lateral_offsets]


def _ego_polygon(pose: np.ndarray):
    from navsim_ext.pdm.official_convert import box_corners

    d = PACIFICA.length / 2.0 - PACIFICA.rear_length
    cx, cy = pose[0] + d * np.cos(pose[2]), pose[1] + d * np.sin(pose[2])
    return shapely.polygons(box_corners(cx, cy, pose[2], PACIFICA.length, PACIFICA.width))


@dataclass
class Unroll:
    """IDM proposals along one path: states ``(B, steps + 1, 11)`` plus what continuing them needs."""

    states: np.ndarray
    progress: np.ndarray  # (B,) at the last step
    velocity: np.ndarray  # (B,)
    lead: np.ndarray  # (B, 3) leading-agent rows of the last step (progress, velocity, rear length)
    corridor: object  # the path's driving corridor (fixed for the planner call)


def unroll(path: ProposalPath, ego_state: np.ndarray, target_velocities: np.ndarray, world: PlannerWorld,
           config: PDMClosedConfig, steps: int, max_target_velocity: float) -> Unroll:
    """``PDMGenerator.generate_proposals`` for one path: the policies (B,) unrolled together for ``steps``."""
    batch = len(target_velocities)
    progress = np.full(batch, path.line.project(shapely.Point(ego_state[0], ego_state[1])))
    corridor_end = progress[0] + abs(max_target_velocity) * config.trajectory_steps * config.dt
    corridor = path.substring(progress[0], corridor_end).buffer(PACIFICA.width / 2.0, cap_style="square")
    states = np.zeros((batch, 1, STATE_SIZE), dtype=np.float64)
    states[:, 0, :3] = path.interpolate(progress[:1])[0]
    # NAVSIM searches only every 2nd step and copies the previous row otherwise, so step 1 sees the all-zero
    # row 0 (a "lead" at progress 0: the first 0.1 s brakes); kept for fidelity
    start = Unroll(states, progress, np.full(batch, float(ego_state[StateIndex.VELOCITY_X])), np.zeros((batch, 3)),
                   corridor)
    return continue_unroll(start, path, target_velocities, world, config, steps)


def continue_unroll(run: Unroll, path: ProposalPath, target_velocities: np.ndarray, world: PlannerWorld,
                    config: PDMClosedConfig, steps: int) -> Unroll:
    """``steps`` more 0.1 s steps of ``run`` (``PDMGenerator.generate_trajectory`` continues the chosen one)."""
    first = run.states.shape[1]
    states = np.concatenate([run.states, np.zeros((len(run.progress), steps, STATE_SIZE))], axis=1)
    progress, velocity, lead = run.progress.copy(), run.velocity.copy(), run.lead.copy()
    for t in range(first, first + steps):
        if t % config.leading_agent_update_rate == 0:
            lead = _leading_agents(t, progress, states[:, t - 1], path, run.corridor, world)
        progress, velocity = idm_step(progress, velocity, lead[:, 0], lead[:, 1], lead[:, 2], target_velocities,
                                      config.idm, config.dt)
        states[:, t, :3] = path.interpolate(progress)
        states[:, t, StateIndex.VELOCITY_X] = velocity
    return Unroll(states, progress, velocity, lead, run.corridor)


def _leading_agents(t: int, progress: np.ndarray, previous: np.ndarray, path: ProposalPath, corridor,
                    world: PlannerWorld) -> np.ndarray:
    """Leading-agent rows of every proposal of one path at step ``t``.

    As in ``PDMGenerator._update_leading_agents``, one row is reused across the path's proposals (in policy
    order) and only partly rewritten for each: after a proposal with nothing ahead, the next one with an
    obstacle keeps the rear length L/2; after one behind an agent, the next free-driving one keeps that agent's
    speed, and a red light (no speed of its own) keeps the speed written before it. Kept for fidelity.
    """
    frame = min(t, world.obstacle_polygons.shape[0] - 1)
    lead = np.zeros((len(progress), 3))
    row = np.zeros(3)
    candidates = np.flatnonzero(~world.ignored)
    hits = candidates[shapely.intersects(world.obstacle_polygons[frame, candidates], corridor)] \
        if len(candidates) else candidates
    hit_polygons = world.obstacle_polygons[frame, hits]
    hit_progress = path.line.project(shapely.centroid(hit_polygons)) if len(hits) else np.empty(0)
    for b in range(len(progress)):
        ahead = hit_progress > progress[b]
        if ahead.any():
            distances = shapely.distance(_ego_polygon(previous[b, :3]), hit_polygons[ahead])
            nearest = int(np.argmin(distances))
            index = hits[ahead][nearest]
            row[0] = progress[b] + distances[nearest]
            if not world.is_red_light[index]:
                row[1] = _projected_speed(world, index, previous[b, 2])
        else:  # free driving: the path end, half an ego length behind it
            row[0] = path.line.length
            row[2] = PACIFICA.length / 2.0
        lead[b] = row
    return lead


def _projected_speed(world: PlannerWorld, index: int, ego_heading: float) -> float:
    """Leading object's speed along the ego heading (``_get_leading_agent_velocity``); 0 for static objects."""
    vx, vy = world.obstacle_velocity[index]
    speed = float(np.hypot(vx, vy))
    return speed * float(np.cos(world.obstacle_heading[index] - ego_heading))


def score_planner_proposals(planner_cache, simulated: np.ndarray, config=None) -> np.ndarray:
    """PDM score of every proposal, EP normalised over all of them (``PDMScorer.score_proposals``), (P,)."""
    from navsim_ext.pdm import PDMScorerConfig, score_proposals
    from navsim_ext.pdm.metrics.ego_progress import normalized_progress_v2

    config = config or PDMScorerConfig()
    sub = score_proposals(planner_cache, simulated, np.zeros(len(simulated), dtype=bool), "v2", config)
    product = sub["nc"] * sub["dac"] * sub["tlc"] * sub["ddc"]
    progress = normalized_progress_v2(sub["progress_raw"], product, config.progress_distance_threshold)
    weights = np.asarray(config.weighted_metrics_array, dtype=np.float64)[:4]  # EC is not part of it
    weighted = np.stack([progress, sub["ttc"], sub["lk"], sub["hc"]])
    return product * (weights[:, None] * weighted).sum(axis=0) / weights.sum()


def plan(ego_state: np.ndarray, centerline: np.ndarray, speed_limit: Optional[float], world: PlannerWorld,
         planner_cache, config: Optional[PDMClosedConfig] = None) -> Dict[str, np.ndarray]:
    """Run PDM-Closed once. Returns ``trajectory`` (51, 11) states at t0 … t0 + 5 s, ``scores`` (P,), ``best``."""
    from navsim_ext.pdm.simulator import simulate

    config = config or PDMClosedConfig()
    idm = config.idm
    if speed_limit is not None and speed_limit > 0:
        targets = np.asarray(idm.speed_limit_fraction, dtype=np.float64) * float(speed_limit)
    else:
        targets = np.full(len(idm.speed_limit_fraction), idm.fallback_target_velocity)
    paths = proposal_paths(centerline, config.lateral_offsets)
    runs = [unroll(path, ego_state, targets, world, config, config.proposal_steps, targets.max()) for path in paths]
    proposals = np.concatenate([run.states for run in runs])  # (len(paths) * len(targets), 41, 11), path-major
    simulated = simulate(ego_state, proposals, config.dt)
    scores = score_planner_proposals(planner_cache, simulated)
    best = int(np.argmax(scores))
    lateral, policy = divmod(best, len(targets))
    run = runs[lateral]
    chosen = Unroll(run.states[policy:policy + 1], run.progress[policy:policy + 1], run.velocity[policy:policy + 1],
                    run.lead[policy:policy + 1], run.corridor)
    full = continue_unroll(chosen, paths[lateral], targets[policy:policy + 1], world, config,
                           config.trajectory_steps - config.proposal_steps).states[0]
    return {"trajectory": full, "scores": scores, "best": np.int64(best), "proposals": proposals}
