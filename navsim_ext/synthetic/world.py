"""Closed-loop 10 Hz simulation of a planned log: ego expert + traffic + signals, recorded per step.

A road user that would ever overlap the expert is removed and the log re-simulated, so the human log
itself is collision-free (as NAVSIM's human logs are).
"""
from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Dict, FrozenSet, List, Set

import numpy as np
from shapely.geometry import Polygon

from navsim_ext.maps.geometry import box_corners
from navsim_ext.maps.queries import VectorMapAPI
from navsim_ext.synthetic.scenario import LogPlan
from navsim_ext.synthetic.traffic import Agent, TrafficContext, connector_conflicts, snapshot, step_traffic

SIM_DT = 0.1
_CONFLICTS: Dict[int, Set[FrozenSet[str]]] = {}


@dataclass
class SimResult:
    times: np.ndarray  # (T,) seconds since simulation start
    ego: np.ndarray  # (T, 6) rear-axle x, y, heading, speed, longitudinal accel, path curvature
    agents: List[Agent]  # the non-ego road users (static attributes)
    states: np.ndarray  # (T, M, 5) box-centre x, y, heading, vx, vy (global)
    accels: np.ndarray  # (T, M) longitudinal acceleration
    light_status: Dict[str, np.ndarray]  # light id -> (T,) status codes
    removed_track_ids: List[int]


def _conflicts(api: VectorMapAPI) -> Set[FrozenSet[str]]:
    key = id(api)
    if key not in _CONFLICTS:
        _CONFLICTS[key] = connector_conflicts(api)
    return _CONFLICTS[key]


def _run(plan: LogPlan, agents: List[Agent], api: VectorMapAPI, t0_abs_s: float, n_steps: int) -> SimResult:
    ego = copy.deepcopy(plan.ego)
    others = copy.deepcopy(agents)
    everyone = [ego] + others
    ctx = TrafficContext(api, _conflicts(api))
    lights = sorted(api.vector_map.traffic_lights.values(), key=lambda tl: tl.id)
    times = np.arange(n_steps) * SIM_DT
    ego_rec = np.zeros((n_steps, 6))
    states = np.zeros((n_steps, len(others), 5))
    accels = np.zeros((n_steps, len(others)))
    light_rec = {tl.id: np.zeros(n_steps, dtype=np.int64) for tl in lights}
    for k, t in enumerate(times):
        ctx.light_status = {tl.id: tl.status(t0_abs_s + t) for tl in lights}
        for tl in lights:
            light_rec[tl.id][k] = ctx.light_status[tl.id]
        p = ego.reference_pose()
        ego_rec[k] = (p[0], p[1], p[2], ego.v, ego.a, float(ego.path.curvature_at(ego.s)))
        centers, vel = snapshot(everyone)
        states[k, :, :3] = centers[1:]
        states[k, :, 3:] = vel[1:]
        accels[k] = [a.a for a in others]
        if k + 1 < n_steps:
            step_traffic(everyone, float(t), SIM_DT, ctx, state=(centers, vel))
    return SimResult(times, ego_rec, others, states, accels, light_rec, [])


def ego_overlaps(result: SimResult, ego_template: Agent) -> List[int]:
    """Indices of road users whose box overlaps the ego box at any step."""
    shift = (ego_template.front - ego_template.rear) / 2.0
    hits = set()
    for k in range(len(result.times)):
        x, y, h = result.ego[k, :3]
        ego_poly = Polygon(box_corners(x + shift * np.cos(h), y + shift * np.sin(h), h, ego_template.length,
                                       ego_template.width))
        st = result.states[k]
        near = np.where(np.hypot(st[:, 0] - x, st[:, 1] - y) < 15.0)[0]
        for j in near:
            if j in hits:
                continue
            a = result.agents[j]
            if Polygon(box_corners(st[j, 0], st[j, 1], st[j, 2], a.length, a.width)).intersects(ego_poly):
                hits.add(int(j))
    return sorted(hits)


def simulate(plan: LogPlan, api: VectorMapAPI, t0_abs_s: float, duration_s: float) -> SimResult:
    """Simulate ``duration_s`` seconds at 10 Hz; drop road users that touch the ego and re-run (at most 3 times)."""
    n_steps = int(round(duration_s / SIM_DT)) + 1
    agents = list(plan.agents)
    removed: List[int] = []
    for _ in range(3):
        result = _run(plan, agents, api, t0_abs_s, n_steps)
        hits = ego_overlaps(result, plan.ego)
        if not hits:
            break
        removed += [agents[j].track_id for j in hits]
        agents = [a for j, a in enumerate(agents) if j not in set(hits)]
    else:
        result = _run(plan, agents, api, t0_abs_s, n_steps)
    result.removed_track_ids = removed
    return result
