"""DDC: driving direction compliance (``PDMScorer._calculate_driving_direction_compliance``), {0, 0.5, 1}."""
from __future__ import annotations

from typing import Optional

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view


def driving_direction_compliance(centers: np.ndarray, oncoming: np.ndarray, in_intersection: Optional[np.ndarray],
                                 horizon_steps: int = 10, compliance_threshold: float = 2.0,
                                 violation_threshold: float = 6.0) -> np.ndarray:
    """Max distance driven against traffic within any window of ``horizon_steps + 1`` consecutive states.

    :param centers: (P, T, 2) footprint centres; :param oncoming: (P, T) centre in no on-route lane polygon;
    :param in_intersection: (P, T) centre inside an INTERSECTION polygon (v2 excludes those steps), or None (v1).
    :return: (P,) 1.0 below ``compliance_threshold`` metres, 0.5 below ``violation_threshold``, else 0.0.
    """
    step = np.zeros(centers.shape[:2], dtype=np.float64)
    step[:, 1:] = np.linalg.norm(centers[:, 1:] - centers[:, :-1], axis=-1)
    counted = oncoming if in_intersection is None else (oncoming & ~in_intersection)
    step[~counted] = 0.0
    padded = np.concatenate([np.zeros((len(step), horizon_steps)), step], axis=1)
    worst = sliding_window_view(padded, horizon_steps + 1, axis=1).sum(axis=-1).max(axis=-1)
    return np.where(worst < compliance_threshold, 1.0, np.where(worst < violation_threshold, 0.5, 0.0))
