"""Scorer configuration with NAVSIM's field names and leaderboard defaults (``PDMScorerConfig``, v2 and v1.1).

v2 values are those of ``navsim/planning/script/config/pdm_scoring/scorer/pdm_scorer.yaml``; note that the yaml
sets ``human_penalty_filter: True`` while the official dataclass default is ``None`` (falsy) -- the default here
follows the yaml, i.e. what the leaderboard runs. v1.1 values are ``default_scoring_parameters.yaml`` of tag v1.1.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# navsim ``WeightedMetricIndex`` / ``MultiMetricIndex`` (v2)
PROGRESS, TTC, LANE_KEEPING, HISTORY_COMFORT, TWO_FRAME_EXTENDED_COMFORT = 0, 1, 2, 3, 4
NO_COLLISION, DRIVABLE_AREA, TRAFFIC_LIGHT_COMPLIANCE, DRIVING_DIRECTION = 0, 1, 2, 3
# v1.1 ``WeightedMetricIndex``
V1_PROGRESS, V1_TTC, V1_COMFORTABLE, V1_DRIVING_DIRECTION = 0, 1, 2, 3


@dataclass
class PDMScorerConfig:
    """NAVSIM v2 ``PDMScorerConfig``."""

    progress_weight: float = 5.0
    ttc_weight: float = 5.0
    lane_keeping_weight: float = 2.0
    history_comfort_weight: float = 2.0
    two_frame_extended_comfort_weight: float = 2.0

    driving_direction_horizon: float = 1.0  # [s]
    driving_direction_compliance_threshold: float = 2.0  # [m]
    driving_direction_violation_threshold: float = 6.0  # [m]
    stopped_speed_threshold: float = 5e-03  # [m/s] (ttc)
    future_collision_horizon_window: float = 1.0  # [s] (ttc)
    progress_distance_threshold: float = 5.0  # [m]
    lane_keeping_deviation_limit: float = 0.5  # [m]
    lane_keeping_horizon_window: float = 2.0  # [s]

    human_penalty_filter: bool = True

    @property
    def weighted_metrics_array(self) -> np.ndarray:
        """(5,) weights in WeightedMetricIndex order [EP, TTC, LK, HC, EC]."""
        return np.array([self.progress_weight, self.ttc_weight, self.lane_keeping_weight,
                         self.history_comfort_weight, self.two_frame_extended_comfort_weight], dtype=np.float64)


@dataclass
class PDMScorerConfigV1:
    """NAVSIM v1.1 ``PDMScorerConfig`` (PDMS = NC * DAC * (5 EP + 5 TTC + 2 C) / 12; DDC weight 0)."""

    progress_weight: float = 5.0
    ttc_weight: float = 5.0
    comfortable_weight: float = 2.0
    driving_direction_weight: float = 0.0

    driving_direction_horizon: float = 1.0
    driving_direction_compliance_threshold: float = 2.0
    driving_direction_violation_threshold: float = 6.0
    stopped_speed_threshold: float = 5e-03
    progress_distance_threshold: float = 5.0

    @property
    def weighted_metrics_array(self) -> np.ndarray:
        """(4,) weights in v1.1 WeightedMetricIndex order [EP, TTC, C, DDC]."""
        return np.array([self.progress_weight, self.ttc_weight, self.comfortable_weight,
                         self.driving_direction_weight], dtype=np.float64)
