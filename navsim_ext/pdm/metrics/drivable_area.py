"""DAC: drivable area compliance (``PDMScorer._calculate_drivable_area_compliance``), multiplier in {0, 1}."""
from __future__ import annotations

import numpy as np

from navsim_ext.pdm.metrics.ego_areas import NON_DRIVABLE_AREA


def drivable_area_compliance(areas: np.ndarray) -> np.ndarray:
    """:param areas: (P, T, 3) ego areas. :return: (P,) 0.0 if any corner ever leaves the drivable polygons, else 1.0."""
    return np.where(areas[..., NON_DRIVABLE_AREA].any(axis=-1), 0.0, 1.0)
