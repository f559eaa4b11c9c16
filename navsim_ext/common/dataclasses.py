"""NAVSIM's data model (``navsim.common.dataclasses``, v2 field names), without navsim or nuplan installed.

The classes live in small modules by concept and are all importable from here:
``sensors`` (Camera, Cameras, Lidar, SensorConfig), ``trajectory`` (TrajectorySampling, Trajectory),
``scene`` (EgoStatus, AgentInput, Annotations, SceneMetadata, Frame, Scene); this module adds
``SceneFilter`` and the score records ``PDMResults`` (v2) / ``PDMResultsV1``.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, fields
from typing import Dict, List, Optional, Tuple

import numpy as np

from navsim_ext.common.scene import AgentInput, Annotations, EgoStatus, Frame, Scene, SceneMetadata
from navsim_ext.common.sensors import Camera, Cameras, Lidar, SensorConfig
from navsim_ext.common.trajectory import NAVSIM_INTERVAL_LENGTH, Trajectory, TrajectorySampling

OPENSCENE_DATA_ROOT = os.environ.get("OPENSCENE_DATA_ROOT")
NUPLAN_MAPS_ROOT = os.environ.get("NUPLAN_MAPS_ROOT")

__all__ = [
    "NAVSIM_INTERVAL_LENGTH",
    "OPENSCENE_DATA_ROOT",
    "NUPLAN_MAPS_ROOT",
    "Camera",
    "Cameras",
    "Lidar",
    "SensorConfig",
    "EgoStatus",
    "AgentInput",
    "Annotations",
    "Trajectory",
    "TrajectorySampling",
    "SceneMetadata",
    "Frame",
    "Scene",
    "SceneFilter",
    "PDMResults",
    "PDMResultsV1",
]


@dataclass
class SceneFilter:
    """Which windows of which logs become scenes (navsim-interface.md §4.4).

    ``frame_interval=None`` means ``num_frames`` (non-overlapping windows). The v2 synthetic-scene fields
    select second-stage scenes of two-stage scoring.
    """

    num_history_frames: int = 4
    num_future_frames: int = 10
    frame_interval: Optional[int] = None
    has_route: bool = True
    max_scenes: Optional[int] = None
    log_names: Optional[List[str]] = None
    tokens: Optional[List[str]] = None
    include_synthetic_scenes: bool = False
    all_mapping: Optional[Dict[Tuple[str, str], List[Tuple[str, str]]]] = None
    synthetic_scene_tokens: Optional[List[str]] = None
    reactive_synthetic_initial_tokens: Optional[List[str]] = None
    non_reactive_synthetic_initial_tokens: Optional[List[str]] = None

    def __post_init__(self) -> None:
        if self.frame_interval is None:
            self.frame_interval = self.num_frames
        if self.num_history_frames < 1:
            raise ValueError(f"SceneFilter.num_history_frames must be >= 1, got {self.num_history_frames}")
        if self.num_future_frames < 0:
            raise ValueError(f"SceneFilter.num_future_frames must be >= 0, got {self.num_future_frames}")
        if self.frame_interval < 1:
            raise ValueError(f"SceneFilter.frame_interval must be >= 1, got {self.frame_interval}")
        if self.max_scenes is not None and self.max_scenes < 1:
            raise ValueError(f"SceneFilter.max_scenes must be >= 1 or None, got {self.max_scenes}")

    @property
    def num_frames(self) -> int:
        """Frames per scene window: history (incl. the current frame) + future."""
        return self.num_history_frames + self.num_future_frames


@dataclass
class PDMResults:
    """Per-token EPDMS record of NAVSIM v2's scorer (navsim-interface.md §3.3)."""

    no_at_fault_collisions: float
    drivable_area_compliance: float
    driving_direction_compliance: float
    traffic_light_compliance: float
    ego_progress: float
    time_to_collision_within_bound: float
    lane_keeping: float
    history_comfort: float
    multiplicative_metrics_prod: float
    weighted_metrics: np.ndarray
    weighted_metrics_array: np.ndarray
    pdm_score: float

    @classmethod
    def get_empty_results(cls) -> "PDMResults":
        """Every field NaN (a token whose agent failed)."""
        return cls(**{f.name: np.nan for f in fields(cls)})


@dataclass
class PDMResultsV1:
    """Per-token PDMS record of NAVSIM v1's scorer."""

    no_at_fault_collisions: float
    drivable_area_compliance: float
    ego_progress: float
    time_to_collision_within_bound: float
    comfort: float
    driving_direction_compliance: float
    score: float

    @classmethod
    def get_empty_results(cls) -> "PDMResultsV1":
        """Every field NaN (a token whose agent failed)."""
        return cls(**{f.name: np.nan for f in fields(cls)})
