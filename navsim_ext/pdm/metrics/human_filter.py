"""Human-penalty filter (navsim ``pdm_score``, ``human_penalty_filter=True``, fixed on 2025-09-29 in 359c7f7).

For every sub-score where the logged human trajectory itself scores exactly 0, the model's value becomes 1; if
anything changed, ``multiplicative_metrics_prod`` and ``weighted_metrics`` are rebuilt from the filtered columns,
but ``pdm_score`` keeps its pre-filter value (as the official code does).
"""
from __future__ import annotations

from typing import Dict

import numpy as np

FILTERED_COLUMNS = ("no_at_fault_collisions", "drivable_area_compliance", "driving_direction_compliance",
                    "traffic_light_compliance", "ego_progress", "time_to_collision_within_bound", "lane_keeping",
                    "history_comfort")
_WEIGHTED_COLUMNS = ("ego_progress", "time_to_collision_within_bound", "lane_keeping", "history_comfort")


def apply_human_filter(row: Dict[str, object], human_row: Dict[str, object]) -> Dict[str, object]:
    """Return a filtered copy of the v2 score ``row`` given the human trajectory's own row."""
    out = dict(row)
    modified = False
    for column in FILTERED_COLUMNS:
        if human_row[column] == 0:
            out[column] = 1.0
            modified = True
    if modified:
        out["multiplicative_metrics_prod"] = (out["no_at_fault_collisions"] * out["drivable_area_compliance"]
                                              * out["driving_direction_compliance"] * out["traffic_light_compliance"])
        weighted = np.array(row["weighted_metrics"], dtype=np.float64).copy()
        for idx, column in enumerate(_WEIGHTED_COLUMNS):
            weighted[idx] = out[column]
        out["weighted_metrics"] = weighted
    return out
