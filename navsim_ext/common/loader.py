"""OpenScene scene loader with NAVSIM v2's API (``navsim.common.dataloader``; navsim-interface.md §4.4).

Log pickles are read once at construction to choose scenes; sensors are read from disk only when a scene or
agent input is requested, and only those the ``SensorConfig`` asks for.
"""
from __future__ import annotations

import pickle
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple

from navsim_ext.common.errors import DataError, MissingDataError, UnknownTokenError
from navsim_ext.common.frame_dict import check_frame_dict
from navsim_ext.common.dataclasses import AgentInput, Scene, SceneFilter, SensorConfig

FrameDicts = List[Dict[str, Any]]


def load_log(log_path: Path) -> FrameDicts:
    """Frame dicts of one log pickle, each checked for the keys the loader reads."""
    log_path = Path(log_path)
    if not log_path.is_file():
        raise MissingDataError(f"log pickle not found: {log_path}")
    try:
        with open(log_path, "rb") as handle:
            frames = pickle.load(handle)
    except Exception as err:  # unpickling can fail with almost any exception type on corrupt bytes
        raise DataError(f"log pickle {log_path} is corrupt or not a pickle ({type(err).__name__}: {err})") from err
    if not isinstance(frames, list):
        raise DataError(f"log pickle {log_path} holds a {type(frames).__name__}, expected a list of frame dicts")
    for index, frame in enumerate(frames):
        check_frame_dict(frame, source=str(log_path), index=index)
    return frames


def _windows(frames: FrameDicts, num_frames: int, frame_interval: int) -> List[FrameDicts]:
    return [frames[start : start + num_frames] for start in range(0, len(frames), frame_interval)]


def filter_scenes(data_path: Path, scene_filter: SceneFilter) -> Tuple[Dict[str, FrameDicts], Dict[str, str]]:
    """Cut every log into windows and keep those ``scene_filter`` selects (NAVSIM ``filter_scenes``).

    Returns ``{scene token: frame dicts}`` in selection order and ``{token of a window's last frame: scene
    token}`` (v2, used to attach synthetic second-stage scenes). Logs are visited in sorted file-name order
    (NAVSIM uses directory order, which is filesystem-dependent; only ``max_scenes`` makes this visible).
    """
    data_path = Path(data_path)
    if not data_path.is_dir():
        raise MissingDataError(f"log folder (data_path) not found: {data_path}")
    log_files = sorted(p for p in data_path.iterdir() if p.suffix == ".pkl")
    if scene_filter.log_names is not None:
        wanted = set(scene_filter.log_names)
        log_files = [p for p in log_files if p.stem in wanted]
    wanted_tokens = set(scene_filter.tokens) if scene_filter.tokens is not None else None
    current_index = scene_filter.num_history_frames - 1
    scenes: Dict[str, FrameDicts] = {}
    final_frame_to_scene: Dict[str, str] = {}
    for log_path in log_files:
        frames = load_log(log_path)
        for window in _windows(frames, scene_filter.num_frames, scene_filter.frame_interval):
            if len(window) < scene_filter.num_frames:
                continue
            if scene_filter.has_route and len(window[current_index]["roadblock_ids"]) == 0:
                continue
            token = window[current_index]["token"]
            if wanted_tokens is not None and token not in wanted_tokens:
                continue
            scenes[token] = window
            final_frame_to_scene[window[-1]["token"]] = token
            if scene_filter.max_scenes is not None and len(scenes) >= scene_filter.max_scenes:
                return scenes, final_frame_to_scene
    return scenes, final_frame_to_scene


def filter_synthetic_scenes(
    data_path: Path, scene_filter: SceneFilter, stage1_final_frame_tokens: Dict[str, str]
) -> Dict[str, Tuple[Path, str]]:
    """Synthetic (v2 second-stage) scene pickles selected by ``scene_filter``: ``{token: (file, log_name)}``.

    A scene listed in ``synthetic_scene_tokens`` is kept even if unrelated to the loaded logs; without that
    list, a scene is kept when its ``corresponding_original_scene`` is the last frame of a selected window.
    ``log_names`` applies in both cases.
    """
    data_path = Path(data_path)
    if not data_path.is_dir():
        raise MissingDataError(f"synthetic scene folder not found: {data_path}")
    wanted = set(scene_filter.synthetic_scene_tokens) if scene_filter.synthetic_scene_tokens is not None else None
    logs = set(scene_filter.log_names) if scene_filter.log_names is not None else None
    selected: Dict[str, Tuple[Path, str]] = {}
    for path in sorted(p for p in data_path.iterdir() if p.suffix == ".pkl"):
        try:
            with open(path, "rb") as handle:
                metadata = pickle.load(handle)["scene_metadata"]
            token, log_name = metadata["initial_token"], metadata["log_name"]
        except Exception as err:  # corrupt bytes can raise almost anything while unpickling
            raise DataError(f"synthetic scene pickle {path} is corrupt ({type(err).__name__}: {err})") from err
        if wanted is not None and token not in wanted:
            continue
        if logs is not None and log_name not in logs:
            continue
        if wanted is None and metadata.get("corresponding_original_scene") not in stage1_final_frame_tokens:
            continue
        selected[token] = (path, log_name)
    return selected


class SceneLoader:
    """Scenes and agent inputs of one OpenScene split, selected by a ``SceneFilter`` (NAVSIM v2 signature)."""

    def __init__(
        self,
        data_path: Path,
        original_sensor_path: Path,
        scene_filter: SceneFilter,
        synthetic_sensor_path: Optional[Path] = None,
        synthetic_scenes_path: Optional[Path] = None,
        sensor_config: SensorConfig = SensorConfig.build_no_sensors(),
    ):
        self.scene_frames_dicts, self._final_frame_to_scene = filter_scenes(Path(data_path), scene_filter)
        self._data_path = Path(data_path)
        self._original_sensor_path = Path(original_sensor_path) if original_sensor_path is not None else None
        self._synthetic_sensor_path = Path(synthetic_sensor_path) if synthetic_sensor_path is not None else None
        self._scene_filter = scene_filter
        self._sensor_config = sensor_config
        if scene_filter.include_synthetic_scenes:
            if synthetic_scenes_path is None:
                raise ValueError("SceneFilter.include_synthetic_scenes is set but synthetic_scenes_path is None")
            self.synthetic_scenes = filter_synthetic_scenes(
                Path(synthetic_scenes_path), scene_filter, self._final_frame_to_scene
            )
        else:
            self.synthetic_scenes = {}
        self.synthetic_scenes_tokens = set(self.synthetic_scenes)

    @property
    def tokens(self) -> List[str]:
        """Scene tokens: first-stage (log) scenes in selection order, then synthetic ones."""
        return list(self.scene_frames_dicts) + list(self.synthetic_scenes)

    @property
    def tokens_stage_one(self) -> List[str]:
        return list(self.scene_frames_dicts)

    def _stage_two(self, initial_tokens: Optional[List[str]]) -> Optional[List[str]]:
        if initial_tokens is None:
            return None
        allowed = set(initial_tokens)
        return [token for token in self.synthetic_scenes if token in allowed]

    @property
    def reactive_tokens_stage_two(self) -> Optional[List[str]]:
        return self._stage_two(self._scene_filter.reactive_synthetic_initial_tokens)

    @property
    def non_reactive_tokens_stage_two(self) -> Optional[List[str]]:
        return self._stage_two(self._scene_filter.non_reactive_synthetic_initial_tokens)

    @property
    def reactive_tokens(self) -> List[str]:
        return self.tokens_stage_one + (self.reactive_tokens_stage_two or [])

    @property
    def non_reactive_tokens(self) -> List[str]:
        return self.tokens_stage_one + (self.non_reactive_tokens_stage_two or [])

    def __len__(self) -> int:
        return len(self.tokens)

    def __getitem__(self, index: int) -> str:
        return self.tokens[index]

    def _check_token(self, token: str) -> None:
        if token not in self.scene_frames_dicts and token not in self.synthetic_scenes:
            raise UnknownTokenError(
                f"token {token!r} is not a scene of this loader ({len(self)} scenes from {self._data_path}; "
                "it may be in another split, filtered out by the SceneFilter, or not a current-frame token)"
            )

    def get_scene_from_token(self, token: str) -> Scene:
        """Full scene (history + future, annotations, map) of ``token``; sensors as the sensor config asks."""
        self._check_token(token)
        if token in self.synthetic_scenes:
            return Scene.load_from_disk(self.synthetic_scenes[token][0], self._synthetic_sensor_path, self._sensor_config)
        return Scene.from_scene_dict_list(
            self.scene_frames_dicts[token],
            self._original_sensor_path,
            num_history_frames=self._scene_filter.num_history_frames,
            num_future_frames=self._scene_filter.num_future_frames,
            sensor_config=self._sensor_config,
        )

    def get_agent_input_from_token(self, token: str) -> AgentInput:
        """What an agent sees for scene ``token`` (history frames only)."""
        self._check_token(token)
        if token in self.synthetic_scenes:
            return self.get_scene_from_token(token).get_agent_input()
        return AgentInput.from_scene_dict_list(
            self.scene_frames_dicts[token],
            self._original_sensor_path,
            num_history_frames=self._scene_filter.num_history_frames,
            sensor_config=self._sensor_config,
        )

    def get_tokens_list_per_log(self) -> Dict[str, List[str]]:
        """``{log name: [scene tokens]}``, first-stage then synthetic scenes."""
        per_log: Dict[str, List[str]] = {}
        for token, frames in self.scene_frames_dicts.items():
            per_log.setdefault(frames[0]["log_name"], []).append(token)
        for token, (_, log_name) in self.synthetic_scenes.items():
            per_log.setdefault(log_name, []).append(token)
        return per_log
