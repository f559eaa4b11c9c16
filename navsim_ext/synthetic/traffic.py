"""Traffic participants and their 10 Hz controllers.

Vehicles and cyclists follow their lane path with the Intelligent Driver Model (Treiber et al. 2000,
``a = a_max [1 - (v/v0)^4 - (s*/gap)^2]``, ``s* = s0 + v T + v dv / (2 sqrt(a_max b))``) against the nearest
obstacle on their path: another road user, a red/yellow signal they can still stop for, or a conflicting
vehicle in the intersection they must yield to (priority straight > right > left, then whoever is
already inside). Pedestrians walk their path at constant speed; parked cars and objects are static.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Dict, FrozenSet, List, Optional, Set, Tuple

import numpy as np

from navsim_ext.maps.queries import VectorMapAPI
from navsim_ext.maps.vector_map import GREEN, INTERSECTION
from navsim_ext.synthetic.paths import Path

TURN_PRIORITY = {"straight": 2, "right": 1, "left": 0, None: 2}
YIELD_HORIZON_S = 3.0
SIGNAL_MAX_DECEL = 3.5  # a driver brakes for yellow/red only if it needs less than this
# the expert ego drives like a comfortable human (NAVSIM comfort bounds: lon accel > -4.05, |lon jerk| < 4.13):
EGO_COMFORT_DECEL = 3.0  # m/s^2, IDM's over-braking is capped here unless the kinematics need more
EGO_EMERGENCY_FACTOR = 1.2  # beyond the cap, brake this much harder than the constant deceleration needed
EGO_STOP_JERK = 2.0  # m/s^3, |a| <= sqrt(2 j v) eases the deceleration to zero exactly at standstill


@dataclass
class Agent:
    """One track. ``s`` is the arc length of the agent's reference point along ``path``.

    The reference point is the box centre for everybody except the ego (rear axle); ``front``/``rear`` are
    the box extents ahead of / behind it.
    """

    track_id: int
    name: str  # NAVSIM annotation class: vehicle, pedestrian, bicycle, traffic_cone, barrier, generic_object, czone_sign
    length: float
    width: float
    height: float
    behaviour: str  # "idm" | "walk" | "static"
    role: str
    path: Optional[Path] = None
    s: float = 0.0
    v: float = 0.0
    a: float = 0.0
    lateral: float = 0.0
    pose: Tuple[float, float, float] = (0.0, 0.0, 0.0)  # static agents
    front: float = -1.0
    rear: float = -1.0
    desired_factor: float = 1.0
    headway: float = 1.5
    min_gap: float = 2.0
    a_max: float = 1.5
    b_comf: float = 2.5
    brake_time: Optional[float] = None
    brake_decel: float = 0.0
    brake_target: float = 0.0
    start_time: float = 0.0
    jerk_limit: Optional[float] = None
    is_ego: bool = False
    color: int = 0

    def __post_init__(self):
        if self.front < 0:
            self.front = self.length / 2.0
        if self.rear < 0:
            self.rear = self.length / 2.0

    def reference_pose(self) -> np.ndarray:
        if self.path is None:
            return np.asarray(self.pose, dtype=np.float64)
        x, y, h = self.path.pose_at(self.s)
        if self.lateral:
            x, y = x - math.sin(h) * self.lateral, y + math.cos(h) * self.lateral
        return np.array([x, y, h])

    def center_pose(self) -> np.ndarray:
        """Box centre (x, y, heading), global."""
        p = self.reference_pose()
        shift = (self.front - self.rear) / 2.0
        if shift:
            p[0] += math.cos(p[2]) * shift
            p[1] += math.sin(p[2]) * shift
        return p

    def velocity(self) -> np.ndarray:
        h = self.reference_pose()[2]
        return np.array([math.cos(h), math.sin(h)]) * self.v


def snapshot(agents: List[Agent]):
    """Box centres ``(M, 3)`` and global velocities ``(M, 2)`` of all agents."""
    centers = np.array([a.center_pose() for a in agents])
    speeds = np.array([a.v if a.path is not None else 0.0 for a in agents])
    vel = np.stack([np.cos(centers[:, 2]), np.sin(centers[:, 2])], axis=1) * speeds[:, None]
    return centers, vel


def connector_conflicts(api: VectorMapAPI) -> Set[FrozenSet[str]]:
    """Pairs of lane connectors of one intersection whose areas overlap and that do not share their entry lane."""
    out: Set[FrozenSet[str]] = set()
    for inter in api.objects(INTERSECTION):
        ids = sorted(inter.lane_ids)
        polys = {i: api.get_lane(i).polygon.buffer(-0.3) for i in ids}
        for k, a in enumerate(ids):
            for b in ids[k + 1:]:
                la, lb = api.get_lane(a), api.get_lane(b)
                if la.predecessor_ids == lb.predecessor_ids:
                    continue
                if polys[a].intersects(polys[b]):
                    out.add(frozenset((a, b)))
    return out


@dataclass
class TrafficContext:
    api: VectorMapAPI
    conflicts: Set[FrozenSet[str]]
    light_status: Dict[str, int] = field(default_factory=dict)


def _next_connector(agent: Agent):
    """(span, distance from the agent's front to the span start) of the next connector not yet entered."""
    front_s = agent.s + agent.front
    for span in agent.path.spans:
        if span.is_connector and span.s0 > front_s - 0.5:
            return span, span.s0 - front_s
        if span.s0 > front_s + 120.0:
            break
    return None, np.inf


def idm_accel(v: float, v0: float, gap: float, v_lead: float, agent: Agent) -> float:
    """Intelligent Driver Model acceleration; ``gap = inf`` means free road."""
    v0 = max(v0, 0.1)
    free = 1.0 - (v / v0) ** 4
    if not np.isfinite(gap):
        return agent.a_max * free
    s_star = agent.min_gap + max(0.0, v * agent.headway + v * (v - v_lead) / (2.0 * np.sqrt(agent.a_max * agent.b_comf)))
    return agent.a_max * (free - (s_star / max(gap, 0.1)) ** 2)


def step_traffic(agents: List[Agent], t: float, dt: float, ctx: TrafficContext, state=None) -> None:
    """Advance every agent by ``dt`` seconds (controllers see the state at ``t``; ``state`` = snapshot(agents))."""
    centers, vel = snapshot(agents) if state is None else state
    dims = np.array([(a.length, a.width) for a in agents])
    vru = np.array([a.name in ("pedestrian", "bicycle") for a in agents])
    moving = [a for a in agents if a.behaviour == "idm"]
    current_conn, approach = {}, {}
    for a in moving:
        span = a.path.span_at(a.s)
        if span is not None and span.is_connector:
            current_conn[a.track_id] = span.lane_id
        nxt, dist = _next_connector(a)
        if nxt is not None and dist < 40.0:
            eta = dist / max(a.v, 0.5)
            red = nxt.light_id is not None and ctx.light_status.get(nxt.light_id, GREEN) != GREEN
            approach[a.track_id] = (nxt.lane_id, eta, TURN_PRIORITY.get(nxt.turn, 2), red)
    accels = {}
    for idx, a in enumerate(agents):
        if a.behaviour == "idm":
            accels[a.track_id] = _control(a, idx, centers, vel, dims, vru, t, ctx, current_conn, approach)
    for a in agents:
        if a.behaviour == "idm":
            acc = accels[a.track_id]
            if a.jerk_limit is not None:
                # a smooth stop: release the brake as the car comes to rest (no acceleration step at standstill)
                acc = max(acc, -math.sqrt(2.0 * EGO_STOP_JERK * a.v)) if acc < 0.0 else acc
                # emergency braking (beyond the comfort cap) may ramp up twice as fast: safety beats comfort
                emergency = acc < -EGO_COMFORT_DECEL - 0.5
                down = a.jerk_limit * dt * (2.0 if emergency else 1.0)
                acc = float(np.clip(acc, a.a - down, a.a + a.jerk_limit * dt))
            v_new = max(0.0, a.v + acc * dt)
            if v_new == 0.0 and acc < 0:
                acc = -a.v / dt if a.v > 0 else 0.0
            a.s += 0.5 * (a.v + v_new) * dt
            a.v, a.a = v_new, acc
        elif a.behaviour == "walk":
            if t >= a.start_time and a.s < a.path.length:
                a.s = min(a.s + a.desired_factor * dt, a.path.length)
                a.v = a.desired_factor if a.s < a.path.length else 0.0
            else:
                a.v = 0.0


def _control(a: Agent, idx: int, centers: np.ndarray, vel: np.ndarray, dims: np.ndarray, vru: np.ndarray,
             t: float, ctx: TrafficContext, current_conn: dict, approach: dict) -> float:
    path = a.path
    v0 = float(path.speed_limit_at(a.s)) * a.desired_factor
    if a.brake_time is not None and t >= a.brake_time:
        v0 = min(v0, a.brake_target)
    me = centers[idx]
    near = np.where(np.sum((centers[:, :2] - me[:2]) ** 2, axis=1) < 90.0**2)[0]
    near = near[near != idx]
    gap, v_lead = np.inf, 0.0
    if len(near):
        s_o, lat_o = path.project(centers[near, :2], a.s - 5.0, a.s + 85.0)
        h_path = np.interp(s_o, path.s, path.heading)
        dh = centers[near, 2] - h_path
        along = 0.5 * (np.abs(np.cos(dh)) * dims[near, 0] + np.abs(np.sin(dh)) * dims[near, 1])
        lat_eff = np.abs(lat_o - a.lateral)
        is_vru = vru[near]
        if is_vru.any():
            # pedestrians / cyclists: also where they will be in 1.5 s, and "about to cross" counts as on the path
            future = centers[near[is_vru], :2] + vel[near[is_vru]] * 1.5
            _, lat_f = path.project(future, a.s - 5.0, a.s + 90.0)
            crossing = (np.sign(lat_f) != np.sign(lat_o[is_vru])) & (np.abs(lat_o[is_vru]) < 6.0)
            lat_v = np.minimum(np.where(crossing, 0.0, lat_eff[is_vru]), np.abs(lat_f - a.lateral))
            if a.is_ego:
                # the expert also predicts where they will be when it arrives there (+1.5 s), so that it
                # yields early and gently instead of with an emergency stop
                arrive = np.clip((s_o[is_vru] - a.s - a.front) / max(a.v, 1.0) + 1.5, 1.5, 6.0)
                _, lat_arrive = path.project(centers[near[is_vru], :2] + vel[near[is_vru]] * arrive[:, None],
                                             a.s - 5.0, a.s + 90.0)
                lat_v = np.minimum(lat_v, np.abs(lat_arrive - a.lateral))
            lat_eff = lat_eff.copy()
            lat_eff[is_vru] = lat_v
        margin = np.where(is_vru, 1.0, 0.35)
        g = s_o - along - (a.s + a.front)
        ok = (lat_eff <= a.width / 2.0 + dims[near, 1] / 2.0 + margin) & (s_o > a.s)
        if ok.any():
            k = int(np.argmin(np.where(ok, g, np.inf)))
            gap = float(g[k])
            v_lead = max(0.0, float(vel[near[k], 0] * np.cos(h_path[k]) + vel[near[k], 1] * np.sin(h_path[k])))
    span, dist = _next_connector(a)
    if span is not None and dist < 80.0:
        status = ctx.light_status.get(span.light_id, GREEN) if span.light_id else GREEN
        stop_gap = dist - 1.0
        if status != GREEN and stop_gap > -0.5 and (a.v**2 / (2.0 * max(stop_gap, 0.1)) < SIGNAL_MAX_DECEL or a.v < 1.0):
            if stop_gap < gap:
                gap, v_lead = max(stop_gap, 0.05), 0.0
        elif dist < 25.0 and _must_yield(a, span, ctx, current_conn, approach):
            if stop_gap < gap and stop_gap > -0.5:
                gap, v_lead = max(stop_gap, 0.05), 0.0
    acc = idm_accel(a.v, v0, gap, v_lead, a)
    if a.is_ego:
        acc = ego_comfort_cap(acc, a.v, gap, v_lead)
    if a.brake_time is not None and t >= a.brake_time and a.v > a.brake_target + 0.1:
        acc = min(acc, -a.brake_decel)
    return float(np.clip(acc, -8.0, a.a_max))


def ego_comfort_cap(acc: float, v: float, gap: float, v_lead: float, margin: float = 1.0) -> float:
    """Limit IDM's deceleration to what a comfortable driver uses: ``EGO_COMFORT_DECEL``, or more only when the
    constant deceleration that matches the leader's speed ``margin`` metres behind it, (v^2 - v_lead^2) / 2 gap,
    needs it (then ``EGO_EMERGENCY_FACTOR`` times that, an emergency stop)."""
    if acc >= -EGO_COMFORT_DECEL or not np.isfinite(gap):
        return max(acc, -EGO_COMFORT_DECEL)
    needed = max(v * v - v_lead * v_lead, 0.0) / (2.0 * max(gap - margin, 0.05))
    return max(acc, -max(EGO_COMFORT_DECEL, EGO_EMERGENCY_FACTOR * needed))


def _must_yield(a: Agent, span, ctx: TrafficContext, current_conn: dict, approach: dict) -> bool:
    mine = span.lane_id
    my_prio = TURN_PRIORITY.get(span.turn, 2)
    for other_id, lc in current_conn.items():
        if other_id != a.track_id and frozenset((mine, lc)) in ctx.conflicts:
            return True
    my_eta = approach.get(a.track_id, (None, np.inf))[1]
    for other_id, (lc, eta, prio, red) in approach.items():
        if other_id == a.track_id or red or eta > YIELD_HORIZON_S:
            continue
        if frozenset((mine, lc)) in ctx.conflicts and (prio > my_prio or (prio == my_prio and eta < my_eta - 0.5)):
            return True
    return False
