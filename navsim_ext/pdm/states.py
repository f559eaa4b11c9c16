"""Layout of an ego state row, mirroring NAVSIM's ``pdm_enums.StateIndex`` (rear-axle quantities).

A simulated trajectory is an array ``(..., T, STATE_SIZE)``; positions/heading are global (m, rad),
velocities/accelerations are in the vehicle frame, steering in rad (rate rad/s), yaw rate rad/s.
"""
from __future__ import annotations


class StateIndex:
    """Column indices of an ego state row (NAVSIM ``StateIndex`` order)."""

    X = 0
    Y = 1
    HEADING = 2
    VELOCITY_X = 3
    VELOCITY_Y = 4
    ACCELERATION_X = 5
    ACCELERATION_Y = 6
    STEERING_ANGLE = 7
    STEERING_RATE = 8
    ANGULAR_VELOCITY = 9
    ANGULAR_ACCELERATION = 10

    POINT = slice(0, 2)  # (x, y)
    STATE_SE2 = slice(0, 3)  # (x, y, heading)
    VELOCITY_2D = slice(3, 5)
    ACCELERATION_2D = slice(5, 7)


STATE_SIZE = 11
