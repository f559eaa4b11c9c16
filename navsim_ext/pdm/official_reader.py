"""Restricted unpickler for official NAVSIM ``metric_cache.pkl`` files (lzma pickles), without nuplan or navsim.

Every global the pickle stream names goes through :meth:`RestrictedUnpickler.find_class`, which resolves exactly the
class paths of the official object graph (navsim v2.2 / v1.1, see ``shared/navsim_reference/README.md`` §5, §7) to
inert stand-in classes defined here, plus a handful of reconstruction helpers (``shapely.io.from_wkb``, numpy's
array/dtype/scalar rebuilders, ``pathlib.PosixPath``). Any other global (``os.system``, ``builtins.eval``, an
arbitrary class, ...) raises :class:`UnsafePickleError` naming the global and the file. ``find_class`` runs when the
stream *names* a global, before anything can call it, so a refused callable never executes. The stand-ins have no
behaviour: ``NEWOBJ`` creates an empty instance and ``BUILD`` fills its ``__dict__`` / slots, exactly as for the real
classes; ``REDUCE`` classes (``__reduce__`` in the devkit) just store their constructor arguments.
"""
from __future__ import annotations

import lzma
import os
import pathlib
import pickle
from enum import IntEnum
from typing import Any, Callable, Dict, Tuple

import numpy as np
import shapely


class UnsafePickleError(pickle.UnpicklingError):
    """A pickle referenced a global that is not part of the known metric-cache object graph."""


# ----------------------------------------------------------------------------------------------------------------
# Stand-ins. Plain classes: instances are filled by pickle's default BUILD (dict state, or (None, slots) state).
# ----------------------------------------------------------------------------------------------------------------


class StandIn:
    """Base of all stand-ins; ``OFFICIAL`` is the full class path the pickle refers to."""

    OFFICIAL = ""

    def __repr__(self) -> str:
        return f"<stand-in {self.OFFICIAL} {sorted(vars(self))}>"


def _plain(name: str, official: str) -> type:
    return type(name, (StandIn,), {"OFFICIAL": official})


class SceneFrameType(IntEnum):
    """``navsim.common.enums.SceneFrameType``."""

    ORIGINAL = 0
    SYNTHETIC = 1


class SemanticMapLayer(IntEnum):
    """``nuplan.common.maps.maps_datatypes.SemanticMapLayer`` (full value table)."""

    LANE = 0
    INTERSECTION = 1
    STOP_LINE = 2
    TURN_STOP = 3
    CROSSWALK = 4
    DRIVABLE_AREA = 5
    YIELD = 6
    TRAFFIC_LIGHT = 7
    STOP_SIGN = 8
    EXTENDED_PUDO = 9
    SPEED_BUMP = 10
    LANE_CONNECTOR = 11
    BASELINE_PATHS = 12
    BOUNDARIES = 13
    WALKWAYS = 14
    CARPARK_AREA = 15
    PUDO = 16
    ROADBLOCK = 17
    ROADBLOCK_CONNECTOR = 18


class TrackedObjectType(IntEnum):
    """``nuplan.common.actor_state.tracked_objects_types.TrackedObjectType``."""

    VEHICLE = 0
    PEDESTRIAN = 1
    BICYCLE = 2
    TRAFFIC_CONE = 3
    BARRIER = 4
    CZONE_SIGN = 5
    GENERIC_OBJECT = 6
    EGO = 7


AGENT_TYPES = (TrackedObjectType.VEHICLE, TrackedObjectType.PEDESTRIAN, TrackedObjectType.BICYCLE, TrackedObjectType.EGO)


class VehicleParametersStandIn(StandIn):
    OFFICIAL = "nuplan.common.actor_state.vehicle_parameters.VehicleParameters"

    def __init__(self, width, front_length, rear_length, cog_position_from_rear_axle, wheel_base,
                 vehicle_name, vehicle_type, height=None):
        self.width, self.front_length, self.rear_length = float(width), float(front_length), float(rear_length)
        self.cog_position_from_rear_axle, self.wheel_base = float(cog_position_from_rear_axle), float(wheel_base)
        self.vehicle_name, self.vehicle_type, self.height = vehicle_name, vehicle_type, height
        self.length = self.front_length + self.rear_length


class InterpolatedTrajectoryStandIn(StandIn):
    OFFICIAL = "nuplan.planning.simulation.trajectory.interpolated_trajectory.InterpolatedTrajectory"

    def __init__(self, trajectory):
        self.trajectory = list(trajectory)


class PDMOccupancyMapStandIn(StandIn):
    OFFICIAL = "navsim.planning.simulation.planner.pdm_planner.observation.pdm_occupancy_map.PDMOccupancyMap"

    def __init__(self, tokens, geometries, node_capacity=10):
        self.tokens, self.geometries = list(tokens), list(geometries)


class PDMDrivableMapStandIn(StandIn):
    OFFICIAL = "navsim.planning.simulation.planner.pdm_planner.observation.pdm_occupancy_map.PDMDrivableMap"

    def __init__(self, tokens, map_types, geometries, node_capacity=10):
        self.tokens, self.map_types, self.geometries = list(tokens), list(map_types), list(geometries)


class PDMPathStandIn(StandIn):
    OFFICIAL = "navsim.planning.simulation.planner.pdm_planner.utils.pdm_path.PDMPath"

    def __init__(self, discrete_path):
        self.discrete_path = list(discrete_path)


_NAV = "navsim.planning.simulation.planner.pdm_planner"
_PLAIN_CLASSES = {
    "navsim.planning.metric_caching.metric_cache.MetricCache": "MetricCache",
    "navsim.planning.metric_caching.metric_cache.MapParameters": "MapParameters",
    "navsim.planning.metric_caching.metric_caching_utils.StateInterpolator": "StateInterpolator",
    "navsim.common.dataclasses.Trajectory": "Trajectory",
    "nuplan.planning.simulation.trajectory.trajectory_sampling.TrajectorySampling": "TrajectorySampling",
    f"{_NAV}.observation.pdm_observation.PDMObservation": "PDMObservation",
    "nuplan.common.actor_state.ego_state.EgoState": "EgoState",
    "nuplan.common.actor_state.car_footprint.CarFootprint": "CarFootprint",
    "nuplan.common.actor_state.dynamic_car_state.DynamicCarState": "DynamicCarState",
    "nuplan.common.actor_state.state_representation.StateSE2": "StateSE2",
    "nuplan.common.actor_state.state_representation.StateVector2D": "StateVector2D",
    "nuplan.common.actor_state.state_representation.TimePoint": "TimePoint",
    "nuplan.planning.simulation.observation.observation_type.DetectionsTracks": "DetectionsTracks",
    "nuplan.common.actor_state.tracked_objects.TrackedObjects": "TrackedObjects",
    "nuplan.common.actor_state.agent.Agent": "Agent",
    "nuplan.common.actor_state.static_object.StaticObject": "StaticObject",
    "nuplan.common.actor_state.oriented_box.OrientedBox": "OrientedBox",
    "nuplan.common.actor_state.scene_object.SceneObjectMetadata": "SceneObjectMetadata",
}
STAND_INS: Dict[str, Any] = {path: _plain(name, path) for path, name in _PLAIN_CLASSES.items()}
for _cls in (VehicleParametersStandIn, InterpolatedTrajectoryStandIn, PDMOccupancyMapStandIn,
             PDMDrivableMapStandIn, PDMPathStandIn):
    STAND_INS[_cls.OFFICIAL] = _cls
STAND_INS["navsim.common.enums.SceneFrameType"] = SceneFrameType
STAND_INS["nuplan.common.maps.maps_datatypes.SemanticMapLayer"] = SemanticMapLayer
STAND_INS["nuplan.common.actor_state.tracked_objects_types.TrackedObjectType"] = TrackedObjectType


def stand_in(official_path: str) -> type:
    """The stand-in class for an official class path (e.g. for ``isinstance`` checks)."""
    return STAND_INS[official_path]


# ----------------------------------------------------------------------------------------------------------------
# Safe reconstruction helpers (only plain data: bytes, dtypes, shapes).
# ----------------------------------------------------------------------------------------------------------------


def _safe_dtype(spec: Any, align: bool = False, copy: bool = False) -> np.dtype:
    if not isinstance(spec, str):
        raise UnsafePickleError(f"numpy.dtype called with a non-string spec {type(spec).__name__}")
    return np.dtype(spec, align, copy)


def _safe_frombuffer(buf: Any, dtype: np.dtype, shape: Tuple[int, ...], order: str) -> np.ndarray:
    if not isinstance(buf, (bytes, bytearray)) or not isinstance(dtype, np.dtype) or dtype.hasobject:
        raise UnsafePickleError("numpy _frombuffer with unexpected arguments")
    return np.frombuffer(buf, dtype=dtype).reshape(shape, order=order).copy()


def _safe_reconstruct(subtype: Any, shape: Any, dtype_code: Any) -> np.ndarray:
    if subtype is not np.ndarray:
        raise UnsafePickleError(f"numpy _reconstruct of subtype {subtype!r} refused (only numpy.ndarray)")
    return np.ndarray.__new__(np.ndarray, shape, dtype_code)


def _safe_scalar(dtype: np.dtype, raw: Any = None) -> Any:
    if not isinstance(dtype, np.dtype) or dtype.hasobject or not isinstance(raw, (bytes, bytearray)):
        raise UnsafePickleError("numpy scalar with unexpected arguments")
    return np.frombuffer(raw, dtype=dtype)[0]


def _safe_from_wkb(data: Any, *args: Any, **kwargs: Any) -> Any:
    if not isinstance(data, (bytes, bytearray, str)):
        raise UnsafePickleError("shapely from_wkb called with non-bytes data")
    return shapely.from_wkb(bytes(data) if isinstance(data, bytearray) else data)


_HELPERS: Dict[str, Callable[..., Any]] = {"pathlib.PosixPath": pathlib.PurePosixPath,
                                           "shapely.io.from_wkb": _safe_from_wkb,
                                           "shapely.wkb.loads": _safe_from_wkb,
                                           "numpy.dtype": _safe_dtype,
                                           "numpy.ndarray": np.ndarray}
for _ns in ("numpy.core", "numpy._core"):
    _HELPERS[f"{_ns}.multiarray._reconstruct"] = _safe_reconstruct
    _HELPERS[f"{_ns}.multiarray.scalar"] = _safe_scalar
    _HELPERS[f"{_ns}.numeric._frombuffer"] = _safe_frombuffer

class RestrictedUnpickler(pickle.Unpickler):
    """``pickle.Unpickler`` that only resolves the known metric-cache globals (see module docstring)."""

    def __init__(self, file: Any, source: str = "<stream>", allow_stand_ins: bool = True):
        super().__init__(file)
        self._source = source
        self._allow_stand_ins = allow_stand_ins

    def find_class(self, module: str, name: str) -> Any:
        path = f"{module}.{name}"
        if self._allow_stand_ins and path in STAND_INS:
            return STAND_INS[path]
        if path in _HELPERS:
            return _HELPERS[path]
        raise UnsafePickleError(
            f"{self._source}: refusing to load global '{path}'; it is not part of the NAVSIM metric-cache object "
            f"graph (only the known navsim/nuplan classes, numpy/shapely reconstructors are allowed)")

    def persistent_load(self, pid: Any) -> Any:
        raise UnsafePickleError(f"{self._source}: persistent ids are not allowed in a metric cache")


def _open_maybe_lzma(path: str):
    with open(path, "rb") as handle:
        magic = handle.read(6)
    if magic == b"\xfd7zXZ\x00":
        return lzma.open(path, "rb")
    return open(path, "rb")


def load_restricted(path: "str | os.PathLike", allow_stand_ins: bool = True) -> Any:
    """Unpickle ``path`` (lzma-compressed or plain) with :class:`RestrictedUnpickler`.

    :raises FileNotFoundError: if ``path`` does not exist.
    :raises UnsafePickleError: if the stream references any global outside the allow-list.
    :raises pickle.UnpicklingError: if the file is not a valid (lzma) pickle.
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"metric cache not found: {path}")
    try:
        with _open_maybe_lzma(path) as handle:
            return RestrictedUnpickler(handle, source=path, allow_stand_ins=allow_stand_ins).load()
    except UnsafePickleError:
        raise
    except (lzma.LZMAError, EOFError, pickle.UnpicklingError, ValueError, TypeError, AttributeError) as error:
        raise pickle.UnpicklingError(f"{path}: not a readable metric-cache pickle ({error})") from error


def load_official_metric_cache(path: "str | os.PathLike") -> Any:
    """Load an official navsim ``metric_cache.pkl`` (v2 or v1.1) as a stand-in ``MetricCache`` object graph."""
    obj = load_restricted(path)
    if not isinstance(obj, STAND_INS["navsim.planning.metric_caching.metric_cache.MetricCache"]):
        raise pickle.UnpicklingError(f"{os.fspath(path)}: top-level object is {type(obj).__name__}, not MetricCache")
    return obj
