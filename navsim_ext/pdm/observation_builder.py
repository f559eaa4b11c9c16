"""Observation arrays of a metric cache from a Scene: 10 Hz tracks and red-light polygons (NAVSIM metric caching).

* ``interpolate_tracks`` — ``MetricCacheProcessor._interpolate_gt_observation``: the 2 Hz annotation boxes of
  t = 0 … 4 s go to the global frame, every track is interpolated linearly in (x, y, unwrapped heading, vx, vy)
  at 10 Hz; a track exists only inside its observed time span, a track seen once is held in every frame.
* ``red_light_frames`` — ``_interpolate_traffic_light_status`` + ``PDMObservation._get_traffic_light_geometries``:
  each 2 Hz light status repeated for its five 10 Hz steps; a red light on a route lane connector becomes the
  obstacle polygon ``red_light_<lane connector id>``.
* ``forecast_tracks`` — ``PDMObservation.update`` as PDM-Closed sees the world: the current boxes, agents moved at
  constant speed along their heading (5 Hz, held in between), static objects held.
"""
from __future__ import annotations

from typing import Dict, List, Sequence, Tuple

import numpy as np

from navsim_ext.common.se2 import normalize_angle
from navsim_ext.pdm.official_convert import box_corners

TRACKED_OBJECT_TYPES = {"vehicle": 0, "pedestrian": 1, "bicycle": 2, "traffic_cone": 3, "barrier": 4,
                        "czone_sign": 5, "generic_object": 6}
AGENT_TYPES = (0, 1, 2)  # nuPlan AGENT_TYPES: vehicle, pedestrian, bicycle
DT = 0.1
OBSERVATION_SAMPLE_RES = 2  # PDMObservation's default observation_sample_res: PDM-Closed's forecast at 5 Hz
MAX_DYNAMIC_OBJECTS = {0: 50, 1: 25, 2: 10}  # PDMObjectManager: nearest vehicles, pedestrians, bicycles kept
MAX_STATIC_OBJECTS = 50


def _global_boxes(ego_pose: np.ndarray, boxes: np.ndarray, velocities: np.ndarray) -> np.ndarray:
    """Ego-frame boxes (n, 7) and velocities (n, >=2) of a frame at ``ego_pose`` -> (n, 5) global x, y, heading, vx, vy."""
    x0, y0, h0 = (float(v) for v in ego_pose)
    c, s = np.cos(h0), np.sin(h0)
    out = np.zeros((len(boxes), 5), dtype=np.float64)
    out[:, 0] = x0 + c * boxes[:, 0] - s * boxes[:, 1]
    out[:, 1] = y0 + s * boxes[:, 0] + c * boxes[:, 1]
    out[:, 2] = h0 + boxes[:, 6]
    out[:, 3] = c * velocities[:, 0] - s * velocities[:, 1]
    out[:, 4] = s * velocities[:, 0] + c * velocities[:, 1]
    return out


def track_observations(frames: Sequence, frame_interval_s: float = 0.5) -> Dict[str, dict]:
    """{track token: {type, length, width, first_us, samples (m, 6) = t, x, y, heading, vx, vy}} in first-seen order.

    ``frames`` start at t0; frame i is taken at the nominal time ``i * frame_interval_s`` (as NAVSIM does, not from
    the possibly jittered log time stamps).
    """
    tracks: Dict[str, dict] = {}
    for index, frame in enumerate(frames):
        ann = frame.annotations
        if ann is None or len(ann.boxes) == 0:
            continue
        boxes = np.asarray(ann.boxes, dtype=np.float64).reshape(-1, 7)
        velocities = np.asarray(ann.velocity_3d, dtype=np.float64).reshape(-1, 3)
        states = _global_boxes(np.asarray(frame.ego_status.ego_pose, dtype=np.float64), boxes, velocities)
        time_s = index * frame_interval_s
        for k, token in enumerate(ann.track_tokens):
            name = str(ann.names[k])
            if name not in TRACKED_OBJECT_TYPES:
                raise ValueError(f"frame {frame.token}: unknown object class {name!r} (track {token})")
            type_id = TRACKED_OBJECT_TYPES[name]
            sample = np.r_[time_s, states[k, :3], states[k, 3:5] if type_id in AGENT_TYPES else (0.0, 0.0)]
            if token not in tracks:
                tracks[token] = {"type": type_id, "length": float(boxes[k, 3]), "width": float(boxes[k, 4]),
                                 "first_us": int(frame.timestamp), "samples": []}
            tracks[token]["samples"].append(sample)
    for track in tracks.values():
        track["samples"] = np.stack(track["samples"])
    return tracks


def interpolate_tracks(tracks: Dict[str, dict], num_frames: int = 41, dt: float = DT) -> Dict[str, np.ndarray]:
    """Dense (T, K) observation arrays in the field layout of ``navsim_ext.pdm.cache.MetricCache``."""
    times = np.arange(num_frames) * dt
    k = len(tracks)
    present = np.zeros((num_frames, k), dtype=bool)
    corners = np.full((num_frames, k, 4, 2), np.nan, dtype=np.float64)
    speed = np.zeros(k, dtype=np.float64)
    for j, track in enumerate(tracks.values()):
        samples = track["samples"]
        first = samples[0]
        speed[j] = float(np.hypot(first[4], first[5])) if track["type"] in AGENT_TYPES else 0.0
        if len(samples) == 1 or samples[0, 0] == samples[-1, 0]:
            present[:, j] = True  # seen once: the initial detection is held in every frame
            corners[:, j] = box_corners(first[1], first[2], first[3], track["length"], track["width"])
            continue
        heading = np.unwrap(samples[:, 3])
        for t_index, t in enumerate(times):
            # NAVSIM's interp1d is only asked inside the span; times are rounded like its float grid
            if samples[0, 0] - 1e-9 <= t <= samples[-1, 0] + 1e-9:
                x = np.interp(t, samples[:, 0], samples[:, 1])
                y = np.interp(t, samples[:, 0], samples[:, 2])
                h = np.arctan2(np.sin(np.interp(t, samples[:, 0], heading)), np.cos(np.interp(t, samples[:, 0], heading)))
                present[t_index, j] = True
                corners[t_index, j] = box_corners(x, y, h, track["length"], track["width"])
    return {
        "object_tokens": list(tracks),
        "object_types": np.array([t["type"] for t in tracks.values()], dtype=np.int64),
        "object_is_agent": np.array([t["type"] in AGENT_TYPES for t in tracks.values()], dtype=bool),
        "object_first_speed": speed,
        "object_first_seen_us": np.array([t["first_us"] for t in tracks.values()], dtype=np.int64),
        "object_present": present,
        "object_corners": corners,
    }


def forecast_tracks(tracks: Dict[str, dict], num_frames: int, dt: float = DT,
                   sample_res: int = OBSERVATION_SAMPLE_RES) -> Dict[str, np.ndarray]:
    """PDM-Closed's world model (``PDMObservation.update`` + ``PDMObjectManager``): tracks present at t = 0 only.

    An agent moves at its speed ``|v|`` along its own heading (the reversed heading when its velocity points
    backwards), not along the velocity vector; static objects are held. The boxes are computed every
    ``sample_res`` steps and held in between (frame t shows time ``sample_res * (t // sample_res) * dt``), as
    PDM-Closed's observation does. Select the objects first with :func:`pdm_nearest_tracks`.
    """
    current = {token: t for token, t in tracks.items() if abs(t["samples"][0, 0]) < 1e-9}
    k = len(current)
    corners = np.full((num_frames, k, 4, 2), np.nan, dtype=np.float64)
    held_times = (np.arange(num_frames) // sample_res) * sample_res * dt
    for j, track in enumerate(current.values()):
        first = track["samples"][0]
        base = box_corners(first[1], first[2], first[3], track["length"], track["width"])
        corners[:, j] = base[None] + held_times[:, None, None] * pdm_forecast_velocity(track)[None, None, :]
    arrays = interpolate_tracks(current, 1, dt) if k else interpolate_tracks({}, 1, dt)
    arrays["object_present"] = np.ones((num_frames, k), dtype=bool)
    arrays["object_corners"] = corners
    return arrays


def pdm_nearest_tracks(tracks: Dict[str, dict], center_xy: np.ndarray) -> Dict[str, dict]:
    """The tracks present at t = 0 that PDM-Closed keeps (``PDMObjectManager.get_nearest_objects``): the nearest
    ``MAX_STATIC_OBJECTS`` static objects, then per agent class the nearest ``MAX_DYNAMIC_OBJECTS[class]``, by
    box-centre distance to ``center_xy`` (the ego's box centre), in that order."""
    current = [(token, t) for token, t in tracks.items() if abs(t["samples"][0, 0]) < 1e-9]

    def nearest(items, limit):
        distance = [float(np.hypot(*(t["samples"][0, 1:3] - center_xy))) for _, t in items]
        return [items[i] for i in np.argsort(distance, kind="stable")[:limit]]

    kept = nearest([(k, t) for k, t in current if t["type"] not in AGENT_TYPES], MAX_STATIC_OBJECTS)
    for type_id, limit in MAX_DYNAMIC_OBJECTS.items():
        kept += nearest([(k, t) for k, t in current if t["type"] == type_id], limit)
    return dict(kept)


def pdm_forecast_velocity(track: dict) -> np.ndarray:
    """Global (vx, vy) PDM-Closed moves a track with: speed along the heading, or against it when the velocity
    points more than 90 degrees away from the heading (``PDMObjectManager.add_object``); 0 for static types."""
    if track["type"] not in AGENT_TYPES:
        return np.zeros(2)
    _, _, _, heading, vx, vy = track["samples"][0]
    speed = float(np.hypot(vx, vy))
    forward = abs(normalize_angle(heading - np.arctan2(vy, vx))) < np.pi / 2
    direction = heading if forward else heading + np.pi
    return speed * np.array([np.cos(direction), np.sin(direction)])


def red_light_frames(
    frames: Sequence, map_api, route_lane_ids: Sequence[str], num_frames: int = 41, steps_per_frame: int = 5
) -> Tuple[List[str], np.ndarray, np.ndarray]:
    """Red lights on route lane connectors: tokens (R,), polygons (R,), active (T, R) bool."""
    on_route = set(route_lane_ids)
    tokens: Dict[str, int] = {}
    polygons: List = []
    active_rows: List[List[int]] = []
    for frame in frames:
        reds = []
        for connector_id, is_red in frame.traffic_lights:
            connector_id = str(connector_id)
            if not is_red or connector_id not in on_route:
                continue
            token = f"red_light_{connector_id}"
            if token not in tokens:
                tokens[token] = len(polygons)
                polygons.append(map_api.polygon(map_api.get_lane(connector_id)))
            reds.append(tokens[token])
        active_rows.extend([reds] * steps_per_frame)
    active = np.zeros((num_frames, len(polygons)), dtype=bool)
    for t_index, reds in enumerate(active_rows[:num_frames]):
        active[t_index, reds] = True
    return list(tokens), np.array(polygons + [None], dtype=object)[:-1], active
