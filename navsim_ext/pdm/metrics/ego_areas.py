"""Ego areas per (proposal, time): multiple lanes, non-drivable area, oncoming traffic (``_calculate_ego_area``)."""
from __future__ import annotations

import numpy as np

MULTIPLE_LANES, NON_DRIVABLE_AREA, ONCOMING_TRAFFIC = 0, 1, 2


def ego_areas(in_map: np.ndarray, lane_idx: np.ndarray, drivable_idx: np.ndarray,
              on_route_idx: np.ndarray) -> np.ndarray:
    """Classify footprints against the drivable map.

    :param in_map: (P, T, C, M) bool, point c (0..3 = FL, RL, RR, FR corners, 4 = centre) strictly inside polygon m.
    :param lane_idx: LANE / LANE_CONNECTOR polygon indices; :param drivable_idx: ROADBLOCK / INTERSECTION /
        DRIVABLE_AREA / CARPARK_AREA indices; :param on_route_idx: lane indices whose id is on the route.
    :return: (P, T, 3) bool [MULTIPLE_LANES, NON_DRIVABLE_AREA, ONCOMING_TRAFFIC].
    """
    corners = in_map[:, :, :4]  # (P, T, 4, M)
    corners_per_lane = corners[..., lane_idx].sum(axis=2)  # (P, T, L): corners inside each lane polygon
    touches_several = (corners_per_lane > 0).sum(axis=-1) > 1
    no_lane_has_all = np.all(corners_per_lane != 4, axis=-1)
    corner_drivable = corners[..., drivable_idx].any(axis=-1)  # (P, T, 4)
    out = np.zeros(in_map.shape[:2] + (3,), dtype=bool)
    out[..., MULTIPLE_LANES] = touches_several & no_lane_has_all
    out[..., NON_DRIVABLE_AREA] = corner_drivable.sum(axis=-1) < 4
    out[..., ONCOMING_TRAFFIC] = ~in_map[:, :, 4][..., on_route_idx].any(axis=-1)
    return out


def in_any(in_map_points: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """(..., M) bool -> (...) bool: the point lies inside any polygon of ``idx`` (``PDMDrivableMap.is_in_layer``)."""
    return in_map_points[..., idx].any(axis=-1)
