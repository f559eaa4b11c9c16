"""Batched kinematic bicycle model (rear-axle reference), NAVSIM ``BatchKinematicBicycleModel.propagate_state``.

Commands (longitudinal acceleration, steering rate) first pass through first-order lags, then one explicit Euler
step: x' = v cos(h), y' = v sin(h), h' = v tan(delta) / wheel_base, v' = a, delta' = steering rate. Lateral velocity
and acceleration are always zero; the steering angle is clipped to +-max_steering_angle.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from navsim_ext.pdm.states import StateIndex
from navsim_ext.pdm.trajectory import principal_value
from navsim_ext.pdm.vehicle import PACIFICA, VehicleParameters


@dataclass(frozen=True)
class BicycleConfig:
    """NAVSIM defaults of ``BatchKinematicBicycleModel`` (the ego vehicle is set from the cache: Pacifica)."""

    max_steering_angle: float = np.pi / 3
    accel_time_constant: float = 0.2  # [s] low-pass lag of the acceleration command
    steering_angle_time_constant: float = 0.05  # [s] low-pass lag of the steering angle
    vehicle: VehicleParameters = PACIFICA


def propagate_state(
    states: np.ndarray,
    accel_cmd: np.ndarray,
    steering_rate_cmd: np.ndarray,
    dt: float,
    config: BicycleConfig = BicycleConfig(),
) -> np.ndarray:
    """One simulation step of the bicycle model for a batch of ego states.

    :param states: (P, 11) current states (StateIndex layout).
    :param accel_cmd: (P,) ideal longitudinal acceleration [m/s^2] from the tracker.
    :param steering_rate_cmd: (P,) ideal steering rate [rad/s] from the tracker.
    :param dt: [s] step length.
    :return: (P, 11) states after dt.
    """
    S = StateIndex
    accel = states[:, S.ACCELERATION_X]
    steering = states[:, S.STEERING_ANGLE]
    velocity = states[:, S.VELOCITY_X]
    heading = states[:, S.HEADING]

    # First-order lags (NAVSIM _update_commands); the steering lag acts on the angle the ideal rate would reach.
    ideal_steering = dt * steering_rate_cmd + steering
    lagged_accel = dt / (dt + config.accel_time_constant) * (accel_cmd - accel) + accel
    lagged_steering = dt / (dt + config.steering_angle_time_constant) * (ideal_steering - steering) + steering
    lagged_steering_rate = (lagged_steering - steering) / dt

    # Derivatives use the pre-step steering angle (the lags only change the rates).
    yaw_rate = velocity * np.tan(steering) / config.vehicle.wheel_base

    out = np.empty_like(states)
    out[:, S.X] = states[:, S.X] + velocity * np.cos(heading) * dt
    out[:, S.Y] = states[:, S.Y] + velocity * np.sin(heading) * dt
    out[:, S.HEADING] = principal_value(heading + yaw_rate * dt)
    out[:, S.VELOCITY_X] = velocity + lagged_accel * dt
    out[:, S.VELOCITY_Y] = 0.0
    out[:, S.ACCELERATION_X] = lagged_accel
    out[:, S.ACCELERATION_Y] = 0.0
    out[:, S.STEERING_ANGLE] = np.clip(
        steering + lagged_steering_rate * dt, -config.max_steering_angle, config.max_steering_angle
    )
    out[:, S.STEERING_RATE] = lagged_steering_rate
    out[:, S.ANGULAR_VELOCITY] = out[:, S.VELOCITY_X] * np.tan(out[:, S.STEERING_ANGLE]) / config.vehicle.wheel_base
    out[:, S.ANGULAR_ACCELERATION] = (out[:, S.ANGULAR_VELOCITY] - states[:, S.ANGULAR_VELOCITY]) / dt
    return out
