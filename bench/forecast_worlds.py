"""Hypothesis worlds for self-scoring: copies of a metric cache whose future holds only the objects of the current
frame, moved by a forecast instead of the log. Used by bench/reranker_ceilings.py to measure what a selector with
perfect perception of the present would pick under each forecast.

- :func:`frozen_world`: straight on along the current velocity (constant, braking, or standing still);
- :func:`path_world` (privileged): along the track each object really drives, with the same speed hypotheses -
  a perfect forecast of where the others go, none of when;
- :func:`lane_world`: along the true map's lanes (every branch at a fork), the same speed hypotheses - what a
  lane-following rule on the map forecasts from the present alone;
- :func:`perceived_cache`: the cache with its objects replaced by *perceived* ones (boxes and velocities a network
  predicts in the ego frame): the input of the other three for a selector that scores with its own perception.

Each takes a speed hypothesis (None: constant; 0.0: standing; a deceleration or a :class:`Brake` with a delay and a
floor) and optionally a (K,) mask of the objects it applies to - :func:`route_leads`, the vehicles ahead on the
ego's route, for "only the lead brakes"; the others keep their speed.

Every world keeps the red lights of the current frame and is scored without the human filter (scene type
synthetic). Shapes: T frames at 0.1 s, K objects, box corners FL, RL, RR, FR.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import List, Optional

import numpy as np

VEHICLE, BICYCLE = 0, 2  # TrackedObjectType values that keep to lanes


@dataclass(frozen=True)
class Brake:
    """A braking hypothesis: slow at ``deceleration`` (m/s^2) from ``delay`` s after the current frame down to
    ``floor`` x the current speed, then hold that speed. A plain float ``a`` anywhere here means Brake(a)."""

    deceleration: float
    delay: float = 0.0
    floor: float = 0.0


def _travelled(speed: np.ndarray, times: np.ndarray, deceleration) -> np.ndarray:
    """(T, K) distance covered at ``times`` from ``speed`` (K,): constant (None), not moving (0.0), or braking
    (a deceleration in m/s^2 to a stop, or a :class:`Brake`)."""
    if deceleration is None:
        return times[:, None] * speed[None]
    brake = deceleration if isinstance(deceleration, Brake) else Brake(float(deceleration))
    if brake.deceleration == 0.0:
        return np.zeros((len(times), len(speed)))
    floor = brake.floor * speed[None]  # (1, K)
    before = np.minimum(times, brake.delay)[:, None]  # (T, 1) at the current speed
    slowing = np.minimum(np.maximum(times[:, None] - brake.delay, 0.0), (speed[None] - floor) / brake.deceleration)
    after = np.maximum(times[:, None] - brake.delay - slowing, 0.0)  # (T, K) at the floor speed
    return speed[None] * (before + slowing) - 0.5 * brake.deceleration * slowing ** 2 + floor * after


def _deceleration_of(k: int, deceleration: Optional[float], braking: Optional[np.ndarray]) -> Optional[float]:
    """Object ``k``'s deceleration: ``deceleration`` for all, or only where the (K,) mask ``braking`` is set."""
    return deceleration if braking is None or braking[k] else None


def _box_headings(corners: np.ndarray) -> np.ndarray:
    """(...,) heading of (..., 4, 2) FL, RL, RR, FR box corners: from the rear edge's mid point to the front's."""
    axis = (corners[..., 0, :] + corners[..., 3, :] - corners[..., 1, :] - corners[..., 2, :]) / 2.0
    return np.arctan2(axis[..., 1], axis[..., 0])


def _along(points: np.ndarray, headings: np.ndarray, distance: np.ndarray, box0: np.ndarray,
           lateral: float = 0.0) -> np.ndarray:
    """(T, 4, 2) the frame-0 box ``box0`` (4, 2) driven ``distance`` (T,) metres along the polyline ``points``
    (P, 2) with unwrapped ``headings`` (P,) (straight on along the last one past its end), ``lateral`` metres to its
    left, turned by the heading change since the polyline's start."""
    from navsim_ext.maps.geometry import arc_length

    s = arc_length(points)
    keep = np.concatenate([[True], np.diff(s) > 1e-6])  # np.interp wants increasing arc lengths
    points, headings, s = points[keep], headings[keep], s[keep]
    on = np.minimum(distance, s[-1])
    heading = np.interp(on, s, headings)
    beyond = (distance - on)[:, None] * np.array([np.cos(headings[-1]), np.sin(headings[-1])])
    normal = np.stack([-np.sin(heading), np.cos(heading)], axis=1)
    centre = (np.stack([np.interp(on, s, points[:, 0]), np.interp(on, s, points[:, 1])], axis=1) + beyond
              + lateral * normal)
    turn = heading - headings[0]
    cos, sin = np.cos(turn)[:, None], np.sin(turn)[:, None]
    local = box0 - box0.mean(axis=0)
    return centre[:, None] + np.stack([cos * local[:, 0] - sin * local[:, 1],
                                       sin * local[:, 0] + cos * local[:, 1]], axis=-1)


def frozen_world(cache, deceleration: Optional[float], braking: Optional[np.ndarray] = None):
    """A copy of ``cache`` whose future holds only the objects of frame 0, each moving along its current velocity
    (from its first 0.1 s) and slowing at ``deceleration`` to a stop (None: never; 0.0 stands for not moving at
    all), with the red lights of frame 0, scored without the human filter. ``braking`` (K,) bool: only those
    objects slow down, the others keep their speed."""
    world = copy.copy(cache)
    present0, corners0 = cache.object_present[0], cache.object_corners[0]
    velocity = np.zeros((len(present0), 2))
    both = present0 & cache.object_present[1]
    if deceleration != 0.0:
        velocity[both] = (cache.object_corners[1][both].mean(axis=1) - corners0[both].mean(axis=1)) / 0.1
    speed = np.linalg.norm(velocity, axis=-1)  # (K,)
    times = np.arange(cache.num_frames) * 0.1
    distance = _travelled(speed, times, deceleration)  # (T, K)
    if braking is not None and deceleration != 0.0:
        distance = np.where(braking[None], distance, _travelled(speed, times, None))
    direction = np.divide(velocity, speed[:, None], out=np.zeros_like(velocity), where=speed[:, None] > 0)
    shift = distance[..., None] * direction[None]  # (T, K, 2)
    moved = corners0[None] + shift[:, :, None, :]
    world.object_corners = np.where(present0[None, :, None, None], moved, np.nan)
    world.object_present = np.repeat(present0[None], cache.num_frames, axis=0)
    world.red_light_active = np.repeat(cache.red_light_active[:1], cache.num_frames, axis=0)
    world.scene_type, world._derived = 1, {}
    return world


def path_world(cache, deceleration: Optional[float], braking: Optional[np.ndarray] = None):
    """:func:`frozen_world` with every frame-0 object moved along its own logged centre track instead of a straight
    line (straight on along its last heading past the track's end), covering the distance its current speed
    (from the first 0.1 s) and ``deceleration`` give (``braking``: as in :func:`frozen_world`), its heading
    following the track's box headings."""
    world = frozen_world(cache, 0.0)
    times = np.arange(cache.num_frames) * 0.1
    for k in np.flatnonzero(cache.object_present[0]):
        absent = np.flatnonzero(~cache.object_present[:, k])
        frames = int(absent[0]) if len(absent) else cache.num_frames  # the track's first contiguous run
        box = cache.object_corners[:frames, k]  # (F, 4, 2)
        centres = box.mean(axis=1)
        speed = np.linalg.norm(centres[1] - centres[0]) / 0.1 if frames > 1 else 0.0
        d = _travelled(np.array([speed]), times, _deceleration_of(k, deceleration, braking))[:, 0]  # (T,)
        world.object_corners[:, k] = _along(centres, np.unwrap(_box_headings(box)), d, box[0])
    return world


def _branches(api, lane, s0: float, need: float, max_branches: int) -> List[np.ndarray]:
    """Centre-line polylines from arc length ``s0`` of ``lane`` on through its successors until each is ``need``
    metres long or the map ends; every successor at a fork opens a branch (at most ``max_branches``)."""
    from navsim_ext.maps.geometry import arc_length

    s = arc_length(lane.centerline)
    start = np.interp(s0, s, np.arange(len(s)))  # fractional vertex index of the projection
    first = int(np.floor(start))
    head = lane.centerline[first] + (start - first) * (lane.centerline[min(first + 1, len(s) - 1)]
                                                       - lane.centerline[first])
    open_ = [(np.vstack([head, lane.centerline[first + 1:]]), lane.id)]
    done = []
    while open_:
        points, last = open_.pop(0)
        length = float(np.sum(np.linalg.norm(np.diff(points, axis=0), axis=1)))
        successors = api.get_lane(last).successor_ids
        if length >= need or not successors or len(done) + len(open_) >= max_branches:
            done.append(points)
            continue
        for j, nxt in enumerate(successors):
            if j and len(done) + len(open_) + 1 >= max_branches:
                break
            open_.append((np.vstack([points, api.get_lane(nxt).centerline[1:]]), nxt))
    return done


def lane_world(cache, api, deceleration: Optional[float], braking: Optional[np.ndarray] = None,
               max_branches: int = 4, max_lateral: float = 2.0, min_speed: float = 0.5):
    """:func:`frozen_world` with every moving vehicle and cyclist of frame 0 that matches a lane of ``api`` (a
    :class:`~navsim_ext.maps.queries.VectorMapAPI`; lateral offset below ``max_lateral`` m, heading within ~20 deg)
    driven along that lane's centre line and its successors instead of straight on, keeping its lateral offset;
    at a fork one copy of the object per branch (tokens ``<token>#<branch>``), so a candidate must clear them all.
    Pedestrians, static objects and unmatched vehicles keep the frozen world's straight line. ``braking``: as in
    :func:`frozen_world`."""
    from navsim_ext.maps.geometry import headings as polyline_headings, project

    world = frozen_world(cache, deceleration, braking)
    times = np.arange(cache.num_frames) * 0.1
    present0, corners0 = cache.object_present[0], cache.object_corners[0]
    both = present0 & cache.object_present[1]
    extra = {"corners": [], "index": [], "tokens": []}
    for k in np.flatnonzero(both & np.isin(cache.object_types, (VEHICLE, BICYCLE)) & cache.object_is_agent):
        centre0 = corners0[k].mean(axis=0)
        speed = float(np.linalg.norm(cache.object_corners[1, k].mean(axis=0) - centre0) / 0.1)
        pose = (centre0[0], centre0[1], float(_box_headings(corners0[k])))
        lane, cost = api.nearest_lane(pose, radius=max_lateral + 1.0, heading_weight=5.0)
        if speed < min_speed or lane is None or cost > max_lateral + 5.0 * 0.35:
            continue
        s0, lateral = project(lane.centerline, centre0[None])
        d = _travelled(np.array([speed]), times, _deceleration_of(k, deceleration, braking))[:, 0]  # (T,)
        for b, points in enumerate(_branches(api, lane, float(s0[0]), float(d[-1]) + 1.0, max_branches)):
            points = points[np.concatenate([[True], np.linalg.norm(np.diff(points, axis=0), axis=1) > 1e-6])]
            if len(points) < 2:  # tangents of distinct vertices only: a repeated joint has no direction
                break
            box = _along(points, np.unwrap(polyline_headings(points)), d, corners0[k], float(lateral[0]))
            box[0] = corners0[k]  # the present stays exactly as perceived
            if b == 0:
                world.object_corners[:, k] = box
            else:
                extra["corners"].append(box)
                extra["index"].append(k)
                extra["tokens"].append(f"{cache.object_tokens[k]}#{b}")
    if extra["index"]:
        index = np.array(extra["index"])
        world.object_corners = np.concatenate([world.object_corners, np.stack(extra["corners"], axis=1)], axis=1)
        world.object_present = np.concatenate([world.object_present, world.object_present[:, index]], axis=1)
        world.object_tokens = list(cache.object_tokens) + extra["tokens"]
        for name in ("object_types", "object_is_agent", "object_first_speed", "object_first_seen_us"):
            setattr(world, name, np.concatenate([getattr(cache, name), getattr(cache, name)[index]]))
    return world


def route_leads(cache, max_lateral: float = 2.0, max_heading: float = np.pi / 4,
                line: Optional[np.ndarray] = None) -> np.ndarray:
    """(K,) bool: the vehicles and cyclists of frame 0 ahead of the ego on its route - centre within
    ``max_lateral`` m of the route centre line, ahead of the ego's own projection, heading within ``max_heading``
    of the line's: the objects that may brake in front of it. ``line`` (N, 3) global x, y, heading: another path
    than the map's route centre line (e.g. the ego's own planned one, for a selector without the map)."""
    from navsim_ext.maps.geometry import arc_length, project

    present0 = cache.object_present[0]
    out = np.zeros(len(present0), dtype=bool)
    line = cache.centerline if line is None else line
    candidates = np.flatnonzero(present0 & np.isin(cache.object_types, (VEHICLE, BICYCLE)) & cache.object_is_agent)
    if not len(candidates) or len(line) < 2:
        return out
    s_line = arc_length(line[:, :2])
    s_ego, _ = project(line[:, :2], cache.ego_state[None, :2], s_line)
    box = cache.object_corners[0, candidates]  # (M, 4, 2)
    s, lateral = project(line[:, :2], box.mean(axis=1), s_line)
    error = _box_headings(box) - np.interp(s, s_line, np.unwrap(line[:, 2]))
    aligned = np.abs((error + np.pi) % (2 * np.pi) - np.pi) < max_heading
    out[candidates] = (np.abs(lateral) < max_lateral) & (s > s_ego[0]) & aligned
    return out


def perceived_cache(cache, states: np.ndarray, velocities: np.ndarray):
    """A copy of ``cache`` whose objects are perceived ones instead of the log's: ``states`` (M, 5) x, y, heading,
    length, width and ``velocities`` (M, 2) m/s, both in the ego rear-axle frame of frame 0 (PIE's agent and dense
    heads' layout), every one a vehicle agent. Frame 0 holds the boxes, frame 1 the same boxes 0.1 s on at their
    velocity - all that :func:`frozen_world` / :func:`path_world` / :func:`lane_world` read of a track; later frames
    are absent, so score one of those worlds, not this cache."""
    from navsim_ext.common.se2 import relative_to_absolute_poses
    from navsim_ext.maps.geometry import box_corners

    states = np.asarray(states, dtype=np.float64).reshape(-1, 5)
    velocities = np.asarray(velocities, dtype=np.float64).reshape(-1, 2)
    if len(states) != len(velocities):
        raise ValueError(f"perceived_cache: {len(states)} boxes but {len(velocities)} velocities")
    pose = relative_to_absolute_poses(cache.ego_state[:3], states[:, :3])  # (M, 3) global
    corners = box_corners(pose[:, 0], pose[:, 1], pose[:, 2], states[:, 3], states[:, 4])  # (M, 4, 2)
    # a velocity is a vector: turned by the ego heading, not moved
    velocity = relative_to_absolute_poses(np.r_[0.0, 0.0, cache.ego_state[2]],
                                          np.column_stack([velocities, np.zeros(len(velocities))]))[:, :2]
    m, frames = len(states), cache.num_frames
    world = copy.copy(cache)
    world.object_corners = np.full((frames, m, 4, 2), np.nan)
    world.object_corners[0] = corners
    world.object_corners[1] = corners + 0.1 * velocity[:, None]
    world.object_present = np.zeros((frames, m), dtype=bool)
    world.object_present[:2] = True
    world.object_tokens = [f"perceived_{i}" for i in range(m)]
    world.object_types = np.full(m, VEHICLE)
    world.object_is_agent = np.ones(m, dtype=bool)
    world.object_first_speed = np.linalg.norm(velocity, axis=-1)
    world.object_first_seen_us = np.full(m, cache.t0_us, dtype=np.int64)
    world.collided_track_ids, world._derived = [], {}
    return world
