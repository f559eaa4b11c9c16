"""Ego state, agent input and scene dataclasses of ``navsim.common.dataclasses`` (v2 field names).

Poses inside a ``Scene`` are global (x, y, heading); inside an ``AgentInput`` and a ``Trajectory`` they are
relative to the current frame (index ``num_history_frames - 1``), rear-axle ego frame.
"""
from __future__ import annotations

import pickle
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple

import numpy as np

from navsim_ext.common import frame_dict as fd
from navsim_ext.common.errors import DataError, MissingDataError
from navsim_ext.common.map_api import resolve_map_api
from navsim_ext.common.se2 import absolute_to_relative_poses
from navsim_ext.common.sensors import Cameras, Lidar, SensorConfig
from navsim_ext.common.trajectory import NAVSIM_INTERVAL_LENGTH, Trajectory, TrajectorySampling


@dataclass
class EgoStatus:
    """Ego state of one frame: pose (3,) x, y, heading; velocity/acceleration (2,) ego frame; command (4,)."""

    ego_pose: np.ndarray
    ego_velocity: np.ndarray
    ego_acceleration: np.ndarray
    driving_command: np.ndarray  # one-hot [left, straight, right, unknown]
    in_global_frame: bool = False


@dataclass
class AgentInput:
    """What an agent sees: one entry per history frame in time order; index -1 is the current frame."""

    ego_statuses: List[EgoStatus]
    cameras: List[Cameras]
    lidars: List[Lidar]

    @classmethod
    def from_scene_dict_list(
        cls,
        scene_dict_list: List[Dict[str, Any]],
        sensor_blobs_path: Path,
        num_history_frames: int,
        sensor_config: SensorConfig,
    ) -> "AgentInput":
        """Build from log frame dicts (NAVSIM ``AgentInput.from_scene_dict_list``); poses float32, local."""
        if len(scene_dict_list) < num_history_frames:
            raise DataError(f"scene has {len(scene_dict_list)} frames, fewer than num_history_frames={num_history_frames}")
        history = scene_dict_list[:num_history_frames]
        global_poses = []
        for frame in history:
            with fd.frame_context(frame):
                global_poses.append(fd.global_ego_pose(frame))
        local_poses = absolute_to_relative_poses(global_poses[-1], np.stack(global_poses))
        ego_statuses, cameras, lidars = [], [], []
        for index, frame in enumerate(history):
            with fd.frame_context(frame):
                velocity, acceleration = fd.ego_dynamics(frame)
                ego_statuses.append(
                    EgoStatus(
                        ego_pose=np.array(local_poses[index], dtype=np.float32),
                        ego_velocity=velocity,
                        ego_acceleration=acceleration,
                        driving_command=fd.driving_command(frame),
                    )
                )
                sensor_names = sensor_config.get_sensors_at_iteration(index)
                cameras.append(Cameras.from_camera_dict(sensor_blobs_path, frame["cams"], sensor_names))
                lidars.append(Lidar.from_paths(sensor_blobs_path, Path(frame["lidar_path"]), sensor_names))
        return cls(ego_statuses, cameras, lidars)


@dataclass
class Annotations:
    """Boxes of one frame: ``boxes`` (n, 7) ego frame (``BoundingBoxIndex``), names, (n, 3) velocities, tokens."""

    boxes: np.ndarray
    names: List[str]
    velocity_3d: np.ndarray
    instance_tokens: List[str]
    track_tokens: List[str]

    def __post_init__(self) -> None:
        lengths = {name: len(value) for name, value in vars(self).items()}
        if len(set(lengths.values())) != 1:
            raise DataError(f"Annotations fields have different lengths: {lengths}")


@dataclass
class SceneMetadata:
    """Identity of a scene; ``initial_token`` (the current frame's token) is the scene id."""

    log_name: str
    scene_token: str
    map_name: str
    initial_token: str
    num_history_frames: int
    num_future_frames: int
    corresponding_original_scene: Optional[str] = None  # v2: synthetic scenes only
    corresponding_original_initial_token: Optional[str] = None


@dataclass
class Frame:
    """One 2 Hz key frame; ``ego_status`` is global (``in_global_frame=True``)."""

    token: str
    timestamp: int
    roadblock_ids: List[str]
    traffic_lights: List[Tuple[str, bool]]  # (lane connector id, is red)
    annotations: Optional[Annotations]
    ego_status: EgoStatus
    lidar: Lidar
    cameras: Cameras


def _global_ego_status(frame: Dict[str, Any]) -> EgoStatus:
    velocity, acceleration = fd.ego_dynamics(frame)
    return EgoStatus(
        ego_pose=fd.global_ego_pose(frame),
        ego_velocity=velocity,
        ego_acceleration=acceleration,
        driving_command=fd.driving_command(frame),
        in_global_frame=True,
    )


def _annotations(frame: Dict[str, Any]) -> Annotations:
    anns = fd.annotations_dict(frame)
    return Annotations(
        boxes=anns["gt_boxes"],
        names=anns["gt_names"],
        velocity_3d=anns["gt_velocity_3d"],
        instance_tokens=anns["instance_tokens"],
        track_tokens=anns["track_tokens"],
    )


def _local_trajectory(origin: np.ndarray, global_poses: List[np.ndarray]) -> Trajectory:
    local = absolute_to_relative_poses(origin, np.stack(global_poses).astype(np.float64))
    return Trajectory(local, TrajectorySampling(num_poses=len(local), interval_length=NAVSIM_INTERVAL_LENGTH))


@dataclass
class Scene:
    """History + future frames of one window, its metadata and map (``map_api`` None if no map resolves)."""

    scene_metadata: SceneMetadata
    map_api: Any
    frames: List[Frame]
    extended_traffic_light_data: Optional[List[Any]] = None  # v2: future data of synthetic scenes
    extended_detections_tracks: Optional[List[Any]] = None

    def get_future_trajectory(self, num_trajectory_frames: Optional[int] = None) -> Trajectory:
        """Poses of the next ``num_trajectory_frames`` (default ``num_future_frames``) frames, current frame's frame."""
        if num_trajectory_frames is None:
            num_trajectory_frames = self.scene_metadata.num_future_frames
        current = self.scene_metadata.num_history_frames - 1
        last = current + num_trajectory_frames
        if num_trajectory_frames < 1 or last >= len(self.frames):
            raise ValueError(
                f"scene {self.scene_metadata.initial_token}: cannot take {num_trajectory_frames} future frames "
                f"after frame {current} of {len(self.frames)}"
            )
        poses = [self.frames[i].ego_status.ego_pose for i in range(current + 1, last + 1)]
        return _local_trajectory(self.frames[current].ego_status.ego_pose, poses)

    def get_history_trajectory(self, num_trajectory_frames: Optional[int] = None) -> Trajectory:
        """Poses of the first ``num_trajectory_frames`` (default all history) frames, relative to the last of them."""
        if num_trajectory_frames is None:
            num_trajectory_frames = self.scene_metadata.num_history_frames
        if not 1 <= num_trajectory_frames <= len(self.frames):
            raise ValueError(f"scene {self.scene_metadata.initial_token}: bad history length {num_trajectory_frames}")
        poses = [self.frames[i].ego_status.ego_pose for i in range(num_trajectory_frames)]
        return _local_trajectory(poses[-1], poses)

    def get_agent_input(self) -> AgentInput:
        """The agent's view of this scene: history ego statuses (local float64 poses) and loaded sensors."""
        local_poses = self.get_history_trajectory().poses
        ego_statuses, cameras, lidars = [], [], []
        for index in range(self.scene_metadata.num_history_frames):
            frame = self.frames[index]
            ego_statuses.append(
                EgoStatus(
                    ego_pose=local_poses[index],
                    ego_velocity=frame.ego_status.ego_velocity,
                    ego_acceleration=frame.ego_status.ego_acceleration,
                    driving_command=frame.ego_status.driving_command,
                )
            )
            cameras.append(frame.cameras)
            lidars.append(frame.lidar)
        return AgentInput(ego_statuses, cameras, lidars)

    @classmethod
    def from_scene_dict_list(
        cls,
        scene_dict_list: List[Dict[str, Any]],
        sensor_blobs_path: Path,
        num_history_frames: int,
        num_future_frames: int,
        sensor_config: SensorConfig,
    ) -> "Scene":
        """Build from log frame dicts (NAVSIM ``Scene.from_scene_dict_list``)."""
        if len(scene_dict_list) < num_history_frames:
            raise DataError(f"scene has {len(scene_dict_list)} frames, fewer than num_history_frames={num_history_frames}")
        current = scene_dict_list[num_history_frames - 1]
        with fd.frame_context(current):
            metadata = SceneMetadata(
                log_name=current["log_name"],
                scene_token=current["scene_token"],
                map_name=current["map_location"],
                initial_token=current["token"],
                num_history_frames=num_history_frames,
                num_future_frames=num_future_frames,
            )
        frames = []
        for index, frame in enumerate(scene_dict_list):
            with fd.frame_context(frame):
                sensor_names = sensor_config.get_sensors_at_iteration(index)
                frames.append(
                    Frame(
                        token=frame["token"],
                        timestamp=frame["timestamp"],
                        roadblock_ids=frame["roadblock_ids"],
                        traffic_lights=frame["traffic_lights"],
                        annotations=_annotations(frame),
                        ego_status=_global_ego_status(frame),
                        lidar=Lidar.from_paths(sensor_blobs_path, Path(frame["lidar_path"]), sensor_names),
                        cameras=Cameras.from_camera_dict(sensor_blobs_path, frame["cams"], sensor_names),
                    )
                )
        return cls(scene_metadata=metadata, map_api=resolve_map_api(metadata.map_name), frames=frames)

    def save_to_disk(self, data_path: Path) -> Path:
        """Write ``<data_path>/<scene_token>.pkl`` in NAVSIM v2's synthetic-scene layout (no pixels, no points).

        Each frame keeps ``token, timestamp, roadblock_ids, traffic_lights, annotations, ego_status`` (as dicts),
        ``lidar_path`` (None if the cloud was not loaded) and ``camera_dict`` in the log's ``cams`` format
        (``{}`` for cameras that were not loaded). Returns the written path.
        """
        if self.scene_metadata.scene_token is None:
            raise ValueError("cannot save a scene whose scene_token is None")
        data_path = Path(data_path)
        if not data_path.is_dir():
            raise MissingDataError(f"save_to_disk: {data_path} is not a directory")
        frames = []
        for frame in self.frames:
            camera_dict = {}
            for name in vars(frame.cameras):
                camera = getattr(frame.cameras, name)
                camera_dict[name] = {} if camera.image is None else {
                    "data_path": camera.camera_path,
                    "sensor2lidar_rotation": camera.sensor2lidar_rotation,
                    "sensor2lidar_translation": camera.sensor2lidar_translation,
                    "cam_intrinsic": camera.intrinsics,
                    "distortion": camera.distortion,
                }
            frames.append(
                {
                    "token": frame.token,
                    "timestamp": frame.timestamp,
                    "roadblock_ids": frame.roadblock_ids,
                    "traffic_lights": frame.traffic_lights,
                    "annotations": asdict(frame.annotations) if frame.annotations is not None else None,
                    "ego_status": asdict(frame.ego_status),
                    "lidar_path": frame.lidar.lidar_path if frame.lidar.lidar_pc is not None else None,
                    "camera_dict": camera_dict,
                }
            )
        payload = {
            "scene_metadata": asdict(self.scene_metadata),
            "frames": frames,
            "extended_traffic_light_data": self.extended_traffic_light_data,
            "extended_detections_tracks": self.extended_detections_tracks,
        }
        path = data_path / f"{self.scene_metadata.scene_token}.pkl"
        with open(path, "wb") as handle:
            pickle.dump(payload, handle, protocol=pickle.HIGHEST_PROTOCOL)
        return path

    @classmethod
    def load_from_disk(
        cls, file_path: Path, sensor_blobs_path: Optional[Path], sensor_config: Optional[SensorConfig] = None
    ) -> "Scene":
        """Read a scene written by :meth:`save_to_disk`, loading the sensors ``sensor_config`` asks for."""
        if sensor_config is None:
            sensor_config = SensorConfig.build_no_sensors()
        file_path = Path(file_path)
        if not file_path.is_file():
            raise MissingDataError(f"scene pickle not found: {file_path}")
        try:
            with open(file_path, "rb") as handle:
                payload = pickle.load(handle)
            metadata = SceneMetadata(**payload["scene_metadata"])
            frame_payloads = list(payload["frames"])
        except Exception as err:  # corrupt bytes can raise almost anything while unpickling
            raise DataError(f"scene pickle {file_path} is corrupt or not a saved scene ({err!r})") from err
        frames = []
        for index, item in enumerate(frame_payloads):
            names = sensor_config.get_sensors_at_iteration(index)
            if "lidar_pc" in names and item["lidar_path"] is None:
                raise DataError(f"scene pickle {file_path}, frame {item['token']}: lidar requested but not saved")
            with fd.frame_context({"token": item["token"], "log_name": metadata.log_name}, str(file_path)):
                lidar = Lidar.from_paths(sensor_blobs_path, item["lidar_path"], names)
                cameras = Cameras.from_camera_dict(sensor_blobs_path, item["camera_dict"], names)
            frames.append(
                Frame(
                    token=item["token"],
                    timestamp=item["timestamp"],
                    roadblock_ids=item["roadblock_ids"],
                    traffic_lights=item["traffic_lights"],
                    annotations=Annotations(**item["annotations"]) if item["annotations"] is not None else None,
                    ego_status=EgoStatus(**item["ego_status"]),
                    lidar=lidar,
                    cameras=cameras,
                )
            )
        return cls(
            scene_metadata=metadata,
            map_api=resolve_map_api(metadata.map_name),
            frames=frames,
            extended_traffic_light_data=payload.get("extended_traffic_light_data"),
            extended_detections_tracks=payload.get("extended_detections_tracks"),
        )
