"""Index constants of NAVSIM's arrays (mirror of ``navsim.common.enums``, v2).

NAVSIM exposes these as class attributes (``BoundingBoxIndex.X`` is an int, ``BoundingBoxIndex.POSITION`` a
slice, ``BoundingBoxIndex.size()`` the column count), so plain classes are used, not ``IntEnum`` (which
cannot hold slices). ``len(cls)`` also works through a tiny metaclass.
"""
from __future__ import annotations

from enum import IntEnum


class _IndexMeta(type):
    """Makes ``len(IndexClass)`` return the number of integer columns."""

    def __len__(cls) -> int:
        return cls.size()


class _Index(metaclass=_IndexMeta):
    _NAMES: tuple = ()

    @classmethod
    def size(cls) -> int:
        """Number of columns (rows for LiDAR) of the indexed array."""
        return len(cls._NAMES)

    @classmethod
    def names(cls) -> tuple:
        return cls._NAMES


class StateSE2Index(_Index):
    """Columns of an ``(..., 3)`` SE(2) pose array: x, y [m], heading [rad]."""

    _NAMES = ("X", "Y", "HEADING")
    X = 0
    Y = 1
    HEADING = 2
    POINT = slice(0, 2)
    STATE_SE2 = slice(0, 3)


class BoundingBoxIndex(_Index):
    """Columns of an ``(n, 7)`` box array ``Annotations.boxes`` (ego frame, heading relative to ego)."""

    _NAMES = ("X", "Y", "Z", "LENGTH", "WIDTH", "HEIGHT", "HEADING")
    X = 0
    Y = 1
    Z = 2
    LENGTH = 3
    WIDTH = 4
    HEIGHT = 5
    HEADING = 6
    POINT2D = slice(0, 2)
    POSITION = slice(0, 3)
    DIMENSION = slice(3, 6)


class LidarIndex(_Index):
    """Rows of a ``(6, N)`` merged LiDAR cloud ``Lidar.lidar_pc``."""

    _NAMES = ("X", "Y", "Z", "INTENSITY", "RING", "ID")
    X = 0
    Y = 1
    Z = 2
    INTENSITY = 3
    RING = 4
    ID = 5
    POINT2D = slice(0, 2)
    POSITION = slice(0, 3)


class SceneFrameType(IntEnum):
    """Whether a scene comes from a recorded log or was synthesised (NAVSIM v2 two-stage scoring)."""

    ORIGINAL = 0
    SYNTHETIC = 1
