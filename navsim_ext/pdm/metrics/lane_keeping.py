"""LK: lane keeping (``PDMScorer._calculate_lane_keeping``, v2), weighted metric in {0, 1}."""
from __future__ import annotations

import numpy as np
import shapely


def _local_centerline(centerline_xy: np.ndarray, points: np.ndarray, margin: float):
    """The contiguous part of the centerline whose segments come within ``margin`` (bounding boxes) of the points.

    Every segment closer than ``margin`` to some point is kept, so distances <= margin are bit-identical to those
    to the full line (GEOS takes the minimum over segments) and larger ones stay larger. None if nothing is near.
    """
    lo = points.reshape(-1, 2).min(axis=0) - margin
    hi = points.reshape(-1, 2).max(axis=0) + margin
    a, b = centerline_xy[:-1], centerline_xy[1:]
    near = np.all(np.maximum(a, b) >= lo, axis=1) & np.all(np.minimum(a, b) <= hi, axis=1)
    idx = np.flatnonzero(near)
    if len(idx) == 0:
        return None
    return shapely.linestrings(centerline_xy[idx[0]: idx[-1] + 2])


def lane_keeping(centerline_xy: np.ndarray, centers: np.ndarray, in_intersection: np.ndarray,
                 deviation_limit: float = 0.5, steps_required: int = 20) -> np.ndarray:
    """0.0 if the centre stays more than ``deviation_limit`` from the centerline for ``steps_required`` steps in a row.

    Steps inside an intersection are skipped without resetting the counter.
    :param centerline_xy: (N, 2) centerline vertices; :param centers: (P, T, 2); :param in_intersection: (P, T).
    :return: (P,)
    """
    line = _local_centerline(centerline_xy, centers, 2.0 * deviation_limit + 1.0)
    if line is None:
        too_far = np.ones(centers.shape[:2], dtype=bool)
    else:
        too_far = shapely.distance(shapely.points(centers), line) > deviation_limit  # (P, T)
    exceed = too_far & ~in_intersection
    reset = ~too_far & ~in_intersection
    t_idx = np.arange(centers.shape[1])
    count = np.cumsum(exceed, axis=1)
    last_reset = np.maximum.accumulate(np.where(reset, t_idx, -1), axis=1)
    count_at_reset = np.where(last_reset >= 0, np.take_along_axis(count, np.maximum(last_reset, 0), axis=1), 0)
    run = count - count_at_reset
    return np.where((run >= steps_required).any(axis=1), 0.0, 1.0)
