"""The LQR + bicycle rollout of :mod:`navsim_ext.pdm.simulator` as a plain-Python float loop, per proposal.

Same equations, constants and operation order as the numpy path (``lqr.tracking_commands`` and
``bicycle.propagate_state``); for a handful of proposals the per-step numpy call overhead (~60 us per step) dominates,
while Python floats advance one proposal by one step in a few microseconds. ``simulate`` picks this path for small
batches (the scorer simulates 1-3 proposals per pair).
"""
from __future__ import annotations

import math
from typing import List, Sequence

import numpy as np

from navsim_ext.pdm.bicycle import BicycleConfig
from navsim_ext.pdm.lqr import LQRConfig, lateral_horizon_coefficients, longitudinal_gain
from navsim_ext.pdm.states import STATE_SIZE, StateIndex

_TWO_PI = 2 * math.pi


def rollout_scalar(
    initial_state: np.ndarray,
    poses: np.ndarray,
    reference_velocity: np.ndarray,
    curvature_moments: np.ndarray,
    dt: float,
    lqr: LQRConfig,
    bicycle: BicycleConfig,
) -> np.ndarray:
    """Simulate every proposal with Python floats.

    :param initial_state: (11,) ego state at t0.
    :param poses: (P, T+1, 3) reference poses; :param reference_velocity: (P, T) reference speed per step.
    :param curvature_moments: (P, T, 5) per-step curvature window @ ``curvature_moment_weights``.
    :return: (P, T+1, 11) simulated states.
    """
    initial = [float(value) for value in initial_state]
    out = np.empty((poses.shape[0], poses.shape[1], STATE_SIZE))
    for index in range(poses.shape[0]):
        rows = _rollout_one(
            initial,
            poses[index, :, 0].tolist(),
            poses[index, :, 1].tolist(),
            poses[index, :, 2].tolist(),
            reference_velocity[index].tolist(),
            curvature_moments[index].tolist(),
            dt,
            lqr,
            bicycle,
        )
        out[index] = rows
    return out


def _rollout_one(
    initial: List[float],
    ref_x: Sequence[float],
    ref_y: Sequence[float],
    ref_heading: Sequence[float],
    ref_velocity: Sequence[float],
    moments: Sequence[Sequence[float]],
    dt: float,
    lqr: LQRConfig,
    bicycle: BicycleConfig,
) -> List[List[float]]:
    sin, cos, tan, atan2 = math.sin, math.cos, math.tan, math.atan2
    # Tracker constants (see lqr.tracking_commands); only the non-zero monomial coefficients are kept.
    coeffs = lateral_horizon_coefficients(lqr.tracking_horizon, dt, lqr.wheel_base).tolist()
    a01_v, a01_c = coeffs[0][0], coeffs[1][0]
    a12_v, a12_c = coeffs[0][1], coeffs[1][1]
    a02_vv, a02_vc, a02_cc = coeffs[2][2], coeffs[3][2], coeffs[4][2]
    b0_vv, b0_vc, b0_cc = coeffs[2][3], coeffs[3][3], coeffs[4][3]
    b1_v, b1_c = coeffs[0][4], coeffs[1][4]
    q_lat, q_heading, q_steer = (float(q) for q in lqr.q_lateral)
    r_lat = float(lqr.r_lateral)
    b2 = lqr.tracking_horizon * dt
    lon_gain = longitudinal_gain(lqr)
    stop_v, stop_gain = lqr.stopping_velocity, lqr.stopping_proportional_gain
    # Bicycle constants (see bicycle.propagate_state).
    accel_lag = dt / (dt + bicycle.accel_time_constant)
    steer_lag = dt / (dt + bicycle.steering_angle_time_constant)
    wheel_base, max_steer = bicycle.vehicle.wheel_base, bicycle.max_steering_angle

    S = StateIndex
    x, y, heading = initial[S.X], initial[S.Y], initial[S.HEADING]
    v, accel, steer = initial[S.VELOCITY_X], initial[S.ACCELERATION_X], initial[S.STEERING_ANGLE]
    yaw_rate = initial[S.ANGULAR_VELOCITY]
    rows = [initial]
    for step in range(len(ref_velocity)):
        # --- tracker
        href = ref_heading[step]
        x_error, y_error = x - ref_x[step], y - ref_y[step]
        lateral_error = y_error * cos(href) - x_error * sin(href)
        delta = heading - href
        heading_error = atan2(sin(delta), cos(delta))
        vref = ref_velocity[step]
        velocity_error = v - vref
        if vref <= stop_v and v <= stop_v:
            accel_cmd = -stop_gain * velocity_error
            rate_cmd = 0.0
        else:
            accel_cmd = lon_gain * velocity_error
            c = accel_cmd * dt
            vv, vc, cc = v * v, v * c, c * c
            m = moments[step]
            g1 = m[0] * v + m[1] * c
            g0 = m[2] * vv + m[3] * vc + m[4] * cc
            error0 = (
                lateral_error
                + (a01_v * v + a01_c * c) * heading_error
                + (a02_vv * vv + a02_vc * vc + a02_cc * cc) * steer
                + g0
            )
            error1 = heading_error + (a12_v * v + a12_c * c) * steer + g1
            error1 = atan2(sin(error1), cos(error1))
            b0 = b0_vv * vv + b0_vc * vc + b0_cc * cc
            b1 = b1_v * v + b1_c * c
            weighted_b0, weighted_b1 = b0 * q_lat, b1 * q_heading
            numerator = weighted_b0 * error0 + weighted_b1 * error1
            denominator = weighted_b0 * b0 + weighted_b1 * b1 + r_lat
            if q_steer != 0.0:
                numerator += b2 * q_steer * atan2(sin(steer), cos(steer))
                denominator += b2 * q_steer * b2
            rate_cmd = -numerator / denominator
        # --- bicycle
        new_accel = accel_lag * (accel_cmd - accel) + accel
        lagged_steer = steer_lag * ((dt * rate_cmd + steer) - steer) + steer
        steer_rate = (lagged_steer - steer) / dt
        heading_rate = v * tan(steer) / wheel_base
        x = x + v * cos(heading) * dt
        y = y + v * sin(heading) * dt
        heading = (heading + heading_rate * dt + math.pi) % _TWO_PI - math.pi
        v = v + new_accel * dt
        steer = min(max(steer + steer_rate * dt, -max_steer), max_steer)
        new_yaw_rate = v * tan(steer) / wheel_base
        yaw_accel = (new_yaw_rate - yaw_rate) / dt
        yaw_rate, accel = new_yaw_rate, new_accel
        rows.append([x, y, heading, v, 0.0, accel, 0.0, steer, steer_rate, yaw_rate, yaw_accel])
    return rows
