"""NAVSIM submission pickles (``run_create_submission_pickle.py`` output): write and read, v2 or v1 layout.

Layouts (docs/evaluation.md, navsim-interface.md §9)::

    v2: {"team_name", "authors", "email", "institution", "country / region",
         "first_stage_predictions": [{token: Trajectory}], "second_stage_predictions": [{token: Trajectory}]}
    v1: the five metadata keys and "predictions": [{token: Trajectory}]

The file must load on a machine that has only the official navsim (Python 3.9, numpy 1.23), so every object
is written by class reference under the *official* paths: ``navsim.common.dataclasses.Trajectory`` (instance
dict ``{poses, trajectory_sampling}``) and nuPlan's
``nuplan.planning.simulation.trajectory.trajectory_sampling.TrajectorySampling`` (``{num_poses, time_horizon,
interval_length}``), and numpy arrays through ``numpy.core.multiarray._reconstruct`` (numpy 2 would write
``numpy._core``, which numpy 1.x cannot import). Reading uses a restricted unpickler that maps exactly those
paths to our classes and refuses every other global, so a malicious pickle cannot run code.
"""
from __future__ import annotations

import copyreg
import io
import os
import pickle
from dataclasses import dataclass, field
from typing import Any, Dict, Mapping, Optional

import numpy as np

from navsim_ext.common.trajectory import Trajectory, TrajectorySampling

METADATA_KEYS = ("team_name", "authors", "email", "institution", "country / region")
NAVSIM_TRAJECTORY_PATH = ("navsim.common.dataclasses", "Trajectory")
NUPLAN_SAMPLING_PATH = ("nuplan.planning.simulation.trajectory.trajectory_sampling", "TrajectorySampling")
PICKLE_PROTOCOL = 4  # the default of Python 3.8-3.13, readable by the Python 3.9 of a NAVSIM install

# numpy globals an array pickle needs, written under numpy 1.x's module names (numpy 2 still imports them)
_NUMPY_GLOBALS = {
    "_reconstruct": ("numpy.core.multiarray", "_reconstruct"),
    "scalar": ("numpy.core.multiarray", "scalar"),
    "ndarray": ("numpy", "ndarray"),
    "dtype": ("numpy", "dtype"),
}


@dataclass
class Submission:
    """A parsed submission: metadata, predictions per stage, and the layout it was read from."""

    metadata: Dict[str, Any]
    first_stage: Dict[str, Trajectory]
    second_stage: Dict[str, Trajectory] = field(default_factory=dict)
    version: str = "v2"


def _official_path(obj: Any) -> Optional[tuple]:
    """(module, name) under which ``obj`` (a class or function) must appear in the pickle, or None."""
    if obj is Trajectory:
        return NAVSIM_TRAJECTORY_PATH
    if obj is TrajectorySampling:
        return NUPLAN_SAMPLING_PATH
    module = getattr(obj, "__module__", "") or ""
    if module.startswith("numpy") and getattr(obj, "__name__", None) in _NUMPY_GLOBALS:
        return _NUMPY_GLOBALS[obj.__name__]
    return None


class _OfficialPathPickler(pickle._Pickler):  # pure-Python pickler: the only one whose save_global can be redirected
    """Pickles our Trajectory/TrajectorySampling (and numpy arrays) under the official class paths."""

    def reducer_override(self, obj: Any):
        # Write exactly the instance dicts the official dataclasses have, whatever else our objects carry.
        if type(obj) is Trajectory:
            state = {"poses": obj.poses, "trajectory_sampling": obj.trajectory_sampling}
            return copyreg.__newobj__, (Trajectory,), state
        if type(obj) is TrajectorySampling:
            state = {"num_poses": obj.num_poses, "time_horizon": obj.time_horizon, "interval_length": obj.interval_length}
            return copyreg.__newobj__, (TrajectorySampling,), state
        return NotImplemented

    def save_global(self, obj: Any, name: Optional[str] = None) -> None:
        path = _official_path(obj)
        if path is None:
            return super().save_global(obj, name)
        module, qualname = path
        if self.proto >= 4:
            self.save(module)
            self.save(qualname)
            self.write(pickle.STACK_GLOBAL)
        else:
            self.write(pickle.GLOBAL + f"{module}\n{qualname}\n".encode("utf-8"))
        self.memoize(obj)


def dumps_official(obj: Any) -> bytes:
    """Pickle ``obj`` so that it unpickles with only the official navsim/nuplan (and numpy 1.x) installed."""
    buffer = io.BytesIO()
    _OfficialPathPickler(buffer, protocol=PICKLE_PROTOCOL).dump(obj)
    return buffer.getvalue()


def _as_trajectory(token: str, value: Any) -> Trajectory:
    """Accept our Trajectory, an official one (navsim installed), or a (N, 3) array with 0.5 s spacing."""
    if type(value) is Trajectory:
        return value
    poses = getattr(value, "poses", value)
    sampling = getattr(value, "trajectory_sampling", None)
    poses = np.asarray(poses)
    if sampling is None:
        if poses.ndim != 2 or poses.shape[1] != 3:
            raise ValueError(f"prediction for token {token}: poses must be (num_poses, 3), got shape {poses.shape}")
        sampling = TrajectorySampling(num_poses=int(poses.shape[0]), interval_length=0.5)
    sampling = TrajectorySampling(
        num_poses=int(sampling.num_poses), time_horizon=float(sampling.time_horizon),
        interval_length=float(sampling.interval_length),
    )
    return Trajectory(poses, sampling)


def build_submission(
    first_stage: Mapping[str, Any],
    second_stage: Optional[Mapping[str, Any]] = None,
    metadata: Optional[Mapping[str, Any]] = None,
    version: str = "v2",
) -> Dict[str, Any]:
    """The submission dict of ``run_create_submission_pickle.py`` (v2) or its v1 layout.

    ``metadata`` keys: team_name, authors, email, institution and ``country`` or ``"country / region"``.
    """
    if version not in ("v1", "v2"):
        raise ValueError(f"submission version must be 'v1' or 'v2', got {version!r}")
    metadata = dict(metadata or {})
    if "country" in metadata and "country / region" not in metadata:
        metadata["country / region"] = metadata.pop("country")
    missing = [k for k in METADATA_KEYS if k not in metadata]
    if missing:
        raise ValueError(f"submission metadata lacks {missing} (NAVSIM requires {list(METADATA_KEYS)})")
    submission: Dict[str, Any] = {k: metadata[k] for k in METADATA_KEYS}
    first = {str(t): _as_trajectory(t, v) for t, v in first_stage.items()}
    if version == "v2":
        second = {str(t): _as_trajectory(t, v) for t, v in (second_stage or {}).items()}
        submission["first_stage_predictions"] = [first]
        submission["second_stage_predictions"] = [second]
    else:
        if second_stage:
            raise ValueError("a v1 submission has a single stage; got second-stage predictions")
        submission["predictions"] = [first]
    return submission


def write_submission(path: str, submission: Mapping[str, Any]) -> str:
    """Write ``submission`` (from :func:`build_submission`) atomically; returns the path."""
    data = dumps_official(dict(submission))
    directory = os.path.dirname(os.path.abspath(path))
    os.makedirs(directory, exist_ok=True)
    tmp = f"{path}.tmp{os.getpid()}"
    with open(tmp, "wb") as handle:
        handle.write(data)
    os.replace(tmp, path)
    return path


def _numpy_core_module(name: str):
    """``numpy._core.<name>`` (numpy 2) or ``numpy.core.<name>`` (numpy 1.x), without deprecation warnings."""
    import importlib

    try:
        return importlib.import_module(f"numpy._core.{name}")
    except ImportError:
        return importlib.import_module(f"numpy.core.{name}")


class _SubmissionUnpickler(pickle.Unpickler):
    """Restricted unpickler: official Trajectory/TrajectorySampling -> ours, numpy arrays; nothing else."""

    _ALLOWED = {
        NAVSIM_TRAJECTORY_PATH: Trajectory,
        NUPLAN_SAMPLING_PATH: TrajectorySampling,
        ("navsim_ext.common.trajectory", "Trajectory"): Trajectory,
        ("navsim_ext.common.trajectory", "TrajectorySampling"): TrajectorySampling,
        ("numpy", "ndarray"): np.ndarray,
        ("numpy", "dtype"): np.dtype,
        ("copyreg", "_reconstructor"): copyreg._reconstructor,
    }

    def __init__(self, handle, path: str):
        super().__init__(handle)
        self._path = path

    def find_class(self, module: str, name: str):
        if (module, name) in self._ALLOWED:
            return self._ALLOWED[(module, name)]
        if module in ("numpy.core.multiarray", "numpy._core.multiarray") and name in ("_reconstruct", "scalar"):
            return getattr(_numpy_core_module("multiarray"), name)
        if module in ("numpy.core.numeric", "numpy._core.numeric") and name == "_frombuffer":
            return _numpy_core_module("numeric")._frombuffer  # protocol-5 pickles of contiguous arrays
        raise pickle.UnpicklingError(
            f"{self._path}: refusing global {module}.{name}; a submission may only contain "
            "navsim Trajectory / nuPlan TrajectorySampling objects and numpy arrays"
        )


def _check_predictions(path: str, key: str, value: Any) -> Dict[str, Trajectory]:
    if not isinstance(value, list) or len(value) != 1 or not isinstance(value[0], dict):
        raise ValueError(f"{path}: '{key}' must be a list holding exactly one {{token: Trajectory}} dict (NAVSIM asserts this)")
    predictions = value[0]
    for token, trajectory in predictions.items():
        if not isinstance(token, str):
            raise ValueError(f"{path}: '{key}' has a non-string token {token!r}")
        if not isinstance(trajectory, Trajectory):
            raise ValueError(f"{path}: '{key}'[{token}] is a {type(trajectory).__name__}, not a Trajectory")
    return predictions


def read_submission(path: str) -> Submission:
    """Load a v2 or v1 submission pickle (layout detected from its keys) without navsim or nuplan."""
    if not os.path.isfile(path):
        raise FileNotFoundError(f"submission file {path} does not exist")
    with open(path, "rb") as handle:
        try:
            data = _SubmissionUnpickler(handle, path).load()
        except pickle.UnpicklingError:
            raise
        except Exception as error:  # truncated / not a pickle
            raise ValueError(f"{path}: not a readable submission pickle ({type(error).__name__}: {error})") from error
    if not isinstance(data, dict):
        raise ValueError(f"{path}: a submission is a dict, got {type(data).__name__}")
    metadata = {k: data[k] for k in METADATA_KEYS if k in data}
    if "first_stage_predictions" in data:
        first = _check_predictions(path, "first_stage_predictions", data["first_stage_predictions"])
        second_raw = data.get("second_stage_predictions", [{}])
        second = _check_predictions(path, "second_stage_predictions", second_raw)
        return Submission(metadata, first, second, "v2")
    if "predictions" in data:
        return Submission(metadata, _check_predictions(path, "predictions", data["predictions"]), {}, "v1")
    raise ValueError(f"{path}: no 'first_stage_predictions' (v2) or 'predictions' (v1) key; keys are {sorted(data)}")
