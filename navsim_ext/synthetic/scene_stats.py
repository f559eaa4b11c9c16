"""Per-scene labels measured on the simulated log (not the plan): what makes perception matter in it."""
from __future__ import annotations

from typing import Dict, List

import numpy as np

from navsim_ext.maps.vector_map import RED
from navsim_ext.synthetic.scenario import LogPlan
from navsim_ext.synthetic.world import SimResult

LEAD_RANGE_M, LEAD_BRAKE_MPS2 = 50.0, -2.0
TURN_HEADING_RAD = 0.5


def _ego_s(plan: LogPlan, result: SimResult, steps: List[int]) -> np.ndarray:
    path = plan.ego.path
    s, _ = path.project(result.ego[steps, :2], 0.0, path.length)
    return s


def scene_flags(plan: LogPlan, result: SimResult, steps: List[int], current: int) -> Dict[str, object]:
    """Labels of one scene; ``steps`` are the simulation steps of its frames, ``current`` the index of t = 0.

    - lead_brakes: a vehicle ahead on the ego path (< 50 m) at t = 0 decelerates harder than 2 m/s^2 later on.
    - red_light_ahead: the next signal on the ego route (< 80 m) shows red at some future frame before the ego reaches it.
    - blocked_lane: a static obstacle blocks a route lane within 80 m ahead at t = 0.
    - crossing_pedestrian: a pedestrian is on the ego path (|lateral| < 2.5 m, 0-60 m ahead) at some future frame.
    - turn_left / turn_right: ego heading changes by more than 0.5 rad over the scene.
    """
    path = plan.ego.path
    ego_s = _ego_s(plan, result, steps)
    future = steps[current:]
    k0 = steps[current]
    s0 = ego_s[current]
    flags = {"lead_brakes": False, "red_light_ahead": False, "blocked_lane": False, "crossing_pedestrian": False}
    agents = result.agents
    if agents:
        s_a, lat_a = path.project(result.states[k0, :, :2], s0 - 5.0, s0 + 85.0)
        ahead = (s_a > s0) & (s_a - s0 < LEAD_RANGE_M) & (np.abs(lat_a) < 2.0)
        for j in np.where(ahead)[0]:
            a = agents[j]
            if a.name == "vehicle" and a.behaviour == "idm" and result.accels[k0:future[-1] + 1, j].min() < LEAD_BRAKE_MPS2:
                flags["lead_brakes"] = True
            if a.role == "blocker" and s_a[j] - s0 < 80.0:
                flags["blocked_lane"] = True
        for j, a in enumerate(agents):
            if a.role == "blocker":
                s_b, lat_b = path.project(result.states[k0, j:j + 1, :2], s0 - 5.0, s0 + 85.0)
                if 0 < s_b[0] - s0 < 80.0 and abs(lat_b[0]) < 3.5:
                    flags["blocked_lane"] = True
        peds = [j for j, a in enumerate(agents) if a.name == "pedestrian"]
        for k, sk in zip(future, ego_s[current:]):
            if not peds or flags["crossing_pedestrian"]:
                break
            s_p, lat_p = path.project(result.states[k, peds, :2], sk - 5.0, sk + 65.0)
            if np.any((s_p > sk) & (s_p - sk < 60.0) & (np.abs(lat_p) < 2.5)):
                flags["crossing_pedestrian"] = True
    for span in path.spans:
        if span.is_connector and span.light_id and 0 < span.s0 - s0 < 80.0:
            for k, sk in zip(future, ego_s[current:]):
                if sk < span.s0 and result.light_status[span.light_id][k] == RED:
                    flags["red_light_ahead"] = True
            break
    heading = np.unwrap(result.ego[steps, 2])
    dh = float(heading[-1] - heading[0])
    flags["turn_left"] = dh > TURN_HEADING_RAD
    flags["turn_right"] = dh < -TURN_HEADING_RAD
    speed = result.ego[steps[0]:steps[-1] + 1, 3]
    accel = result.ego[steps[0]:steps[-1] + 1, 4]
    flags["ego_stops"] = bool(speed[current * 5:].min() < 0.3)
    flags["ego_max_decel_mps2"] = round(float(-accel.min()), 3)
    flags["ego_max_jerk_mps3"] = round(float(np.abs(np.diff(accel)).max() / 0.1), 3) if len(accel) > 1 else 0.0
    flags["ego_max_lat_accel_mps2"] = round(float(np.max(np.abs(result.ego[steps[0]:steps[-1] + 1, 3] ** 2
                                                               * result.ego[steps[0]:steps[-1] + 1, 5]))), 3)
    return {k: (bool(v) if isinstance(v, (bool, np.bool_)) else v) for k, v in flags.items()}
