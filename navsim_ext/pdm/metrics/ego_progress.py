"""EP: ego progress along the route centerline (``_calculate_progress`` + the normalisation in ``_aggregate_*``)."""
from __future__ import annotations

import numpy as np
import shapely


def raw_progress(centerline: object, centers: np.ndarray) -> np.ndarray:
    """Projection of the last minus the first footprint centre onto the centerline, clipped at 0.

    :param centerline: shapely LineString; :param centers: (P, T, 2). :return: (P,) metres.
    """
    with np.errstate(invalid="ignore"):  # zero-length centerline segments (as PDMPath.project, which silences it)
        start = shapely.line_locate_point(centerline, shapely.points(centers[:, 0]))
        end = shapely.line_locate_point(centerline, shapely.points(centers[:, -1]))
    return np.clip(end - start, a_min=0, a_max=None)


def normalized_progress_v2(raw: np.ndarray, multiplier: np.ndarray, threshold: float = 5.0) -> np.ndarray:
    """NAVSIM v2: divide the raw progress by the best masked progress of the group if that exceeds ``threshold``.

    :param raw: (G,) raw progress of the proposals scored together; :param multiplier: (G,) their products.
    :return: (G,) clip(raw / max(raw * multiplier), 0, 1), or all ones when the max is <= threshold.
    """
    norm = np.max(raw * multiplier)
    if norm > threshold:
        return np.clip(raw / norm, 0.0, 1.0)
    return np.ones(len(raw), dtype=np.float64)


def normalized_progress_v1(raw: np.ndarray, multiplier: np.ndarray, threshold: float = 5.0) -> np.ndarray:
    """NAVSIM v1.1: masked progress / max masked progress; below ``threshold`` 1, except 0 where the product is 0."""
    masked = raw * multiplier
    norm = np.max(masked)
    if norm > threshold:
        return masked / norm
    out = np.ones(len(raw), dtype=np.float64)
    out[multiplier == 0.0] = 0.0
    return out
