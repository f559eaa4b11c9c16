"""EC: two-frame extended comfort (``ego_is_two_frame_extended_comfort`` via ``SceneAggregator``), {0, 1}.

The current plan's simulated states ``[:-overlap]`` and the previous plan's ``[overlap:]`` (overlap = round(0.5 s /
0.1 s) = 5, 36 states each) are compared: RMS over time of the difference of acceleration magnitude, jerk, yaw rate
and yaw acceleration must be <= 0.7 m/s^2, 0.5 m/s^3, 0.1 rad/s, 0.1 rad/s^2.
"""
from __future__ import annotations

import numpy as np

from navsim_ext.pdm.metrics.comfort import acceleration, jerk, yaw_rate

ACCELERATION_THRESHOLD = 0.7
JERK_THRESHOLD = 0.5
YAW_RATE_THRESHOLD = 0.1
YAW_ACCEL_THRESHOLD = 0.1


def _features(states: np.ndarray, time_s: np.ndarray) -> list:
    return [acceleration(states, "magnitude"), jerk(states, "magnitude", time_s), yaw_rate(states, time_s),
            yaw_rate(states, time_s, deriv=2, poly=2)]


def extended_comfort(current: np.ndarray, previous: np.ndarray, dt: float = 0.1) -> np.ndarray:
    """:param current, previous: (P, T, 11) already-aligned overlapping states. :return: (P,) 1.0 / 0.0."""
    if current.shape != previous.shape:
        raise ValueError(f"extended comfort: state shapes differ {current.shape} vs {previous.shape}")
    time_s = np.arange(current.shape[1]) * dt
    thresholds = (ACCELERATION_THRESHOLD, JERK_THRESHOLD, YAW_RATE_THRESHOLD, YAW_ACCEL_THRESHOLD)
    ok = np.ones(current.shape[0], dtype=bool)
    for a, b, limit in zip(_features(current, time_s), _features(previous, time_s), thresholds):
        ok &= np.sqrt(np.mean((a - b) ** 2, axis=1)) <= limit
    return ok.astype(np.float64)


def two_frame_extended_comfort(prev_states: np.ndarray, cur_states: np.ndarray, interval_s: float = 0.5,
                               dt: float = 0.1) -> np.ndarray:
    """EC between a plan and the plan of the frame ``interval_s`` earlier.

    :param prev_states, cur_states: (T, 11) or (P, T, 11) simulated states of the previous / current frame.
    :return: float (or (P,)) 1.0 if the two plans are consistent, else 0.0.
    """
    prev = np.asarray(prev_states, dtype=np.float64)
    cur = np.asarray(cur_states, dtype=np.float64)
    single = cur.ndim == 2
    if single:
        prev, cur = prev[None], cur[None]
    if not 0 < interval_s < 0.55:
        raise ValueError(f"extended comfort: frame interval {interval_s} s outside (0, 0.55)")
    overlap = round(interval_s / dt)
    out = extended_comfort(cur[:, :-overlap], prev[:, overlap:], dt)
    return float(out[0]) if single else out
