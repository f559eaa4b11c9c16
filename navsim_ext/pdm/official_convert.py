"""Official NAVSIM metric-cache object graph (stand-ins from :mod:`official_reader`) -> arrays of :class:`MetricCache`.

Mirrors how the official scorer reads each field: rear-axle poses via nuPlan's ``CarFootprint.rear_axle``
(centre moved back by ``rear_axle_to_center``), box polygons via ``OrientedBox.geometry`` (cached polygon if pickled,
else FL, RL, RR, FR corners), v2 observation rebuilt from ``_detections_tracks`` + ``_occupancy_maps_tl`` as
``PDMObservation.update_detections_tracks`` does, v1 observation from ``_occupancy_maps`` + ``_unique_objects``.
"""
from __future__ import annotations

import math
from typing import Any, Dict, List, Optional, Tuple

import numpy as np

from navsim_ext.pdm.official_reader import StandIn, stand_in

_HALF_PI = math.pi / 2.0


class CacheFormatError(ValueError):
    """The metric-cache object graph does not have the expected structure."""


def _req(obj: Any, attr: str, where: str) -> Any:
    try:
        return getattr(obj, attr)
    except AttributeError:
        raise CacheFormatError(f"{where}: missing attribute '{attr}' on {type(obj).__name__}") from None


def _f(value: Any) -> float:
    return float(value)


def rear_axle_of_footprint(footprint: Any, where: str) -> Tuple[float, float, float]:
    """nuPlan ``CarFootprint.rear_axle``: the cached StateSE2 if pickled, else centre - d * (cos h, sin h)."""
    cached = vars(footprint).get("rear_axle")
    if cached is not None:
        return _f(cached.x), _f(cached.y), _f(cached.heading)
    center = _req(footprint, "_center", where)
    vehicle = _req(footprint, "_vehicle_parameters", where)
    distance = -float(vehicle.length / 2.0 - vehicle.rear_length)
    heading = _f(center.heading)
    return _f(center.x) + distance * math.cos(heading), _f(center.y) + distance * math.sin(heading), heading


def _vector(vec: Any) -> Tuple[float, float]:
    array = vars(vec).get("_array")
    if array is not None:
        return float(array[0]), float(array[1])
    return _f(vec._x), _f(vec._y)


def ego_state_array(ego: Any, where: str) -> np.ndarray:
    """EgoState stand-in -> (11,) StateIndex row (``ego_state_to_state_array``)."""
    dyn = _req(ego, "_dynamic_car_state", where)
    x, y, heading = rear_axle_of_footprint(_req(ego, "_car_footprint", where), where)
    vx, vy = _vector(dyn._rear_axle_velocity_2d)
    ax, ay = _vector(dyn._rear_axle_acceleration_2d)
    return np.array([x, y, heading, vx, vy, ax, ay, _f(ego._tire_steering_angle), _f(dyn._tire_steering_rate),
                     _f(dyn._angular_velocity), _f(dyn._angular_acceleration)], dtype=np.float64)


def box_corners(center_x: float, center_y: float, heading: float, length: float, width: float) -> np.ndarray:
    """nuPlan ``OrientedBox.all_corners`` (FL, RL, RR, FR), same float expression order. Returns (4, 2)."""
    half_l, half_w = length / 2.0, width / 2.0
    out = np.empty((4, 2), dtype=np.float64)
    for row, (lon, lat) in enumerate(((half_l, half_w), (-half_l, half_w), (-half_l, -half_w), (half_l, -half_w))):
        out[row, 0] = center_x + (lat * math.cos(heading + _HALF_PI)) + (lon * math.cos(heading))
        out[row, 1] = center_y + (lat * math.sin(heading + _HALF_PI)) + (lon * math.sin(heading))
    return out


def oriented_box_corners(box: Any) -> np.ndarray:
    """Corners (4, 2) of ``OrientedBox.geometry``: the pickled polygon if cached, else rebuilt from the box."""
    geometry = vars(box).get("geometry")
    if geometry is not None:
        return np.asarray(geometry.exterior.coords, dtype=np.float64)[:4]
    c = box._center
    return box_corners(_f(c.x), _f(c.y), _f(c.heading), _f(box._length), _f(box._width))


def _trajectory_arrays(traj: Any, where: str) -> Tuple[np.ndarray, np.ndarray]:
    states = _req(traj, "trajectory", where)
    times = np.array([int(s._time_point.time_us) for s in states], dtype=np.int64)
    rows = np.stack([ego_state_array(s, where) for s in states])
    return times, rows


class _ObjectTable:
    """Collects per-track first-seen attributes and per-frame corners into dense (T, K) arrays."""

    def __init__(self, num_frames: int):
        self.num_frames = num_frames
        self.index: Dict[str, int] = {}
        self.types: List[int] = []
        self.is_agent: List[bool] = []
        self.speed: List[float] = []
        self.first_seen_us: List[int] = []
        self.frames: List[Tuple[int, int, np.ndarray]] = []

    def first_seen(self, token: str, obj: Any) -> int:
        if token not in self.index:
            self.index[token] = len(self.types)
            self.types.append(int(obj._tracked_object_type))
            is_agent = type(obj) is stand_in("nuplan.common.actor_state.agent.Agent")
            self.is_agent.append(is_agent)
            self.speed.append(float(np.hypot(*_vector(obj._velocity))) if is_agent else 0.0)
            self.first_seen_us.append(int(obj._metadata.timestamp_us))
        return self.index[token]

    def arrays(self) -> Dict[str, Any]:
        k = len(self.types)
        present = np.zeros((self.num_frames, k), dtype=bool)
        corners = np.full((self.num_frames, k, 4, 2), np.nan, dtype=np.float64)
        for frame, idx, c in self.frames:
            present[frame, idx] = True
            corners[frame, idx] = c
        return dict(object_tokens=list(self.index), object_types=np.array(self.types, dtype=np.int64),
                    object_is_agent=np.array(self.is_agent, dtype=bool),
                    object_first_speed=np.array(self.speed, dtype=np.float64),
                    object_first_seen_us=np.array(self.first_seen_us, dtype=np.int64),
                    object_present=present, object_corners=corners)


def _observation_v2(obs: Any, where: str) -> Dict[str, Any]:
    frames = _req(obs, "_detections_tracks", where)
    table = _ObjectTable(len(frames))
    for k, det in enumerate(frames):
        for obj in det.tracked_objects.tracked_objects:
            idx = table.first_seen(obj._metadata.track_token, obj)
            table.frames.append((k, idx, oriented_box_corners(obj._box)))
    out = table.arrays()
    tl_frames = vars(obs).get("_occupancy_maps_tl") or [([], [])] * len(frames)
    if len(tl_frames) < len(frames):
        raise CacheFormatError(f"{where}: {len(tl_frames)} traffic-light frames for {len(frames)} detection frames")
    tokens: Dict[str, int] = {}
    polygons: List[Any] = []
    active: List[Tuple[int, int]] = []
    for k, (tl_tokens, tl_polygons) in enumerate(tl_frames[: len(frames)]):
        for token, polygon in zip(tl_tokens, tl_polygons):
            if token not in tokens:
                tokens[token] = len(polygons)
                polygons.append(polygon)
            active.append((k, tokens[token]))
    red = np.zeros((len(frames), len(polygons)), dtype=bool)
    for k, r in active:
        red[k, r] = True
    out.update(red_light_tokens=list(tokens), red_light_polygons=np.array(polygons + [None], dtype=object)[:-1],
               red_light_active=red)
    return out


def _observation_v1(obs: Any, where: str) -> Dict[str, Any]:
    maps = _req(obs, "_occupancy_maps", where)
    unique = _req(obs, "_unique_objects", where)
    table = _ObjectTable(len(maps))
    for k, occupancy in enumerate(maps):
        for token, polygon in zip(occupancy.tokens, occupancy.geometries):
            if token not in unique:
                raise CacheFormatError(f"{where}: observation token '{token}' missing from _unique_objects")
            idx = table.first_seen(token, unique[token])
            table.frames.append((k, idx, np.asarray(polygon.exterior.coords, dtype=np.float64)[:4]))
    out = table.arrays()
    out.update(red_light_tokens=[], red_light_polygons=np.empty(0, dtype=object),
               red_light_active=np.zeros((len(maps), 0), dtype=bool))
    return out


def _check_time_indices(obs: Any, where: str) -> None:
    """The scorer reads frame k as occupancy map k; navsim caches use an identity ``_global_to_local_idcs``."""
    idcs = list(vars(obs).get("_global_to_local_idcs", []))
    if idcs and idcs != list(range(len(idcs))):
        raise CacheFormatError(f"{where}: observation with _observation_sample_res != 1 (non-identity "
                               f"_global_to_local_idcs) is not supported")


def current_tracks(obj: Any, source: str = "<metric cache>") -> Dict[str, dict]:
    """The objects an official v2 cache saw at t0 (``current_tracked_objects``) as
    ``observation_builder.track_observations`` tracks: ``{token: {type, length, width, first_us, samples (1, 6) =
    0, x, y, heading, vx, vy}}`` (box centre, global; velocity 0 for static objects) - what PDM-Closed planned on."""
    frames = _req(obj, "current_tracked_objects", source)
    if len(frames) != 1:
        raise CacheFormatError(f"{source}: expected one current DetectionsTracks, found {len(frames)}")
    tracks: Dict[str, dict] = {}
    for item in frames[0].tracked_objects.tracked_objects:
        box, center = item._box, item._box._center
        velocity = vars(item).get("_velocity")
        vx, vy = (_f(velocity._x), _f(velocity._y)) if velocity is not None else (0.0, 0.0)
        tracks[str(item._metadata.track_token)] = {
            "type": int(item._tracked_object_type), "length": _f(box._length), "width": _f(box._width),
            "first_us": int(item._metadata.timestamp_us),
            "samples": np.array([[0.0, _f(center.x), _f(center.y), _f(center.heading), vx, vy]])}
    return tracks


def convert_official(obj: Any, source: str = "<metric cache>") -> Dict[str, Any]:
    """Stand-in ``MetricCache`` (v2 or v1.1) -> keyword arguments of :class:`navsim_ext.pdm.cache.MetricCache`."""
    if not isinstance(obj, StandIn):
        raise CacheFormatError(f"{source}: not an official metric cache object ({type(obj).__name__})")
    fields = vars(obj)
    version = "v2" if "scene_type" in fields else "v1"
    ego = ego_state_array(_req(obj, "ego_state", source), source)
    ego_box = oriented_box_corners(obj.ego_state._car_footprint)  # CarFootprint is an OrientedBox
    ref_times, ref_rows = _trajectory_arrays(_req(obj, "trajectory", source), source)
    human_poses: Optional[np.ndarray] = None
    past_times: Optional[np.ndarray] = None
    past_rows: Optional[np.ndarray] = None
    _check_time_indices(_req(obj, "observation", source), source)
    # v2 scoring resets the collided-track list (update_detections_tracks); v1.1 keeps the pickled one
    collided = [] if version == "v2" else [str(t) for t in vars(obj.observation).get("_collided_track_ids", [])]
    if version == "v2":
        human = fields.get("human_trajectory")
        if human is not None:
            human_poses = np.asarray(human.poses, dtype=np.float64).reshape(-1, 3)
        if fields.get("past_human_trajectory") is not None:
            past_times, past_rows = _trajectory_arrays(obj.past_human_trajectory, source)
        observation = _observation_v2(obj.observation, source)
        t0_us = int(obj.timepoint.time_us)
        scene_type = int(obj.scene_type)
        log_name = str(obj.log_name)
    else:
        observation = _observation_v1(obj.observation, source)
        t0_us = int(obj.ego_state._time_point.time_us)
        scene_type = 0
        parts = str(fields.get("file_path", "")).split("/")
        log_name = parts[-4] if len(parts) >= 4 else ""
    parts = str(fields.get("file_path") or source).replace("\\", "/").split("/")
    token = parts[-2] if len(parts) >= 2 else ""
    centerline = np.array([[_f(p.x), _f(p.y), _f(p.heading)] for p in obj.centerline.discrete_path], dtype=np.float64)
    dmap = obj.drivable_area_map
    return dict(
        version=version, token=token, log_name=log_name, t0_us=t0_us, scene_type=scene_type,
        ego_state=ego, ego_box_corners=ego_box, reference_times_us=ref_times, reference_poses=ref_rows[:, :3].copy(),
        human_poses=human_poses, past_human_times_us=past_times, past_human_states=past_rows,
        map_tokens=[str(t) for t in dmap.tokens], map_types=np.array([int(t) for t in dmap.map_types], dtype=np.int64),
        map_polygons=np.array(list(dmap.geometries) + [None], dtype=object)[:-1],
        route_lane_ids=[str(t) for t in obj.route_lane_ids], centerline=centerline,
        source=source, collided_track_ids=collided, **observation)
