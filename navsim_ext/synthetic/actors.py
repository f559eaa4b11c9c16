"""Road-user catalogue: realistic box sizes, speeds and colours per class, and the ego (Pacifica) geometry."""
from __future__ import annotations

import numpy as np

from navsim_ext.synthetic.traffic import Agent

# nuPlan Pacifica (navsim-interface.md §10): rear axle -> front 4.049 m, -> rear 1.127 m
EGO_LENGTH, EGO_WIDTH, EGO_HEIGHT = 5.176, 2.297, 1.777
EGO_FRONT, EGO_REAR = 4.049, 1.127
EGO_REAR_AXLE_TO_CENTER = (EGO_FRONT - EGO_REAR) / 2.0  # 1.461

VEHICLE_COLORS = (  # BGR
    (200, 200, 200), (40, 40, 40), (30, 30, 160), (160, 70, 30), (235, 235, 235), (60, 110, 60),
    (20, 130, 200), (120, 120, 120), (90, 40, 110), (150, 150, 40))


def vehicle_size(rng: np.random.Generator):
    """(length, width, height): 85 % cars / SUVs / vans, 15 % trucks and buses."""
    if rng.random() < 0.15:
        return float(rng.uniform(7.5, 11.5)), float(rng.uniform(2.4, 2.6)), float(rng.uniform(2.8, 3.4))
    length = float(rng.uniform(4.2, 5.3))
    return length, float(rng.uniform(1.75, 2.05)), float(rng.uniform(1.45, 1.9))


def make_vehicle(track_id: int, role: str, path, s: float, v: float, rng: np.random.Generator, **kw) -> Agent:
    length, width, height = kw.pop("size", None) or vehicle_size(rng)
    return Agent(track_id, "vehicle", length, width, height, "idm", role, path=path, s=s, v=v,
                 desired_factor=float(rng.uniform(0.85, 1.05)), headway=float(rng.uniform(1.2, 1.8)),
                 a_max=float(rng.uniform(1.2, 2.0)), color=int(rng.integers(len(VEHICLE_COLORS))), **kw)


def make_cyclist(track_id: int, path, s: float, rng: np.random.Generator, lateral: float) -> Agent:
    v = float(rng.uniform(3.5, 6.0))
    agent = Agent(track_id, "bicycle", float(rng.uniform(1.7, 1.9)), 0.7, 1.7, "idm", "cyclist", path=path, s=s,
                  v=v, lateral=lateral, a_max=1.0, min_gap=1.5, color=int(rng.integers(len(VEHICLE_COLORS))))
    agent.desired_factor = min(1.0, v / max(float(path.speed_limit_at(s)), 0.1))
    return agent


def make_pedestrian(track_id: int, role: str, path, rng: np.random.Generator, start_time: float = 0.0,
                    speed: float = None, s: float = 0.0) -> Agent:
    speed = float(rng.uniform(1.0, 1.6)) if speed is None else speed
    return Agent(track_id, "pedestrian", float(rng.uniform(0.5, 0.8)), float(rng.uniform(0.5, 0.8)),
                 float(rng.uniform(1.55, 1.9)), "walk" if speed > 0 else "static", role, path=path, s=s,
                 desired_factor=speed, start_time=start_time, color=int(rng.integers(len(VEHICLE_COLORS))))


def make_static(track_id: int, name: str, role: str, pose, rng: np.random.Generator, size=None) -> Agent:
    sizes = {"traffic_cone": (0.4, 0.4, 0.75), "barrier": (float(rng.uniform(1.5, 2.5)), 0.5, 1.0),
             "generic_object": (0.8, 0.8, 0.9), "czone_sign": (0.6, 0.3, 1.4)}
    length, width, height = size or sizes.get(name) or vehicle_size(rng)
    return Agent(track_id, name, length, width, height, "static", role,
                 pose=(float(pose[0]), float(pose[1]), float(pose[2])), color=int(rng.integers(len(VEHICLE_COLORS))))


def make_ego(path, s: float, v: float) -> Agent:
    return Agent(0, "ego", EGO_LENGTH, EGO_WIDTH, EGO_HEIGHT, "idm", "ego", path=path, s=s, v=v,
                 front=EGO_FRONT, rear=EGO_REAR, headway=1.5, min_gap=2.5, a_max=1.5, b_comf=2.5,
                 jerk_limit=2.5, is_ego=True)
