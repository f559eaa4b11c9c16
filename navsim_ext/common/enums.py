"""Index enums of NAVSIM's arrays (mirror of ``navsim.common.enums``, v2)."""
from __future__ import annotations

from enum import IntEnum


class StateSE2Index(IntEnum):
    """Columns of an ``(..., 3)`` SE(2) pose array: x, y [m], heading [rad]."""

    X = 0
    Y = 1
    HEADING = 2

    @classmethod
    def size(cls) -> int:
        return len(cls)

    @classmethod
    def POINT(cls) -> slice:  # noqa: N802 - NAVSIM's name
        return slice(cls.X, cls.Y + 1)


class BoundingBoxIndex(IntEnum):
    """Columns of an ``(n, 7)`` box array ``Annotations.boxes`` (ego frame, heading relative to ego)."""

    X = 0
    Y = 1
    Z = 2
    LENGTH = 3
    WIDTH = 4
    HEIGHT = 5
    HEADING = 6

    @classmethod
    def size(cls) -> int:
        return len(cls)

    @classmethod
    def POSITION(cls) -> slice:  # noqa: N802 - NAVSIM's name
        return slice(cls.X, cls.Z + 1)

    @classmethod
    def DIMENSION(cls) -> slice:  # noqa: N802 - NAVSIM's name
        return slice(cls.LENGTH, cls.HEIGHT + 1)


class LidarIndex(IntEnum):
    """Rows of a ``(6, N)`` merged LiDAR cloud ``Lidar.lidar_pc``."""

    X = 0
    Y = 1
    Z = 2
    INTENSITY = 3
    RING = 4
    ID = 5

    @classmethod
    def size(cls) -> int:
        return len(cls)

    @classmethod
    def POSITION(cls) -> slice:  # noqa: N802 - NAVSIM's name
        return slice(cls.X, cls.Z + 1)


class SceneFrameType(IntEnum):
    """Whether a scene comes from a recorded log or was synthesised (NAVSIM v2 two-stage scoring)."""

    ORIGINAL = 0
    SYNTHETIC = 1
