"""Reading one OpenScene log frame dict (navsim-interface.md §4.2) with errors that name the frame.

Every accessor here raises :class:`DataError` naming the frame token, the log and the problem, instead of a
bare ``KeyError`` deep inside the loader.
"""
from __future__ import annotations

import contextlib
from typing import Any, Dict, Iterator, Optional

import numpy as np

from navsim_ext.common.errors import DataError, MissingKeyError
from navsim_ext.common.se2 import quaternion_yaw

# keys read to filter scenes and build an AgentInput (present in every OpenScene split, also private test data)
AGENT_INPUT_KEYS = (
    "token",
    "timestamp",
    "log_name",
    "scene_token",
    "map_location",
    "roadblock_ids",
    "traffic_lights",
    "driving_command",
    "ego2global_translation",
    "ego2global_rotation",
    "ego_dynamic_state",
    "lidar_path",
    "cams",
)
ANNOTATION_KEYS = ("gt_boxes", "gt_names", "gt_velocity_3d", "instance_tokens", "track_tokens")


def describe_frame(frame: Dict[str, Any], source: Optional[str] = None) -> str:
    """``"frame <token> (log <name>[, file <source>])"`` for error messages."""
    token = frame.get("token", "<no token>") if isinstance(frame, dict) else "<not a dict>"
    log = frame.get("log_name", "<unknown log>") if isinstance(frame, dict) else "<unknown log>"
    where = f"log {log}" + (f", file {source}" if source else "")
    return f"frame {token} ({where})"


def check_frame_dict(frame: Any, source: Optional[str] = None, index: Optional[int] = None) -> None:
    """Raise :class:`DataError` unless ``frame`` is a dict holding every key the loader reads."""
    at = f" at index {index}" if index is not None else ""
    if not isinstance(frame, dict):
        raise DataError(f"{source or 'log'}: entry{at} is a {type(frame).__name__}, expected a frame dict")
    missing = [k for k in AGENT_INPUT_KEYS if k not in frame]
    if missing:
        raise MissingKeyError(f"{describe_frame(frame, source)}{at}: frame dict lacks keys {missing}")


@contextlib.contextmanager
def frame_context(frame: Dict[str, Any], source: Optional[str] = None) -> Iterator[None]:
    """Prefix any :class:`DataError` raised inside with the frame's description."""
    try:
        yield
    except DataError as err:
        raise type(err)(f"{describe_frame(frame, source)}: {err}") from err
    except KeyError as err:
        raise MissingKeyError(f"{describe_frame(frame, source)}: frame dict lacks key {err}") from err


def _vector(frame: Dict[str, Any], key: str, length: int, dtype) -> np.ndarray:
    if key not in frame:
        raise MissingKeyError(f"frame dict lacks key {key!r}")
    try:
        value = np.asarray(frame[key], dtype=dtype).reshape(-1)
    except (TypeError, ValueError) as err:
        raise DataError(f"{key!r} is not numeric: {frame[key]!r}") from err
    if value.shape[0] < length:
        raise DataError(f"{key!r} must have at least {length} entries, got {value.shape[0]}")
    return value


def global_ego_pose(frame: Dict[str, Any]) -> np.ndarray:
    """(3,) float64 global (x, y, yaw) from ``ego2global_translation`` and the ``ego2global_rotation`` quaternion."""
    translation = _vector(frame, "ego2global_translation", 2, np.float64)
    rotation = _vector(frame, "ego2global_rotation", 4, np.float64)
    if rotation.shape[0] != 4:
        raise DataError(f"'ego2global_rotation' must be a (w, x, y, z) quaternion, got {rotation.shape[0]} entries")
    try:
        yaw = quaternion_yaw(rotation)
    except ValueError as err:
        raise DataError(f"'ego2global_rotation': {err}") from err
    return np.array([translation[0], translation[1], yaw], dtype=np.float64)


def ego_dynamics(frame: Dict[str, Any]):
    """((2,) velocity, (2,) acceleration) float32 from ``ego_dynamic_state = [vx, vy, ax, ay]`` (ego frame)."""
    state = _vector(frame, "ego_dynamic_state", 4, np.float64)
    return np.array(state[:2], dtype=np.float32), np.array(state[2:4], dtype=np.float32)


def driving_command(frame: Dict[str, Any]) -> np.ndarray:
    """The (4,) one-hot [left, straight, right, unknown] command, as stored."""
    command = frame.get("driving_command")
    if command is None or np.asarray(command).reshape(-1).shape[0] != 4:
        raise DataError(f"'driving_command' must be a 4-vector one-hot, got {command!r}")
    return command


def annotations_dict(frame: Dict[str, Any]) -> Dict[str, Any]:
    """The ``anns`` dict, checked for all keys; missing in test-only splits (no ground truth)."""
    if "anns" not in frame:
        raise MissingKeyError(
            "frame dict has no 'anns' (this split carries no ground truth; only agent inputs can be built)"
        )
    anns = frame["anns"]
    missing = [k for k in ANNOTATION_KEYS if k not in anns]
    if missing:
        raise MissingKeyError(f"'anns' lacks keys {missing}")
    return anns
