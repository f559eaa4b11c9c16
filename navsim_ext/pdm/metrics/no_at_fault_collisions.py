"""NC: no at-fault collisions (``PDMScorer._calculate_no_at_fault_collision`` + ``get_collision_type``).

Collision types (nuPlan): ego speed <= 0.05 m/s -> stopped ego (not at fault); first-seen object static or slower
than 0.05 m/s -> stopped track (at fault); object centroid behind the ego (> 150 deg) -> rear (not at fault); ego
front edge FL-FR touches the object -> active front (at fault); else lateral, at fault only when the ego is in
multiple lanes or off the drivable area. At fault: 0 for agents, 0.5 for static objects. Red lights are ignored.
"""
from __future__ import annotations

from typing import Tuple

import numpy as np
import shapely

from navsim_ext.pdm.geometry import BEHIND_ANGLE, FRONT_LEFT, FRONT_RIGHT, candidate_pairs, relative_angle
from navsim_ext.pdm.metrics._events import counted_violations
from navsim_ext.pdm.metrics.ego_areas import MULTIPLE_LANES, NON_DRIVABLE_AREA
from navsim_ext.pdm.states import StateIndex

STOPPED_SPEED = 5e-2  # get_collision_type's default, independent of the scorer config


def no_at_fault_collisions(states: np.ndarray, corners: np.ndarray, ego_polygons: np.ndarray, ego_bounds: np.ndarray,
                           areas: np.ndarray, object_polygons: np.ndarray, object_bounds: np.ndarray,
                           track_stopped: np.ndarray, track_is_agent_type: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Score collisions of every proposal with the observation.

    :param states: (P, T, 11); :param corners: (P, T, 5, 2); :param ego_polygons: (P, T); :param ego_bounds: (P, T, 4);
    :param areas: (P, T, 3) ego areas; :param object_polygons: (T_obs, K); :param object_bounds: (T_obs, K, 4);
    :param track_stopped: (K,) first-seen object static or slow; :param track_is_agent_type: (K,).
    :return: scores (P,) in {0, 0.5, 1}; first at-fault time index (P,) (inf if none).
    """
    num_p, t_len = ego_polygons.shape
    scores = np.ones(num_p, dtype=np.float64)
    first_time = np.full(num_p, np.inf)
    p, t, k = candidate_pairs(ego_bounds[:, :, None, :], object_bounds[None, :t_len])
    if len(p) == 0:
        return scores, first_time
    obj = object_polygons[t, k]
    hit = shapely.intersects(ego_polygons[p, t], obj)
    p, t, k, obj = p[hit], t[hit], k[hit], obj[hit]
    if len(p) == 0:
        return scores, first_time
    speed = np.hypot(states[p, t, StateIndex.VELOCITY_X], states[p, t, StateIndex.VELOCITY_Y])
    ego_stopped = speed <= STOPPED_SPEED
    centroids = shapely.get_coordinates(shapely.centroid(obj))
    behind = relative_angle(states[p, t, :3], centroids) > BEHIND_ANGLE
    front_edge = shapely.linestrings(np.stack([corners[p, t, FRONT_LEFT], corners[p, t, FRONT_RIGHT]], axis=1))
    front = shapely.intersects(front_edge, obj)
    lateral_at_fault = areas[p, t, MULTIPLE_LANES] | areas[p, t, NON_DRIVABLE_AREA]
    stopped_track = track_stopped[k]
    at_fault = ~ego_stopped & (stopped_track | (~behind & (front | lateral_at_fault)))
    counts = counted_violations(p, k, t, at_fault, object_polygons.shape[1])
    values = np.where(track_is_agent_type[k], 0.0, 0.5)
    np.minimum.at(scores, p[counts], values[counts])
    np.minimum.at(first_time, p[counts], t[counts].astype(np.float64))
    return scores, first_time
