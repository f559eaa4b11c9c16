"""Comfort: nuPlan's six bounds on Savitzky-Golay filtered signals (``pdm_comfort_metrics.ego_is_comfortable``).

v2 (history comfort HC): accelerations at the box centre (a_x + d*w^2 + d*dw, as NAVSIM's
``state_array_to_center_state_array``), window 8; jerk = derivative (window 15) of the window-8 acceleration.
v1.1 (comfort C): rear-axle accelerations filtered with a window equal to the sequence length, jerk window = length.
Both: yaw rate window 5 (poly 2), yaw acceleration window 5 (poly 3, 2nd derivative); values rounded to 8 decimals.
"""
from __future__ import annotations

from functools import lru_cache
from typing import Optional

import numpy as np
from scipy.signal import savgol_filter

from navsim_ext.pdm.states import StateIndex
from navsim_ext.pdm.vehicle import PACIFICA

MAX_ABS_MAG_JERK = 8.37
MAX_ABS_LAT_ACCEL = 4.89
MAX_LON_ACCEL = 2.40
MIN_LON_ACCEL = -4.05
MAX_ABS_YAW_ACCEL = 1.93
MAX_ABS_LON_JERK = 4.13
MAX_ABS_YAW_RATE = 0.95


@lru_cache(maxsize=64)
def _savgol_matrix(length: int, window: int, poly: int, deriv: int, delta: float) -> np.ndarray:
    """scipy ``savgol_filter`` (mode "interp") is linear: its response to the unit impulses, (length, length)."""
    matrix = savgol_filter(np.eye(length), window_length=window, polyorder=poly, deriv=deriv, delta=delta, axis=-1)
    matrix.setflags(write=False)
    return matrix


def savgol(y: np.ndarray, window: int, poly: int, deriv: int = 0, delta: float = 1.0) -> np.ndarray:
    """``savgol_filter(y, window, poly, deriv, delta, axis=-1)`` as one matrix product (scipy's per-call edge fits
    dominate the cost on short signals; results agree to ~1e-15 before NAVSIM's rounding to 8 decimals)."""
    return y @ _savgol_matrix(int(y.shape[-1]), int(window), int(poly), int(deriv), float(delta))


def phase_unwrap(headings: np.ndarray) -> np.ndarray:
    """nuPlan ``_phase_unwrap`` along the last axis."""
    two_pi = 2.0 * np.pi
    adjustments = np.zeros_like(headings)
    adjustments[..., 1:] = np.cumsum(np.round(np.diff(headings, axis=-1) / two_pi), axis=-1)
    return headings - two_pi * adjustments


def savgol_derivative(y: np.ndarray, time_s: np.ndarray, window: int = 5, poly: int = 2, deriv: int = 1) -> np.ndarray:
    """nuPlan ``_approximate_derivatives`` (uniform spacing = mean of the time differences)."""
    window = min(window, len(time_s))
    if not poly < window:
        raise ValueError(f"Savitzky-Golay: polynomial order {poly} must be < window {window}")
    dx = np.diff(time_s, axis=-1)
    if not (dx > 0).all():
        raise ValueError("comfort: time stamps must be strictly increasing")
    return savgol(y, window, poly, deriv, dx.mean())


def acceleration(states: np.ndarray, coordinate: str, window: int = 8, at_center: bool = True) -> np.ndarray:
    """Filtered acceleration (P, T): 'x' / 'y' (centre-shifted if ``at_center``) or 'magnitude' (rear axle)."""
    if coordinate == "magnitude":
        signal = np.hypot(states[..., StateIndex.ACCELERATION_X], states[..., StateIndex.ACCELERATION_Y])
    elif coordinate in ("x", "y"):
        column = StateIndex.ACCELERATION_X if coordinate == "x" else StateIndex.ACCELERATION_Y
        signal = states[..., column]
        if at_center:
            d = PACIFICA.rear_axle_to_center if coordinate == "x" else 0.0
            omega = states[..., StateIndex.ANGULAR_VELOCITY]
            signal = signal + d * omega ** 2 + d * states[..., StateIndex.ANGULAR_ACCELERATION]
    else:
        raise ValueError(f"acceleration coordinate {coordinate!r} not in x, y, magnitude")
    filtered = savgol(signal, min(window, signal.shape[-1]), 2)
    return np.round(filtered, decimals=8)


def jerk(states: np.ndarray, coordinate: str, time_s: np.ndarray, window: int = 15, at_center: bool = True) -> np.ndarray:
    """Derivative of the window-8 filtered acceleration (P, T)."""
    acc = acceleration(states, coordinate, window=8, at_center=at_center)
    return np.round(savgol_derivative(acc, time_s, window=min(window, states.shape[-2]), poly=2, deriv=1), 8)


def yaw_rate(states: np.ndarray, time_s: np.ndarray, deriv: int = 1, poly: int = 2) -> np.ndarray:
    """Savitzky-Golay derivative (window 5) of the unwrapped heading (P, T)."""
    headings = phase_unwrap(states[..., StateIndex.HEADING])
    return np.round(savgol_derivative(headings, time_s, window=5, poly=poly, deriv=deriv), 8)


def _within(values: np.ndarray, low: float, high: float) -> np.ndarray:
    return np.all((values > low) & (values < high), axis=-1)


def comfort_checks(states: np.ndarray, time_s: np.ndarray, version: str = "v2") -> np.ndarray:
    """The six bounds per proposal: (P, 6) bool [lon acc, lat acc, jerk, lon jerk, yaw acc, yaw rate]."""
    n = states.shape[-2]
    v2 = version == "v2"
    acc_window = 8 if v2 else n
    jerk_window = 15 if v2 else n
    return np.stack([
        _within(acceleration(states, "x", acc_window, at_center=v2), MIN_LON_ACCEL, MAX_LON_ACCEL),
        _within(acceleration(states, "y", acc_window, at_center=v2), -MAX_ABS_LAT_ACCEL, MAX_ABS_LAT_ACCEL),
        _within(jerk(states, "magnitude", time_s, jerk_window, at_center=v2), -MAX_ABS_MAG_JERK, MAX_ABS_MAG_JERK),
        _within(jerk(states, "x", time_s, jerk_window, at_center=v2), -MAX_ABS_LON_JERK, MAX_ABS_LON_JERK),
        _within(yaw_rate(states, time_s, deriv=2, poly=3), -MAX_ABS_YAW_ACCEL, MAX_ABS_YAW_ACCEL),
        _within(yaw_rate(states, time_s), -MAX_ABS_YAW_RATE, MAX_ABS_YAW_RATE),
    ], axis=-1)


def history_comfort(states: np.ndarray, history: Optional[np.ndarray], dt: float = 0.1) -> np.ndarray:
    """v2 HC: prepend the past human states (treated as equally spaced at ``dt``) and check all six bounds.

    :param states: (P, T, 11) simulated; :param history: (H, 11) or None (then HC = 1). :return: (P,)
    """
    if history is None:
        return np.ones(states.shape[0], dtype=np.float64)
    return comfort_checks_with_history(states, history, dt).all(axis=-1).astype(np.float64)


def comfort_checks_with_history(states: np.ndarray, history: np.ndarray, dt: float = 0.1) -> np.ndarray:
    """The six v2 bounds of ``history`` (H, 11) followed by each of ``states`` (P, T, 11), the whole sequence treated
    as equally spaced at ``dt``: (P, 6) bool (:func:`comfort_checks`)."""
    padded = np.concatenate([np.broadcast_to(history, (states.shape[0],) + history.shape), states], axis=1)
    time_s = np.arange(0, padded.shape[1]).astype(np.float64) * dt
    return comfort_checks(padded, time_s, "v2")


def comfort_v1(states: np.ndarray, dt: float = 0.1) -> np.ndarray:
    """v1.1 C over the simulated states alone. :param states: (P, T, 11). :return: (P,)"""
    time_s = np.arange(0, states.shape[1]).astype(np.float64) * dt
    return comfort_checks(states, time_s, "v1").all(axis=-1).astype(np.float64)
