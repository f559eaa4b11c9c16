"""The seam between the evaluation runner and the scorer: cache index, cache loading, one token's score, EC.

``PDMBackend`` uses :mod:`navsim_ext.pdm` (``MetricCacheLoader``, ``load_metric_cache``, ``pdm_score``,
``two_frame_extended_comfort``). The runner only talks to this interface, so a test can swap in another scorer.
Backends are small picklable descriptions: the scorer is imported inside the worker.
"""
from __future__ import annotations

import math
import os
from typing import Any, Dict, Mapping, Optional

import numpy as np

from navsim_ext.common.se2 import relative_to_absolute_poses

V2_ROW_KEYS = (
    "no_at_fault_collisions", "drivable_area_compliance", "driving_direction_compliance", "traffic_light_compliance",
    "ego_progress", "time_to_collision_within_bound", "lane_keeping", "history_comfort", "multiplicative_metrics_prod",
    "weighted_metrics", "weighted_metrics_array", "pdm_score",
)
V1_ROW_KEYS = (
    "no_at_fault_collisions", "drivable_area_compliance", "ego_progress", "time_to_collision_within_bound",
    "comfort", "driving_direction_compliance", "score",
)


def cache_log_and_token(path: str) -> tuple:
    """(log_name, token) from NAVSIM's layout ``<root>/<log>/<scenario type>/<token>/metric_cache.pkl``."""
    parts = os.path.normpath(path).split(os.sep)
    if len(parts) < 4:
        raise ValueError(f"metric cache path {path} is not <root>/<log>/unknown/<token>/metric_cache.pkl")
    return parts[-4], parts[-2]


def _plain(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        return value.item()
    return value


class PDMBackend:
    """Scores with :func:`navsim_ext.pdm.pdm_score` (v2 one-stage rules, or v1 PDMS rules)."""

    def __init__(self, version: str = "v2", scorer_config: Optional[Mapping[str, Any]] = None):
        if version not in ("v1", "v2"):
            raise ValueError(f"version must be 'v1' or 'v2', got {version!r}")
        self.version = version
        self.scorer_config = dict(scorer_config) if scorer_config else None
        self._config_object = None

    def __getstate__(self):
        return {"version": self.version, "scorer_config": self.scorer_config, "_config_object": None}

    def fingerprint(self) -> Dict[str, Any]:
        return {"backend": "navsim_ext.pdm", "version": self.version, "scorer_config": self.scorer_config}

    def cache_index(self, metric_cache_path: str) -> Dict[str, str]:
        """{token: cache file} from the metadata CSV (NAVSIM's ``MetricCacheLoader``)."""
        from navsim_ext.pdm.cache import MetricCacheLoader

        return dict(MetricCacheLoader(metric_cache_path).metric_cache_paths)

    def load(self, path: str) -> Any:
        from navsim_ext.pdm.cache import load_metric_cache

        return load_metric_cache(path)

    def describe(self, cache: Any) -> Dict[str, Any]:
        """Scene facts the aggregation needs: log, frame type, start time, start rear-axle position."""
        return {
            "log_name": str(cache.log_name),
            "frame_type": int(cache.scene_type),
            "start_time": float(cache.t0_s),
            "start_point_x": float(cache.ego_state[0]),
            "start_point_y": float(cache.ego_state[1]),
        }

    def _config(self):
        if self._config_object is None and self.scorer_config:
            from navsim_ext.pdm import PDMScorerConfig

            self._config_object = PDMScorerConfig(**self.scorer_config)
        return self._config_object

    def score(self, cache: Any, trajectory: Any) -> Dict[str, Any]:
        """One token's row values (v2 or v1 keys) plus ``simulated_states`` (41, 11) and the plan's end point."""
        from navsim_ext.pdm import pdm_score

        result = pdm_score(cache, trajectory, version=self.version, config=self._config())
        keys = V2_ROW_KEYS if self.version == "v2" else V1_ROW_KEYS
        missing = [k for k in keys + ("simulated_states",) if k not in result]
        if missing:
            raise KeyError(f"pdm_score result lacks {missing}")
        row = {k: _plain(result[k]) for k in keys}
        row["simulated_states"] = np.asarray(result["simulated_states"], dtype=np.float64).tolist()
        end = relative_to_absolute_poses(np.asarray(cache.ego_state[:3]), np.asarray(trajectory.poses[-1:], dtype=np.float64))[0]
        row["endpoint_x"], row["endpoint_y"] = float(end[0]), float(end[1])
        return row

    def two_frame_comfort(self, prev_states: np.ndarray, cur_states: np.ndarray, gap_s: float) -> float:
        """EC (1.0 / 0.0) of the simulated (41, 11) states of two scenes ``gap_s`` apart; it cuts the overlap."""
        from navsim_ext.pdm import two_frame_extended_comfort

        value = float(two_frame_extended_comfort(prev_states, cur_states, interval_s=gap_s))
        if math.isnan(value):
            raise ValueError("two_frame_extended_comfort returned NaN")
        return value
