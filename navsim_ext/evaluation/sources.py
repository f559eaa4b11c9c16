"""Where trajectories come from: an agent (``run_pdm_score``), a submission pickle (``run_pdm_score_from_submission``)
or a trajectories file; plus the split (scene filter over the logs) that says which tokens to score.

Every source is a small picklable description; ``open()`` builds the heavy parts (agent, scene loader, file
contents) inside the worker process, once per process. ``trajectories(log_name, tokens)`` yields
``(token, Trajectory | TokenFailure)``; a failure never stops the run.

Trajectories file formats (docs/evaluation.md):
* ``.npz``: ``tokens`` (N,) str, ``poses`` (N, P, 3) float (x, y, heading, rear-axle ego frame), optional scalar
  ``interval_length`` (default 0.5 s; P * interval_length must cover the 4 s horizon).
* ``.json``: ``{"interval_length": 0.5, "trajectories": {token: [[x, y, heading], ...]}}``.
"""
from __future__ import annotations

import copy
import hashlib
import json
import os
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any, Dict, Iterator, List, Mapping, Optional, Tuple, Union

import numpy as np

from navsim_ext.common.trajectory import Trajectory, TrajectorySampling

SCORED_HORIZON_S = 4.0  # the scorer simulates 4 s (40 x 0.1 s); a shorter plan is rejected, not held


@dataclass(frozen=True)
class TokenFailure:
    """Why a token has no usable trajectory; becomes a ``valid=False`` row with this reason."""

    reason: str


def check_trajectory(token: str, trajectory: Any, horizon_s: float = SCORED_HORIZON_S) -> Union[Trajectory, TokenFailure]:
    """Validate an agent/submission output; a :class:`TokenFailure` names the problem (shape, length, NaN/inf)."""
    poses = getattr(trajectory, "poses", None)
    sampling = getattr(trajectory, "trajectory_sampling", None)
    if poses is None or sampling is None:
        return TokenFailure(f"bad trajectory type: token {token} got {type(trajectory).__name__}, expected Trajectory")
    try:
        poses = np.asarray(poses, dtype=np.float64)
    except (TypeError, ValueError) as error:
        return TokenFailure(f"wrong-shape trajectory: token {token} poses are not numeric ({error})")
    if poses.ndim != 2 or poses.shape[1] != 3:
        return TokenFailure(f"wrong-shape trajectory: token {token} poses have shape {poses.shape}, expected (num_poses, 3)")
    interval = float(getattr(sampling, "interval_length", float("nan")))
    if not np.isfinite(interval) or interval <= 0:
        return TokenFailure(f"wrong-shape trajectory: token {token} has interval_length {interval}")
    if poses.shape[0] * interval < horizon_s - 1e-6:
        return TokenFailure(
            f"short trajectory: token {token} has {poses.shape[0]} poses x {interval} s = "
            f"{poses.shape[0] * interval:.2f} s < {horizon_s} s"
        )
    bad = int(np.count_nonzero(~np.isfinite(poses)))
    if bad:
        return TokenFailure(f"non-finite trajectory: token {token} has {bad} NaN/inf pose values")
    if type(trajectory) is Trajectory:
        return trajectory
    ours = TrajectorySampling(num_poses=int(poses.shape[0]), interval_length=interval)
    return Trajectory(np.asarray(trajectory.poses), ours)


def _instantiate(config: Any) -> Any:
    if isinstance(config, Mapping) and "_target_" in config:
        from hydra.utils import instantiate

        return instantiate(dict(config))
    return config


def _scene_loader(data_path: str, sensor_path: Optional[str], scene_filter: Any, sensor_config: Any):
    """The ``SceneLoader`` for the maps in use (``compat.scene_loader_class``; v2 keyword names fit both)."""
    from pathlib import Path

    from navsim_ext.compat import scene_loader_class

    return scene_loader_class()(
        data_path=Path(data_path), original_sensor_path=Path(sensor_path) if sensor_path else None,
        scene_filter=scene_filter, sensor_config=sensor_config,
    )


@dataclass
class SceneSplit:
    """The tokens to score: ``SceneLoader(navsim_log_path, scene_filter)`` (config dict with ``_target_`` or object)."""

    navsim_log_path: str
    scene_filter: Any
    original_sensor_path: Optional[str] = None

    def filter_for(self, log_name: Optional[str] = None, tokens: Optional[List[str]] = None) -> Any:
        scene_filter = copy.deepcopy(_instantiate(self.scene_filter))
        if log_name is not None:
            scene_filter.log_names = [log_name]
        if tokens is not None:
            scene_filter.tokens = list(tokens)
        return scene_filter

    def tokens_per_log(self) -> "OrderedDict[str, List[str]]":
        from navsim_ext.compat import SensorConfig

        loader = _scene_loader(self.navsim_log_path, None, self.filter_for(), SensorConfig.build_no_sensors())
        per_log = loader.get_tokens_list_per_log()
        return OrderedDict((log, list(per_log[log])) for log in sorted(per_log))

    def fingerprint(self) -> Dict[str, Any]:
        scene_filter = self.scene_filter
        if not isinstance(scene_filter, Mapping):
            scene_filter = {k: v for k, v in vars(scene_filter).items() if not k.startswith("_")}
        return {"navsim_log_path": os.path.abspath(self.navsim_log_path), "scene_filter": _jsonable(scene_filter)}


def _file_sha256(path: str) -> str:
    """Content hash of a predictions file: a rewritten file of the same size must not resume stale journal rows."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _jsonable(value: Any) -> Any:
    return json.loads(json.dumps(value, default=lambda v: v.tolist() if hasattr(v, "tolist") else repr(v), sort_keys=True))


class TrajectorySource:
    """Base class. ``provided_tokens()`` is None for an agent (it plans any scene) or the tokens a file holds."""

    kind = "abstract"

    def fingerprint(self) -> Dict[str, Any]:
        raise NotImplementedError

    def provided_tokens(self) -> Optional[List[str]]:
        return None

    def open(self) -> "OpenedSource":
        raise NotImplementedError


class OpenedSource:
    def trajectories(self, log_name: str, tokens: List[str]) -> Iterator[Tuple[str, Union[Trajectory, TokenFailure]]]:
        raise NotImplementedError


class AgentSource(TrajectorySource):
    """Runs ``agent.compute_trajectory`` on the split's scenes (``(agent_input, scene)`` when ``requires_scene``)."""

    kind = "agent"

    def __init__(self, agent_config: Mapping[str, Any], split: SceneSplit):
        if not isinstance(agent_config, Mapping) or "_target_" not in agent_config:
            raise ValueError(f"agent_config must be a Hydra config dict with _target_, got {agent_config!r}")
        self.agent_config = _jsonable(dict(agent_config))
        self.split = split

    def fingerprint(self) -> Dict[str, Any]:
        return {"kind": self.kind, "agent": self.agent_config}

    def open(self) -> "OpenedSource":
        return _OpenedAgent(self)


class _OpenedAgent(OpenedSource):
    def __init__(self, source: AgentSource):
        self.source = source
        self.agent = _instantiate(source.agent_config)
        self.agent.initialize()
        self.sensor_config = self.agent.get_sensor_config()

    def trajectories(self, log_name, tokens):
        split = self.source.split
        try:
            loader = _scene_loader(
                split.navsim_log_path, split.original_sensor_path, split.filter_for(log_name, tokens), self.sensor_config
            )
            available = set(loader.tokens)
        except Exception as error:  # a broken log must not stop the run
            for token in tokens:
                yield token, TokenFailure(f"scene loading failed: log {log_name}: {type(error).__name__}: {error}")
            return
        for token in tokens:
            if token not in available:
                yield token, TokenFailure(f"missing scene: token {token} not found in log {log_name}")
                continue
            try:
                agent_input = loader.get_agent_input_from_token(token)
                if getattr(self.agent, "requires_scene", False):
                    trajectory = self.agent.compute_trajectory(agent_input, loader.get_scene_from_token(token))
                else:
                    trajectory = self.agent.compute_trajectory(agent_input)
            except Exception as error:
                yield token, TokenFailure(f"agent raised: {type(error).__name__}: {error}")
                continue
            yield token, check_trajectory(token, trajectory)


class _MappingOpened(OpenedSource):
    def __init__(self, predictions: Mapping[str, Any], what: str):
        self.predictions = predictions
        self.what = what

    def trajectories(self, log_name, tokens):
        for token in tokens:
            if token not in self.predictions:
                yield token, TokenFailure(f"missing prediction: token {token} is not in the {self.what}")
            else:
                yield token, check_trajectory(token, self.predictions[token])


class SubmissionSource(TrajectorySource):
    """A NAVSIM submission pickle (v2 ``first_stage_predictions`` or v1 ``predictions``)."""

    kind = "submission"

    def __init__(self, path: str):
        self.path = os.path.abspath(path)
        self._submission = None

    def __getstate__(self):
        return {"path": self.path, "_submission": None}  # workers re-read the file instead of receiving it

    def _load(self):
        if self._submission is None:
            from navsim_ext.submission import read_submission

            self._submission = read_submission(self.path)
        return self._submission

    def fingerprint(self):
        return {"kind": self.kind, "path": self.path, "sha256": _file_sha256(self.path)}

    def provided_tokens(self):
        return list(self._load().first_stage)

    def second_stage_tokens(self) -> List[str]:
        return list(self._load().second_stage)

    def open(self):
        return _MappingOpened(self._load().first_stage, f"submission {self.path}")


def read_trajectories_file(path: str) -> Dict[str, Trajectory]:
    """Read a ``.npz`` or ``.json`` trajectories file (formats in the module docstring)."""
    if not os.path.isfile(path):
        raise FileNotFoundError(f"trajectories file {path} does not exist")
    if path.endswith(".npz"):
        with np.load(path, allow_pickle=False) as data:
            if "tokens" not in data or "poses" not in data:
                raise ValueError(f"{path}: an .npz trajectories file needs arrays 'tokens' and 'poses', has {list(data)}")
            tokens = [str(t) for t in data["tokens"]]
            poses = np.asarray(data["poses"])
            interval = float(data["interval_length"]) if "interval_length" in data else 0.5
        if poses.ndim != 3 or poses.shape[0] != len(tokens):
            raise ValueError(f"{path}: 'poses' must be (N, P, 3) with N = len(tokens) = {len(tokens)}, got {poses.shape}")
        raw = {t: poses[i] for i, t in enumerate(tokens)}
    elif path.endswith(".json"):
        with open(path, encoding="utf-8") as handle:
            data = json.load(handle)
        if not isinstance(data, dict) or "trajectories" not in data:
            raise ValueError(f"{path}: a .json trajectories file is {{'interval_length': s, 'trajectories': {{token: poses}}}}")
        interval = float(data.get("interval_length", 0.5))
        raw = {str(t): np.asarray(p, dtype=np.float64) for t, p in data["trajectories"].items()}
    else:
        raise ValueError(f"{path}: trajectories files end in .npz or .json")
    out: Dict[str, Any] = {}
    for token, poses in raw.items():
        num = int(poses.shape[0]) if poses.ndim >= 1 and poses.shape[0] > 0 else 1
        # keep malformed poses as they are: check_trajectory turns them into failure rows with the reason
        out[token] = _LooseTrajectory(poses, TrajectorySampling(num_poses=num, interval_length=interval))
    return out


@dataclass
class _LooseTrajectory:
    """A file entry not yet validated (a ``Trajectory`` would refuse bad shapes before we can report them)."""

    poses: np.ndarray
    trajectory_sampling: TrajectorySampling


class TrajectoryFileSource(TrajectorySource):
    kind = "trajectories_file"

    def __init__(self, path: str):
        self.path = os.path.abspath(path)
        self._data = None

    def __getstate__(self):
        return {"path": self.path, "_data": None}

    def _load(self):
        if self._data is None:
            self._data = read_trajectories_file(self.path)
        return self._data

    def fingerprint(self):
        return {"kind": self.kind, "path": self.path, "sha256": _file_sha256(self.path)}

    def provided_tokens(self):
        return list(self._load())

    def open(self):
        return _MappingOpened(self._load(), f"trajectories file {self.path}")


_OPENED: Dict[str, OpenedSource] = {}  # per worker process: agents are built and initialised once


def open_source(source: TrajectorySource) -> OpenedSource:
    key = json.dumps(source.fingerprint(), sort_keys=True)
    if key not in _OPENED:
        _OPENED[key] = source.open()
    return _OPENED[key]
