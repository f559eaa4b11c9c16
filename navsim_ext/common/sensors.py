"""Sensor dataclasses of ``navsim.common.dataclasses`` (v2): ``Camera``, ``Cameras``, ``Lidar``, ``SensorConfig``.

Sensors are read from disk only when their name is requested (an un-requested camera is ``Camera()``).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Dict, List, Optional, Union

import numpy as np

from navsim_ext.common.errors import DataError, MissingDataError, MissingKeyError
from navsim_ext.common.pcd import read_pcd

CAMERA_NAMES = ("cam_f0", "cam_l0", "cam_l1", "cam_l2", "cam_r0", "cam_r1", "cam_r2", "cam_b0")
SENSOR_NAMES = CAMERA_NAMES + ("lidar_pc",)
CAMERA_DICT_KEYS = ("data_path", "sensor2lidar_rotation", "sensor2lidar_translation", "cam_intrinsic", "distortion")


def load_image(path: Path) -> np.ndarray:
    """RGB uint8 ``(H, W, 3)`` image, decoded like NAVSIM's ``np.array(PIL.Image.open(path))``."""
    if not path.is_file():
        raise MissingDataError(f"camera image not found: {path}")
    try:
        from PIL import Image  # pillow ships with matplotlib; NAVSIM decodes with it too

        with Image.open(path) as image:
            return np.array(image)
    except ImportError:  # pragma: no cover - fall back to OpenCV, which decodes JPEG near-identically
        import cv2

        bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if bgr is None:
            raise DataError(f"camera image could not be decoded: {path}")
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    except OSError as err:  # PIL.UnidentifiedImageError is an OSError
        raise DataError(f"camera image could not be decoded: {path} ({err})") from err


@dataclass
class Camera:
    """One camera of one frame; every field ``None`` when the camera was not requested."""

    image: Optional[np.ndarray] = None  # (H, W, 3) uint8 RGB
    sensor2lidar_rotation: Optional[np.ndarray] = None  # (3, 3)
    sensor2lidar_translation: Optional[np.ndarray] = None  # (3,)
    intrinsics: Optional[np.ndarray] = None  # (3, 3)
    distortion: Optional[np.ndarray] = None  # (5,) k1, k2, p1, p2, k3
    camera_path: Optional[Path] = None  # relative to the sensor blobs root (v2)


@dataclass
class Cameras:
    """The eight cameras of one frame, in NAVSIM's order."""

    cam_f0: Camera
    cam_l0: Camera
    cam_l1: Camera
    cam_l2: Camera
    cam_r0: Camera
    cam_r1: Camera
    cam_r2: Camera
    cam_b0: Camera

    @classmethod
    def from_camera_dict(
        cls, sensor_blobs_path: Path, camera_dict: Dict[str, Any], sensor_names: List[str]
    ) -> "Cameras":
        """Build from a log frame's ``cams`` dict; only cameras in ``sensor_names`` are loaded from disk.

        Keys of ``camera_dict`` are nuPlan channel names (``CAM_F0`` ...), lower-cased to match ``sensor_names``.
        """
        cameras: Dict[str, Camera] = {}
        for channel, entry in camera_dict.items():
            name = channel.lower()
            if name not in sensor_names:
                cameras[name] = Camera()
                continue
            missing = [k for k in CAMERA_DICT_KEYS if k not in entry]
            if missing:
                raise MissingKeyError(f"camera {channel}: entry of the 'cams' dict lacks keys {missing}")
            cameras[name] = Camera(
                image=load_image(Path(sensor_blobs_path) / entry["data_path"]),
                sensor2lidar_rotation=entry["sensor2lidar_rotation"],
                sensor2lidar_translation=entry["sensor2lidar_translation"],
                intrinsics=entry["cam_intrinsic"],
                distortion=entry["distortion"],
                camera_path=entry["data_path"],
            )
        absent = [n for n in CAMERA_NAMES if n not in cameras]
        if absent:
            raise MissingKeyError(f"'cams' dict lacks cameras {[n.upper() for n in absent]} (has {list(camera_dict)})")
        return cls(**{name: cameras[name] for name in CAMERA_NAMES})


@dataclass
class Lidar:
    """Merged LiDAR cloud of one frame, ``(6, N)`` float32 (see ``LidarIndex``); ``None`` if not requested."""

    lidar_pc: Optional[np.ndarray] = None
    lidar_path: Optional[Path] = None  # relative to the sensor blobs root (v2)

    @classmethod
    def from_paths(cls, sensor_blobs_path: Path, lidar_path: Path, sensor_names: List[str]) -> "Lidar":
        """Load ``sensor_blobs_path / lidar_path`` if ``"lidar_pc"`` is requested, else an empty ``Lidar()``."""
        if "lidar_pc" not in sensor_names:
            return cls()
        return cls(lidar_pc=read_pcd(Path(sensor_blobs_path) / lidar_path), lidar_path=lidar_path)


SensorSelection = Union[bool, List[int]]


@dataclass
class SensorConfig:
    """Which sensors to load: each field ``True``/``False`` (every frame / none) or a list of frame indices.

    Index ``num_history_frames - 1`` is the current frame (3 with NAVSIM's default 4 history frames).
    """

    cam_f0: SensorSelection
    cam_l0: SensorSelection
    cam_l1: SensorSelection
    cam_l2: SensorSelection
    cam_r0: SensorSelection
    cam_r1: SensorSelection
    cam_r2: SensorSelection
    cam_b0: SensorSelection
    lidar_pc: SensorSelection

    def get_sensors_at_iteration(self, iteration: int) -> List[str]:
        """Names of the sensors to load at frame index ``iteration``."""
        selected: List[str] = []
        for name, include in asdict(self).items():
            if isinstance(include, bool):
                if include:
                    selected.append(name)
            elif iteration in list(include):  # lists (also Hydra ListConfig / tuples) of frame indices
                selected.append(name)
        return selected

    @classmethod
    def build_all_sensors(cls, include: SensorSelection = True) -> "SensorConfig":
        """Every sensor with the same selection ``include`` (e.g. ``[3]`` = current frame only)."""
        return cls(**{name: include for name in SENSOR_NAMES})

    @classmethod
    def build_no_sensors(cls) -> "SensorConfig":
        """No sensor at all (ego status / annotations only)."""
        return cls.build_all_sensors(include=False)
