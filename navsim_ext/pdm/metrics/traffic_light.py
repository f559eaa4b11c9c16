"""TLC: traffic light compliance (``PDMScorer._calculate_traffic_light_compliance``), multiplier in {0, 1}."""
from __future__ import annotations

import numpy as np
import shapely

from navsim_ext.pdm.geometry import candidate_pairs


def traffic_light_compliance(ego_polygons: np.ndarray, ego_bounds: np.ndarray, red_polygons: np.ndarray,
                             red_bounds: np.ndarray) -> np.ndarray:
    """0.0 if the footprint ever intersects a lane connector whose light is red at that step.

    :param ego_polygons: (P, T); :param ego_bounds: (P, T, 4); :param red_polygons: (R,);
    :param red_bounds: (T_obs, R, 4) with NaN where the light is not red. :return: (P,)
    """
    scores = np.ones(ego_polygons.shape[0], dtype=np.float64)
    if red_bounds.shape[1] == 0:
        return scores
    t_len = ego_polygons.shape[1]
    p, t, r = candidate_pairs(ego_bounds[:, :, None, :], red_bounds[None, :t_len])
    if len(p):
        hit = shapely.intersects(ego_polygons[p, t], red_polygons[r])
        scores[np.unique(p[hit])] = 0.0
    return scores
