"""TTC: time to collision within bound (``PDMScorer._calculate_ttc``), weighted metric in {0, 1}.

The footprint at step t is projected along its heading by speed * {0, 0.3, 0.6, 0.9} s and tested against the
objects at step t + {0, 3, 6, 9}. Steps with speed < ``stopped_speed_threshold`` are skipped. A contact violates if
the object centroid is ahead (< 30 deg), or if the ego is in multiple lanes / off-road / has its rear axle in an
intersection and the object is not behind (<= 150 deg); otherwise the track is ignored from then on.
"""
from __future__ import annotations

from typing import Tuple

import numpy as np
import shapely

from navsim_ext.pdm.geometry import (AHEAD_ANGLE, BEHIND_ANGLE, bounds_overlap, corner_bounds, polygons_from_corners,
                                     relative_angle, shifted_corners)
from navsim_ext.pdm.metrics._events import counted_violations
from navsim_ext.pdm.metrics.ego_areas import MULTIPLE_LANES, NON_DRIVABLE_AREA
from navsim_ext.pdm.states import StateIndex


def time_to_collision(states: np.ndarray, corners: np.ndarray, areas: np.ndarray, rear_axle_in_intersection: np.ndarray,
                      object_polygons: np.ndarray, object_bounds: np.ndarray, num_eval_steps: int,
                      horizon_window_s: float = 1.0, dt: float = 0.1,
                      stopped_speed_threshold: float = 5e-3) -> Tuple[np.ndarray, np.ndarray]:
    """:param states: (P, T, 11); :param corners: (P, T, 5, 2); :param areas: (P, T, 3);
    :param rear_axle_in_intersection: (P, T); :param object_polygons: (T_obs, K); :param object_bounds: (T_obs, K, 4);
    :param num_eval_steps: steps t = 0 .. num_eval_steps - 1 are evaluated (v2: 32, v1: 41).
    :return: scores (P,) in {0, 1}; first violating time index (P,) (inf if none).
    """
    num_p = states.shape[0]
    scores = np.ones(num_p, dtype=np.float64)
    first_time = np.full(num_p, np.inf)
    shift_idx = np.arange(0, int(horizon_window_s * 10), 3)
    num_s = len(shift_idx)
    te = num_eval_steps
    moved = shifted_corners(corners[:, :te], states[:, :te], shift_idx * dt)  # (P, te, S, 5, 2)
    frames = np.arange(te)[:, None] + shift_idx[None, :]  # (te, S)
    if frames.max() >= object_bounds.shape[0]:
        raise ValueError(f"TTC needs {frames.max() + 1} observation frames, the cache has {object_bounds.shape[0]}")
    overlap = bounds_overlap(corner_bounds(moved[..., :4, :])[:, :, :, None, :], object_bounds[frames][None])
    p, t, s, k = np.nonzero(overlap)
    if len(p) == 0:
        return scores, first_time
    speed = np.hypot(states[p, t, StateIndex.VELOCITY_X], states[p, t, StateIndex.VELOCITY_Y])
    moving = speed >= stopped_speed_threshold
    p, t, s, k = p[moving], t[moving], s[moving], k[moving]
    obj = object_polygons[frames[t, s], k]
    hit = shapely.intersects(polygons_from_corners(moved[p, t, s]), obj)
    p, t, s, k, obj = p[hit], t[hit], s[hit], k[hit], obj[hit]
    if len(p) == 0:
        return scores, first_time
    angle = relative_angle(states[p, t, :3], shapely.get_coordinates(shapely.centroid(obj)))
    exposed = areas[p, t, MULTIPLE_LANES] | areas[p, t, NON_DRIVABLE_AREA] | rear_axle_in_intersection[p, t]
    violation = (angle < AHEAD_ANGLE) | (exposed & ~(angle > BEHIND_ANGLE))
    counts = counted_violations(p, k, t * num_s + s, violation, object_polygons.shape[1])
    scores[np.unique(p[counts])] = 0.0
    np.minimum.at(first_time, p[counts], t[counts].astype(np.float64))
    return scores, first_time
