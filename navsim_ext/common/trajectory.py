"""``TrajectorySampling`` (nuPlan semantics) and ``Trajectory`` (NAVSIM ``navsim.common.dataclasses``)."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from navsim_ext.common.enums import StateSE2Index

NAVSIM_INTERVAL_LENGTH = 0.5  # [s] OpenScene key frames are 2 Hz


@dataclass
class TrajectorySampling:
    """How a trajectory is sampled in time (nuPlan ``TrajectorySampling``).

    Any two of ``num_poses``, ``time_horizon`` [s], ``interval_length`` [s] determine the third
    (``time_horizon = num_poses * interval_length``); giving all three requires them to agree. One deviation:
    ``num_poses`` is rounded from ``time_horizon / interval_length`` where nuPlan truncates (1.5 s / 0.1 s gives
    15 here, 14 in nuPlan).
    """

    num_poses: Optional[int] = None
    time_horizon: Optional[float] = None
    interval_length: Optional[float] = None

    def __post_init__(self) -> None:
        if self.num_poses is not None and (isinstance(self.num_poses, bool) or not isinstance(self.num_poses, int)):
            raise ValueError(f"num_poses must be an int, got {type(self.num_poses).__name__} {self.num_poses!r}")
        if self.time_horizon is not None:
            self.time_horizon = float(self.time_horizon)
        if self.interval_length is not None:
            self.interval_length = float(self.interval_length)
        given = [v is not None for v in (self.num_poses, self.time_horizon, self.interval_length)]
        if sum(given) < 2:
            raise ValueError(
                "Not enough information to infer trajectory sampling: give two of num_poses, time_horizon, "
                f"interval_length (got num_poses={self.num_poses}, time_horizon={self.time_horizon}, "
                f"interval_length={self.interval_length})"
            )
        if self.num_poses is None:
            ratio = self.time_horizon / self.interval_length
            if not math.isclose(ratio, round(ratio), abs_tol=1e-3):
                raise ValueError(
                    f"time_horizon {self.time_horizon} is not a multiple of interval_length {self.interval_length}"
                )
            self.num_poses = int(round(ratio))
        elif self.time_horizon is None:
            self.time_horizon = self.num_poses * self.interval_length
        elif self.interval_length is None:
            self.interval_length = self.time_horizon / self.num_poses
        elif not math.isclose(self.num_poses * self.interval_length, self.time_horizon, rel_tol=1e-6, abs_tol=1e-6):
            raise ValueError(
                f"Inconsistent sampling: num_poses {self.num_poses} x interval_length {self.interval_length} "
                f"!= time_horizon {self.time_horizon}"
            )
        if self.num_poses <= 0 or self.interval_length <= 0:
            raise ValueError(f"num_poses and interval_length must be positive, got {self.num_poses}, {self.interval_length}")

    @property
    def step_time(self) -> float:
        """Time between consecutive poses [s] (= ``interval_length``)."""
        return self.interval_length

    def __eq__(self, other: object) -> bool:
        # tolerant float comparison, as nuPlan's (time_horizon 4.0 == 8 * 0.5)
        if not isinstance(other, TrajectorySampling):
            return NotImplemented
        return (
            self.num_poses == other.num_poses
            and math.isclose(self.time_horizon, other.time_horizon)
            and math.isclose(self.interval_length, other.interval_length)
        )

    def __hash__(self) -> int:
        # explicit hash so the instance can serve as a dataclass default (as in NAVSIM's Trajectory)
        return hash((self.num_poses, self.time_horizon, self.interval_length))


@dataclass
class Trajectory:
    """Future ego poses ``(num_poses, 3)`` = (x, y, heading) in the current rear-axle ego frame.

    Pose ``k`` (0-based) is the state at ``t = (k + 1) * interval_length``; t = 0 is not included.
    """

    poses: np.ndarray
    trajectory_sampling: TrajectorySampling = TrajectorySampling(time_horizon=4, interval_length=0.5)

    def __post_init__(self) -> None:
        shape = getattr(self.poses, "shape", None)
        if shape is None or len(shape) != 2:
            raise ValueError(f"Trajectory poses must be a 2-D array (num_poses, 3), got shape {shape}")
        if shape[0] != self.trajectory_sampling.num_poses:
            raise ValueError(
                f"Trajectory has {shape[0]} poses but its sampling {self.trajectory_sampling} expects "
                f"{self.trajectory_sampling.num_poses}"
            )
        if shape[1] != StateSE2Index.size():
            raise ValueError(f"Trajectory poses need (x, y, heading) in the last dim, got {shape[1]} columns")
