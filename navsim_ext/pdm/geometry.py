"""Ego footprints and polygon queries for whole (proposal, time) batches (NAVSIM ``pdm_array_representation``).

Corner order is nuPlan's ``BBCoordsIndex``: FRONT_LEFT=0, REAR_LEFT=1, REAR_RIGHT=2, FRONT_RIGHT=3, CENTER=4.
Polygons are closed with the front-left corner, exactly as ``coords_array_to_polygon_array`` builds them, and
the corner arithmetic follows ``translate_lon_and_lat`` term by term so that the polygons are bit-identical.
"""
from __future__ import annotations

from typing import Tuple

import numpy as np
import shapely
from shapely.strtree import STRtree

from navsim_ext.pdm.states import StateIndex
from navsim_ext.pdm.vehicle import PACIFICA, VehicleParameters

FRONT_LEFT, REAR_LEFT, REAR_RIGHT, FRONT_RIGHT, CENTER = 0, 1, 2, 3, 4
_HALF_PI = np.pi / 2.0


def translate_lon_lat(centers: np.ndarray, headings: np.ndarray, lon: float, lat: float) -> np.ndarray:
    """Move points ``lon`` along and ``lat`` left of the heading. (..., 2), (...) -> (..., 2)."""
    return centers + np.stack([(lat * np.cos(headings + _HALF_PI)) + (lon * np.cos(headings)),
                               (lat * np.sin(headings + _HALF_PI)) + (lon * np.sin(headings))], axis=-1)


def ego_corners(states: np.ndarray, vehicle: VehicleParameters = PACIFICA) -> np.ndarray:
    """Footprint corners + centre of every state (``state_array_to_coords_array``).

    :param states: (..., 11) rear-axle states (StateIndex layout).
    :return: (..., 5, 2) FL, RL, RR, FR, CENTER.
    """
    headings = states[..., StateIndex.HEADING]
    cos, sin = np.cos(headings), np.sin(headings)
    d = vehicle.rear_axle_to_center
    centers = states[..., StateIndex.POINT] + np.stack([d * cos, d * sin], axis=-1)
    hl, hw = vehicle.half_length, vehicle.half_width
    out = np.empty(states.shape[:-1] + (5, 2), dtype=np.float64)
    out[..., CENTER, :] = centers
    out[..., FRONT_LEFT, :] = translate_lon_lat(centers, headings, hl, hw)
    out[..., FRONT_RIGHT, :] = translate_lon_lat(centers, headings, hl, -hw)
    out[..., REAR_LEFT, :] = translate_lon_lat(centers, headings, -hl, hw)
    out[..., REAR_RIGHT, :] = translate_lon_lat(centers, headings, -hl, -hw)
    return out


def polygons_from_corners(corners: np.ndarray) -> np.ndarray:
    """Closed box polygons from (..., 4 or 5, 2) corners (the 5th row, if any, is replaced by FL). -> (...) objects."""
    ring = np.empty(corners.shape[:-2] + (5, 2), dtype=np.float64)
    ring[..., :4, :] = corners[..., :4, :]
    ring[..., 4, :] = corners[..., FRONT_LEFT, :]
    return shapely.polygons(ring)


def corner_bounds(corners: np.ndarray) -> np.ndarray:
    """Axis-aligned bounds (..., 4) = (min x, min y, max x, max y) of (..., C, 2) corners (NaN stays NaN)."""
    lo = corners.min(axis=-2)
    hi = corners.max(axis=-2)
    return np.concatenate([lo, hi], axis=-1)


def bounds_overlap(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Closed-interval overlap of broadcastable bounds (..., 4); False wherever a bound is NaN."""
    return ((a[..., 0] <= b[..., 2]) & (a[..., 2] >= b[..., 0]) & (a[..., 1] <= b[..., 3]) & (a[..., 3] >= b[..., 1]))


def shifted_corners(corners: np.ndarray, states: np.ndarray, shifts_s: np.ndarray) -> np.ndarray:
    """Footprints moved along the heading by speed * shift (NAVSIM TTC projection).

    :param corners: (P, T, 5, 2) ego corners; :param states: (P, T, 11); :param shifts_s: (S,) seconds.
    :return: (P, T, S, 5, 2) with the CENTER row replaced by FL (ready for :func:`polygons_from_corners`).
    """
    speeds = np.hypot(states[..., StateIndex.VELOCITY_X], states[..., StateIndex.VELOCITY_Y])
    headings = states[..., StateIndex.HEADING]
    dxy = np.stack([np.cos(headings) * speeds, np.sin(headings) * speeds], axis=-1)  # (P, T, 2)
    exterior = corners.copy()
    exterior[..., CENTER, :] = exterior[..., FRONT_LEFT, :]
    out = np.repeat(exterior[:, :, None], len(shifts_s), axis=2)
    for idx, delta_t in enumerate(shifts_s):
        out[:, :, idx] = out[:, :, idx] + dxy[:, :, None] * float(delta_t)
    return out


def points_in_polygons(tree: STRtree, polygons: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Strict point-in-polygon (``contains``, boundary excluded) of many points against a polygon set.

    Bounding-box candidates from the STRtree, then ``contains_xy`` on the (prepared) polygons.
    :param tree: STRtree over ``polygons`` (M,); :param points: (..., 2). :return: (..., M) bool.
    """
    flat = points.reshape(-1, 2)
    num_polygons = len(polygons)
    out = np.zeros((len(flat), num_polygons), dtype=bool)
    if num_polygons:
        point_idx, poly_idx = tree.query(shapely.points(flat))
        inside = shapely.contains_xy(polygons[poly_idx], flat[point_idx, 0], flat[point_idx, 1])
        out[point_idx[inside], poly_idx[inside]] = True
    return out.reshape(points.shape[:-1] + (num_polygons,))


def candidate_pairs(a_bounds: np.ndarray, b_bounds: np.ndarray) -> Tuple[np.ndarray, ...]:
    """Indices of all broadcast positions whose bounds overlap (cheap pre-filter before exact predicates)."""
    return np.nonzero(bounds_overlap(a_bounds, b_bounds))


def relative_angle(ego_poses: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Angle between each ego heading and the vector to a point (nuPlan ``get_agent_relative_angle``).

    :param ego_poses: (n, 3) x, y, heading; :param points: (n, 2). :return: (n,) radians in [0, pi] (NaN if equal).
    """
    vec = points - ego_poses[:, :2]
    with np.errstate(invalid="ignore", divide="ignore"):
        unit = vec / np.sqrt(vec[:, 0] * vec[:, 0] + vec[:, 1] * vec[:, 1])[:, None]
        dot = np.cos(ego_poses[:, 2]) * unit[:, 0] + np.sin(ego_poses[:, 2]) * unit[:, 1]
        return np.arccos(dot)


AHEAD_ANGLE = np.deg2rad(30.0)  # nuPlan is_agent_ahead tolerance
BEHIND_ANGLE = np.deg2rad(150.0)  # nuPlan is_agent_behind tolerance
