"""Per-scene scoring context, built once per :class:`MetricCache` and reused for every trajectory scored on it.

Holds what NAVSIM rebuilds inside ``pdm_score`` before scoring: the log-replay observation (v2:
``LogReplayTrafficAgents.simulate_environment`` removes every track whose frame-0 box intersects the ego box at t0;
``update_detections_tracks`` then resets the collided-track list to ``[]``), object polygons and their bounds,
the drivable-map STRtree with the index sets of ``PDMScorer._calculate_ego_area``, the centerline linestring,
the PDM-Closed reference sampled at the 41 proposal times and the 14 past human states used by history comfort.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import List, Optional

import numpy as np
import shapely
from shapely.strtree import STRtree

from navsim_ext.pdm.cache import MetricCache
from navsim_ext.pdm.geometry import corner_bounds, polygons_from_corners
from navsim_ext.pdm.trajectory import proposal_sample_times_us, sample_states_us

LANE, INTERSECTION, DRIVABLE_AREA, LANE_CONNECTOR, CARPARK_AREA, ROADBLOCK = 0, 1, 5, 11, 15, 17
AGENT_TYPE_VALUES = (0, 1, 2, 7)  # VEHICLE, PEDESTRIAN, BICYCLE, EGO
NUM_POSES = 40
DT = 0.1


@dataclass
class SceneContext:
    """Arrays the metrics read. T = observation frames, K = tracks, R = red lights, M = map polygons."""

    present: np.ndarray  # (T, K) bool after log replay
    object_polygons: np.ndarray  # (T, K) shapely polygons (None where absent)
    object_bounds: np.ndarray  # (T, K, 4), NaN where absent
    object_is_static_or_stopped: np.ndarray  # (K,) nuPlan is_track_stopped of the first-seen object
    object_is_agent_type: np.ndarray  # (K,) type in AGENT_TYPES (collision score 0, else 0.5)
    red_polygons: np.ndarray  # (R,) polygons
    red_bounds: np.ndarray  # (T, R, 4), NaN where the light is not red
    map_tree: STRtree
    map_polygons: np.ndarray  # (M,) prepared polygons
    lane_idx: np.ndarray  # LANE / LANE_CONNECTOR polygon indices
    drivable_idx: np.ndarray  # ROADBLOCK / INTERSECTION / DRIVABLE_AREA / CARPARK_AREA
    on_route_idx: np.ndarray  # lanes whose id is on the route
    intersection_idx: np.ndarray
    centerline: object  # shapely LineString
    centerline_xy: np.ndarray  # (N, 2)
    reference_states: np.ndarray  # (41, 11) PDM-Closed reference sampled at the proposal times
    history_states: Optional[np.ndarray]  # (14, 11) past human states t0-1.5 ... t0-0.2 s, or None
    removed_tokens: List[str]


def _log_replay_present(cache: MetricCache) -> tuple:
    """v2 log replay: drop tracks whose frame-0 box intersects the ego footprint at t0 (from all frames).

    Only NC and TTC read the tracks, so removing them from ``present`` is the same as ignoring them there."""
    present = cache.object_present.copy()
    if cache.version != "v2":  # v1.1: no traffic policy; pickled collided tracks are ignored by NC and TTC
        ignored = [i for i, token in enumerate(cache.object_tokens) if token in set(cache.collided_track_ids)]
        present[:, ignored] = False
        return present, [cache.object_tokens[i] for i in ignored]
    if present.shape[1] == 0:
        return present, []
    ego_box = polygons_from_corners(cache.ego_box_corners)
    frame0 = np.flatnonzero(present[0])
    hit = frame0[shapely.intersects(polygons_from_corners(cache.object_corners[0, frame0]), ego_box)]
    present[:, hit] = False
    return present, [cache.object_tokens[i] for i in hit]


def _history_states(cache: MetricCache) -> Optional[np.ndarray]:
    """``_calculate_history_comfort``: sample the past trajectory every 0.1 s from its start, drop the last."""
    if cache.version != "v2" or cache.past_human_states is None:
        return None
    times = np.asarray(cache.past_human_times_us, dtype=np.int64)
    sample = np.clip(np.arange(times[0], times[-1], 100000, dtype=np.int64), times[0], times[-1])[:-1]
    states = cache.past_human_states
    return sample_states_us(times, states[:, :3], sample, states[:, [3, 4, 5, 6, 7]])


def build_context(cache: MetricCache) -> SceneContext:
    """Prepare (or fetch the memoised) scoring context of ``cache``."""
    ctx = cache._derived.get("context")
    if ctx is not None:
        return ctx
    present, removed = _log_replay_present(cache)
    t, k = present.shape
    polygons = np.full((t, k), None, dtype=object)
    if present.any():
        polygons[present] = polygons_from_corners(cache.object_corners[present])
    corners = np.where(present[..., None, None], cache.object_corners, np.nan)
    red_active = cache.red_light_active
    red_bounds = np.full((t, len(cache.red_light_tokens), 4), np.nan)
    if len(cache.red_light_tokens):
        rb = shapely.bounds(cache.red_light_polygons)  # (R, 4)
        red_bounds[red_active] = np.broadcast_to(rb, red_bounds.shape)[red_active]
    types = np.asarray(cache.map_types)
    route = set(cache.route_lane_ids)
    lane_idx = np.flatnonzero(np.isin(types, (LANE, LANE_CONNECTOR)))
    ref_times = proposal_sample_times_us(cache.t0_us, NUM_POSES, DT)
    ctx = SceneContext(
        present=present, object_polygons=polygons, object_bounds=corner_bounds(corners),
        object_is_static_or_stopped=~cache.object_is_agent | (cache.object_first_speed <= 5e-2),
        object_is_agent_type=np.isin(cache.object_types, AGENT_TYPE_VALUES),
        red_polygons=cache.red_light_polygons, red_bounds=red_bounds,
        map_tree=STRtree(list(cache.map_polygons), node_capacity=10), map_polygons=cache.map_polygons,
        lane_idx=lane_idx,
        drivable_idx=np.flatnonzero(np.isin(types, (ROADBLOCK, INTERSECTION, DRIVABLE_AREA, CARPARK_AREA))),
        on_route_idx=np.array([i for i in lane_idx if cache.map_tokens[i] in route], dtype=np.int64),
        intersection_idx=np.flatnonzero(types == INTERSECTION),
        centerline=shapely.linestrings(cache.centerline[:, :2]),
        centerline_xy=np.ascontiguousarray(cache.centerline[:, :2], dtype=np.float64),
        reference_states=sample_states_us(cache.reference_times_us, cache.reference_poses, ref_times),
        history_states=_history_states(cache), removed_tokens=removed)
    shapely.prepare(ctx.centerline)
    shapely.prepare(ctx.map_polygons)
    cache._derived["context"] = ctx
    return ctx
