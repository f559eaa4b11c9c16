"""Metric caches from our own scenes and vector map (NAVSIM ``MetricCacheProcessor.compute_metric_cache``).

``build_metric_cache(scene)`` fills every field of :class:`navsim_ext.pdm.cache.MetricCache` the way NAVSIM makes
it (navsim-interface.md §5): initial ego state, 10 Hz observation with red lights on route lane connectors, route
lane ids, centerline, drivable-area map (ROADBLOCK, LANE, LANE_CONNECTOR, INTERSECTION, CARPARK_AREA within 100 m),
human future and past, and the PDM-Closed reference. ``cache_split`` writes them in NAVSIM's layout
``<root>/<log>/unknown/<token>/metric_cache.pkl`` plus ``<root>/metadata/<root name>_metadata_node_<id>.csv``;
existing valid caches are kept unless ``force``. Everything is a pure function of the scene and the map, so a
cache built twice is byte-identical.
"""
from __future__ import annotations

import logging
import os
import traceback
from dataclasses import dataclass
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

from navsim_ext.maps import (
    CARPARK_AREA, INTERSECTION, LANE, LANE_CONNECTOR, ROADBLOCK, ROADBLOCK_CONNECTOR, VectorMapAPI, route_centerline,
)
from navsim_ext.pdm.cache import MetricCache, load_metric_cache, save_metric_cache
from navsim_ext.pdm.observation_builder import (forecast_tracks, interpolate_tracks,
                                                pdm_nearest_tracks, red_light_frames, track_observations)
from navsim_ext.pdm.official_convert import box_corners
from navsim_ext.pdm.pdm_closed import PDMClosedConfig, PlannerWorld, plan
from navsim_ext.pdm.states import STATE_SIZE
from navsim_ext.pdm.vehicle import PACIFICA

logger = logging.getLogger(__name__)
SEMANTIC_LAYER = {LANE: 0, INTERSECTION: 1, LANE_CONNECTOR: 11, CARPARK_AREA: 15, ROADBLOCK: 17}  # nuPlan values
MAP_RADIUS = 100.0  # [m] MetricCacheProcessor._map_radius
OBSERVATION_FRAMES = 41  # 4 s at 10 Hz incl. t0
V1_OBSERVATION_FRAMES = 51  # NAVSIM v1.1 interpolated 5 s
SCENARIO_TYPE = "unknown"  # NAVSIM's fixed scenario type (the middle path component)


class CachingError(ValueError):
    """A scene cannot be cached (no map, empty route, too few future frames); names the token."""


def ego_state_row(pose: Sequence[float], velocity: Sequence[float], acceleration: Sequence[float]) -> np.ndarray:
    """``EgoState.build_from_rear_axle`` with zero steering / yaw rate as a (11,) StateIndex row."""
    row = np.zeros(STATE_SIZE, dtype=np.float64)
    row[:3] = np.asarray(pose, dtype=np.float64)[:3]
    row[3:5] = np.asarray(velocity, dtype=np.float64)[:2]
    row[5:7] = np.asarray(acceleration, dtype=np.float64)[:2]
    return row


def ego_footprint(pose: np.ndarray) -> np.ndarray:
    """(4, 2) Pacifica corners FL, RL, RR, FR around the centre 1.461 m ahead of the rear axle."""
    d = PACIFICA.length / 2.0 - PACIFICA.rear_length
    cx, cy = pose[0] + d * np.cos(pose[2]), pose[1] + d * np.sin(pose[2])
    return box_corners(cx, cy, pose[2], PACIFICA.length, PACIFICA.width)


def route_roadblocks(map_api, roadblock_ids: Sequence[str], token: str) -> List[str]:
    """Route roadblocks that exist in the map, duplicates removed (NAVSIM ``_load_route_dicts`` de-duplication)."""
    out: List[str] = []
    for rid in dict.fromkeys(str(r) for r in roadblock_ids):
        try:
            map_api.get_roadblock(rid)
        except KeyError:
            logger.warning("token %s: route roadblock %s is not in map %s, skipped", token, rid, map_api.map_name)
            continue
        out.append(rid)
    if not out:
        raise CachingError(f"token {token}: none of the route roadblocks {list(roadblock_ids)} is in map {map_api.map_name}")
    return out


def drivable_area_map(map_api, center_xy: Sequence[float]) -> Tuple[List[str], np.ndarray, np.ndarray]:
    """``PDMDrivableMap.from_simulation``: roadblocks, their lanes, connector lanes, intersections, carparks."""
    found = map_api.get_proximal_map_objects(center_xy, MAP_RADIUS, [ROADBLOCK, ROADBLOCK_CONNECTOR, INTERSECTION, CARPARK_AREA])
    tokens: List[str] = []
    types: List[int] = []
    polygons: List[Any] = []

    def add(objects, layer_value):
        for obj in objects:
            tokens.append(obj.id)
            types.append(layer_value)
            polygons.append(map_api.polygon(obj))

    add(found[ROADBLOCK], SEMANTIC_LAYER[ROADBLOCK])
    for layer, lane_type in ((ROADBLOCK, LANE), (ROADBLOCK_CONNECTOR, LANE_CONNECTOR)):
        for block in found[layer]:
            add([map_api.get_lane(i) for i in block.lane_ids], SEMANTIC_LAYER[lane_type])
    add(found[INTERSECTION], SEMANTIC_LAYER[INTERSECTION])
    add(found[CARPARK_AREA], SEMANTIC_LAYER[CARPARK_AREA])
    return tokens, np.array(types, dtype=np.int64), np.array(polygons + [None], dtype=object)[:-1]


def starting_lane(map_api, ego_state: np.ndarray, ego_box: np.ndarray, route_lane_ids: Sequence[str]):
    """The lane whose speed limit PDM-Closed's policies use (``AbstractPDMPlanner._get_starting_lane``), or None.

    Among the route's lanes / connectors containing the rear axle, the one whose baseline heading at the vertex
    nearest the rear axle is closest to the ego's; without one, the first route lane containing the ego's box
    centre, else the route lane nearest the ego's footprint.
    """
    import shapely

    from navsim_ext.common.se2 import normalize_angle
    from navsim_ext.maps.geometry import headings

    lanes = [map_api.get_lane(lane_id) for lane_id in route_lane_ids]
    rear = shapely.Point(float(ego_state[0]), float(ego_state[1]))
    best, best_error = None, np.inf
    for lane in lanes:
        if lane.polygon.intersects(rear):
            nearest = int(np.argmin(np.linalg.norm(lane.centerline - ego_state[:2], axis=1)))
            error = abs(float(normalize_angle(headings(lane.centerline)[nearest] - ego_state[2])))
            if error < best_error:
                best, best_error = lane, error
    if best is not None:
        return best
    center, footprint = shapely.Point(*ego_box.mean(axis=0)), shapely.Polygon(ego_box)
    closest = np.inf
    for lane in lanes:
        if lane.polygon.contains(center):
            return lane
        distance = lane.polygon.distance(footprint)
        if distance < closest:
            best, closest = lane, distance
    return best


def _speed_limit(map_api, ego_state: np.ndarray, ego_box: np.ndarray, route_lane_ids: Sequence[str]) -> Optional[float]:
    lane = starting_lane(map_api, ego_state, ego_box, route_lane_ids)
    return None if lane is None else lane.speed_limit_mps


def _planner_cache(base: Dict[str, Any], tracks: Dict[str, dict], red: Tuple, ego_state: np.ndarray) -> MetricCache:
    """The world PDM-Closed scores its proposals in: forecast objects + t0 red lights held (no human, no filter)."""
    forecast = forecast_tracks(tracks, OBSERVATION_FRAMES)
    red_tokens, red_polygons, red_active = red
    held = np.repeat(red_active[:1], OBSERVATION_FRAMES, axis=0)
    fields = {k: v for k, v in base.items() if k not in ("source", "collided_track_ids", "reference_times_us",
                                                          "reference_poses")}
    fields.update(forecast)
    fields.update(scene_type=1, human_poses=None, past_human_times_us=None, past_human_states=None,
                  red_light_tokens=red_tokens, red_light_polygons=red_polygons, red_light_active=held,
                  reference_times_us=np.array([base["t0_us"], base["t0_us"] + 5_000_000], dtype=np.int64),
                  reference_poses=np.stack([ego_state[:3], ego_state[:3]]))
    return MetricCache(**fields)


def _planner_world(planner_cache: MetricCache, tracks: Dict[str, dict], num_frames: int) -> PlannerWorld:
    """Obstacles for the IDM leading-agent search: forecast boxes (51 frames) and the red lights at t0."""
    import shapely

    forecast = forecast_tracks(tracks, num_frames)
    current = [t for t in tracks.values() if abs(t["samples"][0, 0]) < 1e-9]
    velocity = np.array([t["samples"][0, 4:6] for t in current], dtype=np.float64).reshape(-1, 2)
    heading = np.array([t["samples"][0, 3] for t in current], dtype=np.float64)
    red_now = np.flatnonzero(planner_cache.red_light_active[0]) if len(planner_cache.red_light_tokens) else []
    objects = np.full((num_frames, len(current)), None, dtype=object)
    if len(current):
        objects[:] = shapely.polygons(forecast["object_corners"])
    reds = np.array([planner_cache.red_light_polygons[i] for i in red_now] + [None], dtype=object)[:-1]
    polygons = np.concatenate([objects, np.broadcast_to(reds[None], (num_frames, len(reds)))], axis=1)
    # NAVSIM's collided_track_ids: tracks the ego overlaps at t0, and red lights the ego is already fully inside
    ego = shapely.polygons(ego_footprint(planner_cache.ego_state))
    ignored = np.zeros(polygons.shape[1], dtype=bool)
    if len(current):
        ignored[: len(current)] = shapely.intersects(objects[0], ego)
    if len(reds):
        ignored[len(current):] = shapely.within(ego, reds)
    return PlannerWorld(
        obstacle_polygons=polygons,
        obstacle_tokens=list(forecast["object_tokens"]) + [planner_cache.red_light_tokens[i] for i in red_now],
        obstacle_velocity=np.concatenate([velocity, np.zeros((len(reds), 2))]),
        obstacle_heading=np.concatenate([heading, np.zeros(len(reds))]),
        ignored=ignored,
        is_red_light=np.r_[np.zeros(len(current), dtype=bool), np.ones(len(reds), dtype=bool)],
    )


def run_pdm_closed(fields: Dict[str, Any], tracks: Dict[str, dict], speed_limit: Optional[float],
                   config: Optional[PDMClosedConfig] = None) -> Dict[str, np.ndarray]:
    """PDM-Closed as metric caching runs it at t0 (:func:`navsim_ext.pdm.pdm_closed.plan`'s result).

    ``fields``: :class:`MetricCache` keyword arguments of the scene (ego state, centerline, red lights, map, ...;
    the reference trajectory is not needed); ``tracks``: the objects of t0 (``track_observations`` layout);
    ``speed_limit``: of the ego's lane [m/s] (None: ``fallback_target_velocity``).
    """
    config = config or PDMClosedConfig()
    ego_state = fields["ego_state"]
    seen = pdm_nearest_tracks(tracks, fields["ego_box_corners"].mean(axis=0))  # what PDM's object manager keeps
    red = (fields["red_light_tokens"], fields["red_light_polygons"], fields["red_light_active"])
    planner_cache = _planner_cache(dict(fields, version="v2"), seen, red, ego_state)
    world = _planner_world(planner_cache, seen, config.trajectory_steps + 1)
    return plan(ego_state, fields["centerline"], speed_limit, world, planner_cache, config)


def build_metric_cache(scene, map_api=None, pdm_config: Optional[PDMClosedConfig] = None, version: str = "v2") -> MetricCache:
    """The metric cache of one Scene (4 history frames, >= 8 future frames; v1: >= 10) on its vector map.

    ``version="v1"`` builds a v1.1-style cache for PDMS: 51 observation frames (5 s), no traffic lights, no
    human trajectories (NAVSIM v1.1 caches have neither).
    """
    if version not in ("v1", "v2"):
        raise ValueError(f"metric cache version must be 'v1' or 'v2', got {version!r}")
    num_obs = OBSERVATION_FRAMES if version == "v2" else V1_OBSERVATION_FRAMES
    meta = scene.scene_metadata
    token = meta.initial_token
    map_api = map_api if map_api is not None else scene.map_api
    if map_api is None:
        raise CachingError(f"token {token}: scene has no map (map {meta.map_name!r}; set NUPLAN_MAPS_ROOT)")
    if not isinstance(map_api, VectorMapAPI):
        raise CachingError(f"token {token}: map {meta.map_name!r} is a {type(map_api).__name__}; our metric caching "
                           "reads our vector maps (navsim_ext.maps) only - for nuPlan's GPKG maps use NAVSIM's "
                           "run_metric_caching.py (its caches score here unchanged)")
    current = meta.num_history_frames - 1
    needed = (num_obs - 1) // 5 + 1  # 2 Hz frames covering the observation, t0 included
    future = scene.frames[current:current + needed]
    if len(future) < needed:
        raise CachingError(f"token {token}: needs {needed - 1} future frames for a {version} observation, "
                           f"has {len(future) - 1}")
    now = scene.frames[current]
    t0_us = int(now.timestamp)
    status = now.ego_status
    ego_state = ego_state_row(status.ego_pose, status.ego_velocity, status.ego_acceleration)
    ego_box = ego_footprint(ego_state)
    route = route_roadblocks(map_api, now.roadblock_ids, token)
    route_lane_ids = [lane_id for rid in route for lane_id in map_api.get_roadblock(rid).lane_ids]
    try:
        centerline = route_centerline(map_api, route, start_xy=ego_state[:2])
    except ValueError as error:
        raise CachingError(f"token {token}: no centerline along the route ({error})") from error
    map_tokens, map_types, map_polygons = drivable_area_map(map_api, ego_box.mean(axis=0))
    tracks = track_observations(future)
    observation = interpolate_tracks(tracks, num_obs)
    red = red_light_frames(future, map_api, route_lane_ids, num_obs)
    history = scene.frames[:meta.num_history_frames]
    synthetic = len(token) == 17  # NAVSIM tells synthetic scenes apart by token length
    base = dict(
        version=version, token=token, log_name=meta.log_name, t0_us=t0_us, scene_type=1 if synthetic else 0,
        ego_state=ego_state, ego_box_corners=ego_box,
        human_poses=None if synthetic else np.asarray(scene.get_future_trajectory(8).poses, dtype=np.float64),
        past_human_times_us=np.array([int(f.timestamp) for f in history], dtype=np.int64),
        past_human_states=np.stack([ego_state_row(f.ego_status.ego_pose, f.ego_status.ego_velocity,
                                                  f.ego_status.ego_acceleration) for f in history]),
        red_light_tokens=red[0], red_light_polygons=red[1], red_light_active=red[2],
        map_tokens=map_tokens, map_types=map_types, map_polygons=map_polygons,
        route_lane_ids=route_lane_ids, centerline=centerline,
    )
    base.update(observation)
    config = pdm_config or PDMClosedConfig()
    result = run_pdm_closed(base, tracks, _speed_limit(map_api, ego_state, ego_box, route_lane_ids), config)
    trajectory = result["trajectory"]
    if version == "v1":  # v1.1 caches: no lights, no human future / past (PDM-Closed still saw the lights)
        base.update(red_light_tokens=[], red_light_polygons=np.empty(0, dtype=object),
                    red_light_active=np.zeros((num_obs, 0), dtype=bool), human_poses=None,
                    past_human_times_us=None, past_human_states=None)
    base.update(
        reference_times_us=t0_us + np.arange(len(trajectory), dtype=np.int64) * int(round(config.dt * 1e6)),
        reference_poses=trajectory[:, :3].copy(),
    )
    return MetricCache(**base).validate()


def cache_file_path(root: str, log_name: str, token: str) -> str:
    return os.path.join(root, log_name, SCENARIO_TYPE, token, "metric_cache.pkl")


def is_valid_cache(path: str, token: str, version: str = "v2", scene=None) -> bool:
    """True when ``path`` loads as a ``version`` metric cache of ``token`` (resume keeps it).

    With ``scene``, the cache must also match its current frame (time stamp and ego pose), so caches of logs that
    were regenerated since are rebuilt instead of silently kept.
    """
    if not os.path.isfile(path):
        return False
    try:
        cache = load_metric_cache(path)
        if cache.token != token or cache.version != version:
            return False
        if scene is not None:
            now = scene.frames[scene.scene_metadata.num_history_frames - 1]
            same_pose = np.array_equal(cache.ego_state[:3], np.asarray(now.ego_status.ego_pose, dtype=np.float64)[:3])
            return int(now.timestamp) == cache.t0_us and same_pose
        return True
    except Exception:  # a torn or foreign file is rebuilt
        return False


def write_cache(cache: MetricCache, path: str) -> None:
    """Atomic write (a killed run never leaves a half-written cache that resume would keep)."""
    os.makedirs(os.path.dirname(path), exist_ok=True)
    tmp = f"{path}.tmp{os.getpid()}"
    save_metric_cache(cache, tmp)
    os.replace(tmp, path)


@dataclass
class CachingTask:
    """One log's tokens; picklable for the process pool / Ray."""

    log_name: str
    tokens: List[str]
    split: Any  # navsim_ext.evaluation.sources.SceneSplit
    cache_root: str
    force: bool = False
    version: str = "v2"


def cache_log(task: CachingTask) -> Dict[str, Any]:
    """Build (or keep) the caches of one task's tokens; failures are reported, never raised."""
    from navsim_ext.compat import SensorConfig
    from navsim_ext.evaluation.sources import _scene_loader

    done: List[str] = []
    kept: List[str] = []
    failed: Dict[str, str] = {}
    loader = _scene_loader(task.split.navsim_log_path, None, task.split.filter_for(task.log_name, task.tokens),
                           SensorConfig.build_no_sensors())
    for token in task.tokens:
        path = cache_file_path(task.cache_root, task.log_name, token)
        try:
            scene = loader.get_scene_from_token(token)
            if not task.force and is_valid_cache(path, token, task.version, scene):
                kept.append(path)
                continue
            cache = build_metric_cache(scene, version=task.version)
            write_cache(cache, path)
            done.append(path)
        except Exception as error:  # one bad scene must not stop the log
            where = traceback.extract_tb(error.__traceback__)[-1]
            failed[token] = f"{type(error).__name__}: {error} ({os.path.basename(where.filename)}:{where.lineno})"
            logger.warning("metric caching failed for token %s: %s", token, failed[token])
    return {"built": done, "kept": kept, "failed": failed}


def write_metadata(root: str, paths: Sequence[str], node_id: int = 0) -> str:
    """NAVSIM's index CSV: header ``file_name`` then one (absolute) cache path per line, sorted."""
    directory = os.path.join(root, "metadata")
    os.makedirs(directory, exist_ok=True)
    name = os.path.basename(os.path.normpath(root))
    path = os.path.join(directory, f"{name}_metadata_node_{node_id}.csv")
    with open(path, "w", encoding="utf-8") as handle:
        handle.write("file_name\n")
        for cache_path in sorted(os.path.abspath(p) for p in paths):
            handle.write(cache_path + "\n")
    return path


def cache_split(split, cache_root: str, worker: str = "process", num_workers: Optional[int] = None, force: bool = False,
                show_progress: bool = True, ray_address: Optional[str] = None, version: str = "v2") -> Dict[str, Any]:
    """Cache every scene of ``split`` (a ``SceneSplit``); returns counts, failures and the metadata CSV path."""
    from navsim_ext.evaluation.workers import run_tasks

    per_log = split.tokens_per_log()
    tasks = [CachingTask(log, tokens, split, os.path.abspath(cache_root), force, version)
             for log, tokens in per_log.items()]
    total = sum(len(t) for t in per_log.values())
    progress = None
    if show_progress:
        from tqdm import tqdm

        progress = tqdm(total=total, desc="metric caching", unit="scene")
    results: List[Dict[str, Any]] = []

    def on_result(result: Dict[str, Any]) -> None:
        results.append(result)
        if progress is not None:
            progress.update(len(result["built"]) + len(result["kept"]) + len(result["failed"]))

    try:
        run_tasks(cache_log, tasks, worker, num_workers, on_result, ray_address=ray_address)
    finally:
        if progress is not None:
            progress.close()
    paths = [p for r in results for p in r["built"] + r["kept"]]
    failed = {t: reason for r in results for t, reason in r["failed"].items()}
    metadata = write_metadata(cache_root, paths)
    summary = {"num_scenes": total, "built": sum(len(r["built"]) for r in results),
               "kept": sum(len(r["kept"]) for r in results), "failed": failed, "metadata_csv": metadata}
    logger.info("metric caching: %d built, %d kept, %d failed", summary["built"], summary["kept"], len(failed))
    return summary
