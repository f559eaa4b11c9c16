"""NAVSIM-compatible data layer: dataclasses (v2 field names), index enums, the OpenScene ``SceneLoader``.

``from navsim_ext.common import SceneLoader, SceneFilter, SensorConfig`` mirrors ``navsim.common``.
"""
from __future__ import annotations

from navsim_ext.common.dataclasses import (
    NAVSIM_INTERVAL_LENGTH,
    AgentInput,
    Annotations,
    Camera,
    Cameras,
    EgoStatus,
    Frame,
    Lidar,
    PDMResults,
    PDMResultsV1,
    Scene,
    SceneFilter,
    SceneMetadata,
    SensorConfig,
    Trajectory,
    TrajectorySampling,
)
from navsim_ext.common.enums import BoundingBoxIndex, LidarIndex, SceneFrameType, StateSE2Index
from navsim_ext.common.errors import (
    DataError,
    MapUnavailableError,
    MissingDataError,
    MissingKeyError,
    UnknownTokenError,
)

from navsim_ext.common.loader import SceneLoader, filter_scenes

__all__ = [
    "NAVSIM_INTERVAL_LENGTH",
    "AgentInput",
    "Annotations",
    "Camera",
    "Cameras",
    "EgoStatus",
    "Frame",
    "Lidar",
    "PDMResults",
    "PDMResultsV1",
    "Scene",
    "SceneFilter",
    "SceneMetadata",
    "SensorConfig",
    "Trajectory",
    "TrajectorySampling",
    "BoundingBoxIndex",
    "LidarIndex",
    "SceneFrameType",
    "StateSE2Index",
    "DataError",
    "MapUnavailableError",
    "MissingDataError",
    "MissingKeyError",
    "UnknownTokenError",
    "SceneLoader",
    "filter_scenes",
]
