"""Trajectory -> global frame -> 10 Hz proposal states, as NAVSIM's ``pdm_score.py`` prepares the simulator input.

Mirrors ``transform_trajectory`` + ``get_trajectory_as_array`` (navsim/evaluate/pdm_score.py), which go through
nuPlan's ``relative_to_absolute_poses`` and ``InterpolatedTrajectory`` (scipy ``interp1d`` on the linear state
entries, ``AngularInterpolator`` = unwrap + linear + ``principal_value`` on the heading). Times are integer
microseconds exactly as nuPlan's ``TimePoint``: pose stamps are ``int(t_s * 1e6)`` of float seconds, which truncates.
"""
from __future__ import annotations

from typing import Optional

import numpy as np

from navsim_ext.pdm.states import STATE_SIZE, StateIndex

# Linear entries of an EgoState's nuPlan split state (besides time): x, y, vx, vy, ax, ay, tire steering angle.
_LINEAR_COLUMNS = (
    StateIndex.X,
    StateIndex.Y,
    StateIndex.VELOCITY_X,
    StateIndex.VELOCITY_Y,
    StateIndex.ACCELERATION_X,
    StateIndex.ACCELERATION_Y,
    StateIndex.STEERING_ANGLE,
)
_DYNAMIC_COLUMNS = _LINEAR_COLUMNS[2:]  # vx, vy, ax, ay, steering angle


def principal_value(angle: np.ndarray) -> np.ndarray:
    """Wrap angles into [-pi, pi) with nuPlan's ``principal_value`` arithmetic (``(a + pi) % 2pi - pi``)."""
    return (angle - (-np.pi)) % (2 * np.pi) + (-np.pi)


def normalize_angle(angle: np.ndarray) -> np.ndarray:
    """Wrap angles into [-pi, pi] as NAVSIM's ``pdm_geometry_utils.normalize_angle`` (atan2 of sin, cos)."""
    return np.arctan2(np.sin(angle), np.cos(angle))


def _check_poses(poses: np.ndarray, name: str) -> np.ndarray:
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim < 2 or poses.shape[-1] != 3:
        raise ValueError(f"{name}: expected poses of shape (..., N, 3) = (x, y, heading), got {poses.shape}")
    if not np.all(np.isfinite(poses)):
        raise ValueError(f"{name}: poses contain non-finite values (nan/inf)")
    return poses


def relative_to_global(poses_rel: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """Compose rear-axle-frame poses with the origin pose (nuPlan ``relative_to_absolute_poses``).

    :param poses_rel: (..., N, 3) poses (x forward, y left, heading) relative to ``origin``.
    :param origin: (3,) global pose (x, y, heading) of the frame.
    :return: (..., N, 3) global poses; heading = atan2 of the composed rotation, i.e. wrapped to (-pi, pi].
    """
    poses_rel = _check_poses(poses_rel, "relative_to_global(poses_rel)")
    origin = np.asarray(origin, dtype=np.float64).reshape(-1)
    if origin.shape != (3,) or not np.all(np.isfinite(origin)):
        raise ValueError(f"relative_to_global: origin must be a finite (3,) pose, got {origin}")
    cos_o, sin_o = np.cos(origin[2]), np.sin(origin[2])
    x_rel, y_rel, h_rel = poses_rel[..., 0], poses_rel[..., 1], poses_rel[..., 2]
    cos_r, sin_r = np.cos(h_rel), np.sin(h_rel)
    # Same products and summation order as the 3x3 homogeneous-matrix product origin @ relative.
    out = np.empty_like(poses_rel)
    out[..., 0] = cos_o * x_rel + (-sin_o) * y_rel + origin[0]
    out[..., 1] = sin_o * x_rel + cos_o * y_rel + origin[1]
    out[..., 2] = np.arctan2(sin_o * cos_r + cos_o * sin_r, cos_o * cos_r + (-sin_o) * sin_r)
    return out


def pose_times_us(t0_us: int, num_poses: int, interval_s: float) -> np.ndarray:
    """Time stamps of a model trajectory's poses (nuPlan ``_get_fixed_timesteps`` then ``int(t * 1e6)``).

    :return: (num_poses,) int64 microseconds of poses at t0 + interval, ..., t0 + num_poses * interval.
    """
    steps = np.arange(0.0, num_poses * interval_s, interval_s)[:num_poses] + interval_s
    seconds = steps + int(t0_us) * 1e-6
    return np.trunc(seconds * 1e6).astype(np.int64)


def proposal_sample_times_us(t0_us: int, num_poses: int = 40, dt: float = 0.1) -> np.ndarray:
    """The 41 sampling times of ``get_trajectory_as_array``: ``int((arange(0, T + dt, dt) + t0_s) * 1e6)``.

    Not yet clipped to a trajectory's span. :return: (num_poses + 1,) int64 microseconds.
    """
    seconds = np.arange(0.0, num_poses * dt + dt, dt)[: num_poses + 1] + int(t0_us) * 1e-6
    return np.trunc(seconds * 1e6).astype(np.int64)


def interpolate_linear(knot_times: np.ndarray, values: np.ndarray, sample_times: np.ndarray) -> np.ndarray:
    """Piecewise-linear interpolation with scipy ``interp1d(kind="linear")._call_linear`` arithmetic.

    :param knot_times: (N,) increasing knot times (any unit, exact integers preferred).
    :param values: (..., N, C) values at the knots.
    :param sample_times: (S,) times inside [knot_times[0], knot_times[-1]].
    :return: (..., S, C) interpolated values (slope * (t - t_lo) + y_lo, also at the knots themselves).
    """
    knot_times = np.asarray(knot_times)
    hi = np.clip(np.searchsorted(knot_times, sample_times), 1, len(knot_times) - 1)
    lo = hi - 1
    t_lo = knot_times[lo]
    y_lo = values[..., lo, :]
    slope = (values[..., hi, :] - y_lo) / (knot_times[hi] - t_lo)[:, None]
    return slope * (sample_times - t_lo)[:, None] + y_lo


def interpolate_angle(knot_times: np.ndarray, angles: np.ndarray, sample_times: np.ndarray) -> np.ndarray:
    """nuPlan ``AngularInterpolator``: unwrap along the knots, interpolate linearly, wrap with principal_value.

    :param angles: (..., N) angles at the knots. :return: (..., S) angles in [-pi, pi).
    """
    unwrapped = np.unwrap(angles, axis=-1)
    return principal_value(interpolate_linear(knot_times, unwrapped[..., None], sample_times)[..., 0])


def sample_states_us(
    knot_times_us: np.ndarray,
    knot_poses: np.ndarray,
    sample_times_us: np.ndarray,
    knot_dynamics: Optional[np.ndarray] = None,
) -> np.ndarray:
    """Sample an InterpolatedTrajectory of EgoStates at given times, as ``ego_states_to_state_array`` returns them.

    :param knot_times_us: (N,) int microseconds of the trajectory's states (increasing, N >= 2).
    :param knot_poses: (..., N, 3) global rear-axle poses.
    :param sample_times_us: (S,) int microseconds; clipped to the trajectory span like ``get_trajectory_as_array``.
    :param knot_dynamics: optional (..., N, 5) vx, vy, ax, ay, tire steering angle (zeros when None).
    :return: (..., S, 11) states; steering rate, yaw rate and yaw acceleration are 0 (EgoState defaults).
    """
    knot_times_us = np.asarray(knot_times_us, dtype=np.int64)
    knot_poses = _check_poses(knot_poses, "sample_states_us(knot_poses)")
    if knot_times_us.ndim != 1 or len(knot_times_us) < 2 or knot_poses.shape[-2] != len(knot_times_us):
        raise ValueError(
            f"sample_states_us: need >= 2 knot times matching the poses, got times {knot_times_us.shape} "
            f"and poses {knot_poses.shape}"
        )
    if np.any(np.diff(knot_times_us) <= 0):
        raise ValueError("sample_states_us: knot times must be strictly increasing")
    if knot_dynamics is None:
        knot_dynamics = np.zeros(knot_poses.shape[:-1] + (len(_DYNAMIC_COLUMNS),))
    linear = np.concatenate([knot_poses[..., :2], np.asarray(knot_dynamics, dtype=np.float64)], axis=-1)
    times = np.clip(np.asarray(sample_times_us, dtype=np.int64), knot_times_us[0], knot_times_us[-1])

    states = np.zeros(knot_poses.shape[:-2] + (len(times), STATE_SIZE))
    states[..., list(_LINEAR_COLUMNS)] = interpolate_linear(knot_times_us, linear, times)
    states[..., StateIndex.HEADING] = interpolate_angle(knot_times_us, knot_poses[..., 2], times)
    return states


def proposal_states_from_relative_poses(
    initial_state: np.ndarray,
    poses_rel: np.ndarray,
    interval: float = 0.5,
    num_poses: int = 40,
    dt: float = 0.1,
    t0_us: Optional[int] = None,
) -> np.ndarray:
    """Model trajectories -> simulator input (``transform_trajectory`` + ``get_trajectory_as_array``).

    The initial ego state is prepended to the global poses (which carry zero velocity/acceleration/steering).
    :param initial_state: (11,) ego state at t0 (StateIndex layout).
    :param poses_rel: (P, K, 3) or (K, 3) poses in the t0 rear-axle frame at interval, ..., K * interval seconds.
    :param t0_us: the cache's t0 in microseconds, for NAVSIM's exact float-seconds time quantisation; None uses
        the ideal grid (every stamp an exact multiple of 1 us after t0).
    :return: (P, num_poses + 1, 11) (or (num_poses + 1, 11)) states at t0 + k * dt, held at the last pose.
    """
    initial_state = np.asarray(initial_state, dtype=np.float64).reshape(-1)
    if initial_state.shape != (STATE_SIZE,) or not np.all(np.isfinite(initial_state)):
        raise ValueError(f"initial_state must be a finite ({STATE_SIZE},) state, got shape {initial_state.shape}")
    poses_rel = _check_poses(poses_rel, "proposal_states_from_relative_poses(poses_rel)")
    single = poses_rel.ndim == 2
    batch = poses_rel[None] if single else poses_rel.reshape((-1,) + poses_rel.shape[-2:])
    num_rel = batch.shape[-2]

    global_poses = relative_to_global(batch, initial_state[StateIndex.STATE_SE2])
    start_pose = np.broadcast_to(initial_state[StateIndex.STATE_SE2], (len(batch), 1, 3))
    knot_poses = np.concatenate([start_pose, global_poses], axis=1)
    knot_dynamics = np.zeros(knot_poses.shape[:-1] + (len(_DYNAMIC_COLUMNS),))
    knot_dynamics[:, 0] = initial_state[list(_DYNAMIC_COLUMNS)]

    if t0_us is None:
        knot_times = np.round(np.arange(num_rel + 1) * interval * 1e6).astype(np.int64)
        sample_times = np.round(np.arange(num_poses + 1) * dt * 1e6).astype(np.int64)
    else:
        knot_times = np.concatenate([[int(t0_us)], pose_times_us(t0_us, num_rel, interval)])
        sample_times = proposal_sample_times_us(t0_us, num_poses, dt)
    states = sample_states_us(knot_times, knot_poses, sample_times, knot_dynamics)
    if single:
        return states[0]
    return states.reshape(poses_rel.shape[:-2] + states.shape[-2:])


def sample_reference_states(
    times_s: np.ndarray,
    poses: np.ndarray,
    t0_s: float,
    num_poses: int = 40,
    dt: float = 0.1,
    dynamics: Optional[np.ndarray] = None,
) -> np.ndarray:
    """The cache's PDM-Closed trajectory (51 poses at t0 + 0.0 ... 5.0 s) sampled as the simulator's row 0.

    :param times_s: (M,) time stamps of the trajectory states in seconds (converted to the nearest microsecond,
        i.e. nuPlan ``TimePoint.time_us``); pass integer microseconds via :func:`sample_states_us` to avoid rounding.
    :param poses: (M, 3) global rear-axle poses. :param t0_s: the scene's t0 (``metric_cache.timepoint``).
    :param dynamics: optional (M, 5) vx, vy, ax, ay, steering (the cache holds zeros).
    :return: (num_poses + 1, 11) states at ``int((t0_s + k * dt) * 1e6)`` clipped to the trajectory span.
    """
    knot_times_us = np.round(np.asarray(times_s, dtype=np.float64) * 1e6).astype(np.int64)
    t0_us = int(round(float(t0_s) * 1e6))
    return sample_states_us(knot_times_us, poses, proposal_sample_times_us(t0_us, num_poses, dt), dynamics)
