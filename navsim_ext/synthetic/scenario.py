"""Log planner: picks a site, the ego route and the situation (lead braking, signal phase, blocked lane,
crossing pedestrian, traffic around) and places every road user without initial overlaps."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, List, Optional

import numpy as np
from shapely.geometry import Polygon

from navsim_ext.maps.geometry import box_corners
from navsim_ext.maps.queries import VectorMapAPI
from navsim_ext.synthetic.actors import make_cyclist, make_ego, make_pedestrian, make_static, make_vehicle
from navsim_ext.synthetic.paths import Path, build_path, smoothstep
from navsim_ext.synthetic.pedestrians import crossing_pedestrian, offset_samples, right_edge_offset, walk_path
from navsim_ext.synthetic.traffic import Agent

SITE_WEIGHTS = {"intersection4": 0.32, "intersection3": 0.20, "straight": 0.18, "curve": 0.15, "carpark": 0.15}
TURN_WEIGHTS = {"left": 0.3, "right": 0.3, "straight": 0.4}
TURN_WEIGHTS_TURNING = {"left": 0.46, "right": 0.51, "straight": 0.03}
GREEN_WINDOW_S = (0.0, 5.0)  # signal phase at simulation start for "turning" logs: early green


@dataclass
class LogPlan:
    site: dict
    ego: Agent
    agents: List[Agent]
    route_lane_ids: List[str]
    route_roadblock_ids: List[str]
    info: Dict[str, object] = field(default_factory=dict)


def _choice(rng, weights: Dict[str, float], allowed=None) -> str:
    keys = [k for k in weights if allowed is None or k in allowed]
    p = np.array([weights[k] for k in keys])
    return keys[int(rng.choice(len(keys), p=p / p.sum()))]


def lane_chain(api: VectorMapAPI, start_lane: str, rng, turn: Optional[str] = None, max_len: float = 450.0) -> List[str]:
    """Follow successors from ``start_lane``; at connectors take ``turn`` if possible, else a random one."""
    chain, length = [start_lane], api.get_lane(start_lane).length
    while length < max_len:
        succ = api.get_lane(chain[-1]).successor_ids
        if not succ:
            break
        options = sorted(succ)
        if len(options) > 1:
            turns = {api.get_lane(o).turn_type: o for o in options}
            want = turn if turn in turns else _choice(rng, TURN_WEIGHTS, allowed=set(turns))
            nxt = turns[want]
        else:
            nxt = options[0]
        chain.append(nxt)
        length += api.get_lane(nxt).length
    return chain


def _available_turns(api: VectorMapAPI, start_lane: str) -> Dict[str, str]:
    lane = start_lane
    for _ in range(20):
        succ = api.get_lane(lane).successor_ids
        if not succ:
            return {}
        if api.get_lane(succ[0]).layer == "LANE_CONNECTOR":
            return {api.get_lane(s).turn_type: s for s in succ}
        lane = succ[0]
    return {}


def _first_connector_s(path: Path) -> Optional[float]:
    for span in path.spans:
        if span.is_connector:
            return span.s0
    return None


class Placer:
    """Keeps the footprints placed so far and rejects overlapping candidates (0.5 m clearance)."""

    def __init__(self):
        self.polys: List[Polygon] = []

    def fits(self, agent: Agent) -> bool:
        c = agent.center_pose()
        poly = Polygon(box_corners(c[0], c[1], c[2], agent.length, agent.width)).buffer(0.5)
        if any(poly.intersects(p) for p in self.polys):
            return False
        self.polys.append(poly)
        return True


LEAD_BRAKING = ("as_drawn", "never", "always", "flipped")  # plan_log's override of the lead vehicle's braking


def _lead_brake(rng: np.random.Generator):
    """(delay after the current frame s, deceleration m/s^2, target share of its speed) of a braking lead: drivers
    ahead brake hard, not in panic, 0.2-3 s after the current frame, so nothing before it shows the brake."""
    return float(rng.uniform(0.2, 3.0)), float(rng.uniform(2.5, 4.0)), float(rng.uniform(0.0, 0.4))


def plan_log(api: VectorMapAPI, rng: np.random.Generator, horizon_s: float, now_s: float,
             lead_braking: str = "as_drawn", what_if_rng: Optional[np.random.Generator] = None) -> LogPlan:
    """Plan one log. ``horizon_s``: simulated seconds; ``now_s``: sim time of the first scene's current frame.

    ``lead_braking`` (one of :data:`LEAD_BRAKING`) overrides whether the lead vehicle brakes after ``now_s`` without
    changing anything else: the main stream ``rng`` is drawn exactly as for ``"as_drawn"``, and a lead made to brake
    that was drawn not to takes its brake time, deceleration and target from ``what_if_rng`` (required then). So a
    ``"flipped"`` log is the same log up to the current frame with the other future of its lead vehicle."""
    if lead_braking not in LEAD_BRAKING:
        raise ValueError(f"plan_log: lead_braking {lead_braking!r}, expected one of {LEAD_BRAKING}")
    sites = api.vector_map.metadata["sites"]
    kind = _choice(rng, SITE_WEIGHTS, allowed={s["kind"] for s in sites})
    site = [s for s in sites if s["kind"] == kind][0]
    is_junction = kind.startswith("intersection")
    info: Dict[str, object] = {"site": kind, "site_id": site["id"]}

    # --- ego route -------------------------------------------------------------------------------
    entry = sorted(site["entry_lane_ids"])
    # junction logs are either "turning" (green light, ego near the stop line, the turn inside the scene)
    # or "approach" (random signal phase, ego further out: stopping, queueing, passing on green)
    turning = is_junction and rng.random() < 0.7
    info["junction_mode"] = ("turning" if turning else "approach") if is_junction else ""
    if is_junction:
        turn = _choice(rng, TURN_WEIGHTS_TURNING if turning else TURN_WEIGHTS)
        ok = [l for l in entry if turn in _available_turns(api, l)]
        if not ok:
            turn, ok = "straight", [l for l in entry if "straight" in _available_turns(api, l)]
        start_lane = ok[int(rng.integers(len(ok)))]
        info["route_turn"] = turn
    else:
        turn = None
        start_lane = entry[int(rng.integers(len(entry)))]
    chain = lane_chain(api, start_lane, rng, turn)
    base_path = build_path(api, chain)
    limit = float(base_path.speed_limit_at(0.0))
    lane_w = float(api.vector_map.metadata.get("lane_width", 3.5))

    # ego start: junction approach distance to the stop line, or anywhere along the road
    conn_s = _first_connector_s(base_path)
    info["random_phase_s"] = float(rng.uniform(0.0, 1.0))
    info["signal_target"] = None
    if is_junction and conn_s is not None:
        if turning:
            # the short right-turn connectors must not be finished before the first logged frame
            d_stop = float(rng.uniform(10.0, 26.0) if turn == "right" else rng.uniform(3.0, 22.0))
            span = [sp for sp in base_path.spans if sp.is_connector][0]
            if span.light_id:
                info["signal_target"] = (span.light_id, float(rng.uniform(*GREEN_WINDOW_S)))
        else:
            d_stop = float(rng.uniform(12.0, 85.0))
        s_ego = max(conn_s - d_stop - 4.0, 0.0)
        v_ego = min(float(rng.uniform(0.5, 1.0)) * limit, np.sqrt(2.0 * 1.8 * max(d_stop - 3.0, 0.0)))
        if turning:
            v_ego = max(v_ego, 5.0)
    else:
        curvy = np.where(np.abs(base_path.curvature) > 1.0 / 200.0)[0]
        if kind == "curve" and len(curvy):
            # start so that the bend begins shortly after the current frame
            s_ego = max(float(base_path.s[curvy[0]]) - float(rng.uniform(0.0, 30.0)) - 0.7 * limit * now_s, 5.0)
        else:
            s_ego = float(rng.uniform(15.0, 70.0))
        v_ego = float(rng.uniform(0.55, 1.0)) * limit
    if rng.random() < 0.06 and not turning:
        v_ego = 0.0  # waiting, then departing from standstill
    s_now = s_ego + v_ego * now_s  # rough ego position at the current frame

    # --- blocked lane (lane change on multi-lane roads, nudge on single-lane roads) ----------------
    agents: List[Agent] = []
    placer = Placer()
    next_id = [1]

    def new_id():
        next_id[0] += 1
        return next_id[0] - 1

    start = api.get_lane(start_lane)
    profile = None
    blocked = (not is_junction) and rng.random() < 0.55
    blocker_s = None
    if blocked:
        blocker_s = s_now + float(rng.uniform(30.0, 60.0))
        side_lane = start.left_neighbor_id or start.right_neighbor_id
        if blocker_s + 30 > base_path.length:
            blocked = False
    if blocked:
        p_obs = base_path.pose(blocker_s)
        n = np.array([-np.sin(p_obs[2]), np.cos(p_obs[2])])
        if side_lane is not None:
            sign = 1.0 if start.left_neighbor_id else -1.0
            shift = sign * lane_w
            ramp = max(45.0, 4.0 * v_ego)  # keeps the heading offset below ~0.15 rad
            s_a, s_b = blocker_s - 14.0 - ramp, blocker_s - 14.0

            def profile(s, s_a=s_a, s_b=s_b, shift=shift):
                return shift * smoothstep((s - s_a) / (s_b - s_a))
            info["ego_maneuver"] = "lane_change_left" if sign > 0 else "lane_change_right"
            obstacle_lateral = 0.0
        else:
            obstacle_lateral = -(lane_w / 2.0 - 0.95)
            shift = obstacle_lateral + 0.95 + 0.6 + 1.15
            ramp = max(25.0, 3.0 * v_ego)

            def profile(s, c=blocker_s, shift=shift, ramp=ramp):
                up = smoothstep((s - (c - 10.0 - ramp)) / ramp)
                down = 1.0 - smoothstep((s - (c + 8.0)) / ramp)
                return shift * np.minimum(up, down)
            info["ego_maneuver"] = "nudge"
        kind_obs = "cones" if rng.random() < 0.5 else "vehicle"
        center = np.array(p_obs[:2]) + n * obstacle_lateral
        if kind_obs == "vehicle":
            a = make_static(new_id(), "vehicle", "blocker", (*center, p_obs[2]), rng, size=(4.6, 1.9, 1.6))
            placer.fits(a)
            agents.append(a)
        else:
            for k in range(5):
                c = center + n * (1.2 - 0.6 * k) * (1 if obstacle_lateral == 0 else 0.5) - 1.2 * k * np.array([np.cos(p_obs[2]), np.sin(p_obs[2])])
                a = make_static(new_id(), "traffic_cone", "blocker", (*c, 0.0), rng)
                placer.polys.append(Polygon(box_corners(c[0], c[1], 0.0, 0.4, 0.4)).buffer(0.2))
                agents.append(a)
            bar = center + 1.5 * np.array([np.cos(p_obs[2]), np.sin(p_obs[2])])
            agents.append(make_static(new_id(), "barrier", "blocker", (*bar, p_obs[2] + np.pi / 2), rng, size=(2.0, 0.5, 1.0)))
        info["blocked_lane_id"] = chain[0]
    ego_path = build_path(api, chain, lateral_profile=profile) if profile is not None else base_path
    ego = make_ego(ego_path, s_ego, v_ego)
    placer.fits(ego)

    # --- lead vehicle (optionally braking) and a second one ahead ---------------------------------
    info["lead_brake_planned"], info["lead_vehicle"] = False, False
    if not blocked and rng.random() < 0.75:
        s_lead = s_ego + EGO_GAP(rng, v_ego)
        if s_lead + 20 < base_path.length:
            lead = make_vehicle(new_id(), "lead", base_path, s_lead, v_ego * float(rng.uniform(0.85, 1.1)), rng)
            drawn = rng.random() < 0.5
            brake = _lead_brake(rng) if drawn else None
            if {"as_drawn": drawn, "never": False, "always": True, "flipped": not drawn}[lead_braking]:
                if brake is None:
                    if what_if_rng is None:
                        raise ValueError(f"plan_log: lead_braking={lead_braking!r} makes a lead brake that was "
                                         "drawn not to; pass what_if_rng for its brake")
                    brake = _lead_brake(what_if_rng)
                delay, lead.brake_decel, share = brake
                lead.brake_time, lead.brake_target = now_s + delay, share * lead.v
                info["lead_brake_planned"] = True
            if placer.fits(lead):
                agents.append(lead)
                info["lead_vehicle"] = True
                if rng.random() < 0.3:
                    s2 = s_lead + EGO_GAP(rng, lead.v) + lead.length
                    if s2 + 10 < base_path.length:
                        v2 = make_vehicle(new_id(), "lead2", base_path, s2, lead.v, rng)
                        if placer.fits(v2):
                            agents.append(v2)
    if rng.random() < 0.5 and s_ego > 15:
        s_f = s_ego - float(rng.uniform(9.0, 25.0))
        if s_f > 3:
            f = make_vehicle(new_id(), "follower", base_path, s_f, v_ego, rng)
            if placer.fits(f):
                agents.append(f)

    # --- other traffic ----------------------------------------------------------------------------
    roadblock_of_start = start.roadblock_id
    for lane_id in sorted(site["entry_lane_ids"]):
        lane = api.get_lane(lane_id)
        same_dir = lane.roadblock_id == roadblock_of_start
        if lane_id == start_lane:
            continue
        count = int(rng.integers(0, 3 if is_junction else 2)) if not (same_dir and blocked) else 0
        if turning and not same_dir:
            count = min(count, 1)
            d_in, d_ego = np.diff(lane.centerline[[0, -1]], axis=0)[0], np.diff(start.centerline[[0, -1]], axis=0)[0]
            if turn == "left" and np.dot(d_in, d_ego) < -0.7 * np.linalg.norm(d_in) * np.linalg.norm(d_ego):
                count = 0  # oncoming traffic would keep a left-turning ego waiting past the scene
        if not same_dir and blocked and info.get("ego_maneuver") == "nudge":
            count = 0
        for _ in range(count):
            ch = lane_chain(api, lane_id, rng)
            p = build_path(api, ch)
            cs = _first_connector_s(p)
            if cs is not None:
                s = max(cs - float(rng.uniform(5.0, 90.0)), 0.0)
            elif same_dir:
                s = s_ego + float(rng.uniform(-40.0, 60.0))
            else:
                s = float(rng.uniform(0.0, max(p.length - 60.0, 1.0)))
            if s < 0 or s > p.length - 15:
                continue
            v = float(rng.uniform(0.5, 1.0)) * float(p.speed_limit_at(s))
            if cs is not None:
                v = min(v, np.sqrt(2.0 * 1.8 * max(cs - s - 4.0, 0.0)))
            car = make_vehicle(new_id(), "traffic", p, s, v, rng)
            if placer.fits(car):
                agents.append(car)

    # --- cyclist on the right-most lane of the ego's direction -------------------------------------
    if rng.random() < 0.2 and not blocked:
        right = start
        while right.right_neighbor_id:
            right = api.get_lane(right.right_neighbor_id)
        p = build_path(api, lane_chain(api, right.id, rng, "right"))
        s = s_ego + float(rng.uniform(12.0, 45.0))
        if s < p.length - 30:
            bike = make_cyclist(new_id(), p, s, rng, lateral=-(lane_w / 2.0 - 0.6))
            if placer.fits(bike):
                agents.append(bike)

    # --- pedestrians: crossing ahead of the ego, walking the sidewalk, standing --------------------
    info["crossing_planned"] = False
    right_edge = right_edge_offset(api, start, lane_w)
    if rng.random() < ((0.25 if turning else 0.5) if is_junction else 0.3):
        ped = crossing_pedestrian(api, site, ego_path, s_now, conn_s, right_edge, lane_w, rng, new_id(), now_s,
                                  ego_speed=max(v_ego, 0.9 * limit))
        if ped is not None and placer.fits(ped):
            agents.append(ped)
            info["crossing_planned"] = True
    for _ in range(int(rng.integers(1, 6))):
        s0 = float(rng.uniform(max(s_ego - 40.0, 0.0), s_ego + 80.0))
        limit_s = conn_s - 10.0 if conn_s is not None else base_path.length - 5.0
        if s0 > limit_s:
            continue
        lateral = right_edge - 1.55 + float(rng.uniform(-0.6, 0.6))
        pts = offset_samples(base_path, np.linspace(max(s0 - 30, 0), min(s0 + 30, limit_s), 25), lateral)
        if rng.random() < 0.5:
            pts = pts[::-1]
        walk = walk_path(pts)
        speed = 0.0 if rng.random() < 0.2 else float(rng.uniform(0.9, 1.5))
        ped = make_pedestrian(new_id(), "sidewalk", walk, rng, speed=speed, s=float(walk.length / 2))
        if placer.fits(ped):
            agents.append(ped)

    if kind == "carpark":
        for slot in site["parking_slots"]:
            if rng.random() < 0.6:
                car = make_static(new_id(), "vehicle", "parked", slot, rng, size=(4.6, 1.9, 1.6))
                agents.append(car)
    if rng.random() < 0.2 and s_ego + 10.0 < (conn_s - 10.0 if conn_s is not None else base_path.length):
        # a sign or object at the kerb, before any junction
        s_o = min(s_ego + float(rng.uniform(10.0, 60.0)), conn_s - 10.0 if conn_s is not None else base_path.length)
        p = base_path.pose(s_o)
        lateral = right_edge - 0.9
        c = p[:2] + lateral * np.array([-np.sin(p[2]), np.cos(p[2])])
        obj = make_static(new_id(), "czone_sign" if rng.random() < 0.5 else "generic_object", "clutter", (*c, p[2]), rng)
        if placer.fits(obj):
            agents.append(obj)
    route_rbs = []
    for lane_id in chain:
        rb = api.get_lane(lane_id).roadblock_id
        if not route_rbs or route_rbs[-1] != rb:
            route_rbs.append(rb)
    return LogPlan(site, ego, agents, chain, route_rbs, info)


def EGO_GAP(rng, v: float) -> float:  # noqa: N802 - reads as a constant-like helper
    """Bumper-to-reference gap behind a leader: a 0.8-2 s headway plus a standstill margin."""
    return 7.0 + float(rng.uniform(0.8, 2.0)) * v
