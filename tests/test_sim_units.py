"""Unit tests of the pseudo-simulation pieces on hand-built cases (bicycle, LQR, stopping controller, resampling)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from navsim_ext.pdm.bicycle import BicycleConfig, propagate_state
from navsim_ext.pdm.lqr import (
    LQRConfig,
    curvature_moment_weights,
    fit_velocity_curvature_profiles,
    lateral_horizon_coefficients,
    tracking_commands,
)
from navsim_ext.pdm.simulator import simulate
from navsim_ext.pdm.states import STATE_SIZE, StateIndex as S
from navsim_ext.pdm.trajectory import (
    interpolate_angle,
    pose_times_us,
    proposal_states_from_relative_poses,
    relative_to_global,
)
from navsim_ext.pdm.vehicle import PACIFICA

L = PACIFICA.wheel_base


def _state(x=0.0, y=0.0, heading=0.0, v=0.0, accel=0.0, steering=0.0, yaw_rate=0.0):
    state = np.zeros(STATE_SIZE)
    state[[S.X, S.Y, S.HEADING, S.VELOCITY_X, S.ACCELERATION_X, S.STEERING_ANGLE, S.ANGULAR_VELOCITY]] = [
        x, y, heading, v, accel, steering, yaw_rate]
    return state


# ------------------------------------------------------------------------------------------------ bicycle


def test_pacifica_parameters():
    assert PACIFICA.width == pytest.approx(2.297)
    assert PACIFICA.length == pytest.approx(5.176)
    assert PACIFICA.rear_axle_to_center == pytest.approx(1.461)
    assert PACIFICA.half_width == pytest.approx(1.1485)


def test_bicycle_constant_accel_and_steering_by_hand():
    # The commands equal the current acceleration / hold the steering, so the lags change nothing.
    state = _state(x=1.0, y=2.0, heading=0.3, v=10.0, accel=2.0, steering=0.1, yaw_rate=0.25)
    out = propagate_state(state[None], np.array([2.0]), np.array([0.0]), dt=0.1)[0]
    yaw_rate = 10.0 * math.tan(0.1) / L
    assert out[S.X] == pytest.approx(1.0 + 10.0 * math.cos(0.3) * 0.1, abs=1e-12)
    assert out[S.Y] == pytest.approx(2.0 + 10.0 * math.sin(0.3) * 0.1, abs=1e-12)
    assert out[S.HEADING] == pytest.approx(0.3 + yaw_rate * 0.1, abs=1e-12)
    assert out[S.VELOCITY_X] == pytest.approx(10.2, abs=1e-12)
    assert out[S.ACCELERATION_X] == pytest.approx(2.0, abs=1e-12)
    assert out[S.STEERING_ANGLE] == pytest.approx(0.1, abs=1e-12)
    assert out[S.STEERING_RATE] == pytest.approx(0.0, abs=1e-12)
    new_yaw_rate = 10.2 * math.tan(0.1) / L
    assert out[S.ANGULAR_VELOCITY] == pytest.approx(new_yaw_rate, abs=1e-12)
    assert out[S.ANGULAR_ACCELERATION] == pytest.approx((new_yaw_rate - 0.25) / 0.1, abs=1e-10)
    assert out[S.VELOCITY_Y] == 0.0 and out[S.ACCELERATION_Y] == 0.0


def test_bicycle_first_order_lags_and_steering_clip():
    state = _state(v=5.0)
    out = propagate_state(state[None], np.array([3.0]), np.array([1.0]), dt=0.1)[0]
    assert out[S.ACCELERATION_X] == pytest.approx(0.1 / (0.1 + 0.2) * 3.0)  # accel lag 0.2 s
    lagged_steering = 0.1 / (0.1 + 0.05) * (0.1 * 1.0)  # steering lag 0.05 s on the angle the rate would reach
    assert out[S.STEERING_ANGLE] == pytest.approx(lagged_steering)
    assert out[S.STEERING_RATE] == pytest.approx(lagged_steering / 0.1)
    assert out[S.HEADING] == 0.0  # the pre-step steering angle (0) drives the yaw
    clipped = propagate_state(_state(steering=1.0)[None], np.zeros(1), np.array([100.0]), dt=0.1)[0]
    assert clipped[S.STEERING_ANGLE] == pytest.approx(BicycleConfig().max_steering_angle)


def test_bicycle_heading_wraps():
    state = _state(heading=math.pi - 1e-3, v=10.0, steering=0.3)
    out = propagate_state(state[None], np.zeros(1), np.zeros(1), dt=0.1)[0]
    assert -math.pi <= out[S.HEADING] < -math.pi + 0.2


# ------------------------------------------------------------------------------------------------ LQR


def _straight_reference(speed, heading=0.4, start=(100.0, -50.0), steps=41, dt=0.1):
    t = np.arange(steps) * dt
    poses = np.zeros((steps, 3))
    poses[:, 0] = start[0] + speed * t * math.cos(heading)
    poses[:, 1] = start[1] + speed * t * math.sin(heading)
    poses[:, 2] = heading
    return poses


def test_profile_fit_of_constant_speed_line_is_exact():
    poses = _straight_reference(12.0)[None]
    velocity, curvature = fit_velocity_curvature_profiles(poses, 0.1, 1e-4, 1e-2)
    assert np.abs(velocity - 12.0).max() < 1e-9
    assert np.abs(curvature).max() < 1e-12


def test_velocity_fit_equals_direct_regularised_least_squares():
    """The constant-matrix velocity fit equals the per-proposal least squares built from its definition."""
    rng = np.random.default_rng(3)
    poses = np.cumsum(rng.normal(scale=0.5, size=(2, 12, 3)), axis=1)
    dt, penalty = 0.1, 1e-4
    velocity, _ = fit_velocity_curvature_profiles(poses, dt, penalty, 1e-2)
    m = poses.shape[1] - 1
    for p in range(2):
        # unknowns (v0, a_0..a_{m-2}); displacement i = (cos h_i, sin h_i) (v0 dt + dt^2 sum_{j<i} a_j)
        design = np.zeros((2 * m, m))
        for i in range(m):
            direction = np.array([math.cos(poses[p, i, 2]), math.sin(poses[p, i, 2])])
            design[2 * i: 2 * i + 2, 0] = direction * dt
            design[2 * i: 2 * i + 2, 1: i + 1] = direction[:, None] * dt * dt
        # NAVSIM's regulariser rows (see lqr._velocity_fit_matrix): -a_r, the last one a_{m-2} - a_{m-3}
        regulariser = np.zeros((m - 2, m))
        for r in range(m - 2):
            regulariser[r, r + 1] = -1.0
        regulariser[m - 3, m - 1] = 1.0
        stacked = np.vstack([design, math.sqrt(penalty) * regulariser])
        target = np.concatenate([np.diff(poses[p, :, :2], axis=0).reshape(-1), np.zeros(m - 2)])
        solution = np.linalg.lstsq(stacked, target, rcond=None)[0]
        expected = solution[0] + np.concatenate([[0.0], np.cumsum(solution[1:] * dt)])
        np.testing.assert_allclose(velocity[p], expected, atol=1e-9)


def test_closed_form_horizon_matches_matrix_products():
    """Closed-form (A, B, g) of the lateral horizon dynamics vs explicitly multiplying the 10 step matrices."""
    rng = np.random.default_rng(0)
    horizon, dt = 10, 0.1
    v, c = 7.3, -0.21
    curvature = rng.normal(scale=0.05, size=horizon)
    speeds = v + c * np.arange(horizon)
    A, B, g = np.eye(3), np.zeros(3), np.zeros(3)
    for k in range(horizon):
        step = np.eye(3)
        step[0, 1] = speeds[k] * dt
        step[1, 2] = speeds[k] * dt / L
        A, B = step @ A, step @ B + np.array([0.0, 0.0, dt])
        g = step @ g + np.array([0.0, -speeds[k] * curvature[k] * dt, 0.0])
    monomials = np.array([v, c, v * v, v * c, c * c])
    a01, a12, a02, b0, b1 = lateral_horizon_coefficients(horizon, dt, L).T @ monomials
    moments = curvature @ curvature_moment_weights(horizon, dt)
    g1, g0 = moments[:2] @ monomials[:2], moments[2:] @ monomials[2:]
    np.testing.assert_allclose([a01, a12, a02, b0, b1, g0, g1],
                               [A[0, 1], A[1, 2], A[0, 2], B[0], B[1], g[0], g[1]], rtol=1e-12, atol=1e-15)
    assert B[2] == pytest.approx(horizon * dt) and g[2] == 0.0


@pytest.mark.parametrize("method", ["python", "numpy"])
def test_lqr_tracks_straight_constant_speed_reference(method):
    reference = _straight_reference(10.0)
    initial = _state(*reference[0], v=10.0)
    simulated = simulate(initial, reference[None], dt=0.1, method=method)[0]
    assert np.abs(simulated[:, :3] - reference).max() < 1e-9
    assert np.abs(simulated[:, S.VELOCITY_X] - 10.0).max() < 1e-9
    assert np.abs(simulated[:, S.STEERING_ANGLE]).max() < 1e-12


@pytest.mark.parametrize("method", ["python", "numpy"])
def test_lqr_reduces_a_lateral_offset(method):
    reference = _straight_reference(8.0, heading=0.0, start=(0.0, 0.0))
    initial = _state(0.0, 0.5, 0.0, v=8.0)  # 0.5 m left of the reference
    simulated = simulate(initial, reference[None], dt=0.1, method=method)[0]
    assert abs(simulated[-1, S.Y]) < 0.1
    assert simulated[1:, S.STEERING_ANGLE].min() < 0.0  # steers right, towards the line


def test_stopping_controller():
    config = LQRConfig()
    state = _state(v=0.1)
    reference = np.zeros((1, 3))
    accel, steering_rate = tracking_commands(state[None], reference, np.array([0.0]), np.zeros((1, 5)), config)
    assert accel[0] == pytest.approx(-0.5 * 0.1)
    assert steering_rate[0] == 0.0
    # Above the stopping speed the longitudinal LQR takes over: a = -q B / (B q B + r) (v - v_ref), B = 1 s.
    state = _state(v=0.3)
    accel, _ = tracking_commands(state[None], reference, np.array([0.0]), np.zeros((1, 5)), config)
    assert accel[0] == pytest.approx(-10.0 / 11.0 * 0.3)


def test_standstill_reference_brings_ego_to_rest():
    reference = np.tile([[5.0, 5.0, 1.0]], (41, 1))
    simulated = simulate(_state(5.0, 5.0, 1.0, v=0.15), reference[None], method="python")[0]
    assert np.all(np.diff(simulated[:, S.VELOCITY_X]) < 0)
    assert np.all(simulated[1:, S.STEERING_RATE] == 0.0)


def test_numpy_and_python_paths_agree():
    rng = np.random.default_rng(1)
    poses = np.cumsum(rng.normal(scale=[0.8, 0.3, 0.05], size=(12, 41, 3)), axis=1)
    initial = _state(v=6.0, heading=0.2, accel=0.4)
    a = simulate(initial, poses, method="numpy")
    b = simulate(initial, poses, method="python")
    assert np.abs(a - b).max() < 1e-9


def test_simulate_rejects_bad_input():
    reference = _straight_reference(5.0)[None]
    with pytest.raises(ValueError, match="initial_state"):
        simulate(np.zeros(5), reference)
    with pytest.raises(ValueError, match="reference_states"):
        simulate(_state(), reference[0])
    bad = reference.copy()
    bad[0, 3, 1] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        simulate(_state(), bad)
    with pytest.raises(ValueError, match="method"):
        simulate(_state(), reference, method="fast")


# ------------------------------------------------------------------------------------------------ trajectory


def test_relative_to_global_by_hand():
    out = relative_to_global(np.array([[1.0, 0.0, 0.0], [0.0, 2.0, math.pi]]), np.array([1.0, 2.0, math.pi / 2]))
    np.testing.assert_allclose(out[0], [1.0, 3.0, math.pi / 2], atol=1e-12)
    np.testing.assert_allclose(out[1, :2], [-1.0, 2.0], atol=1e-12)
    assert out[1, 2] == pytest.approx(-math.pi / 2, abs=1e-12)  # pi/2 + pi wrapped into (-pi, pi]


def test_heading_interpolation_takes_the_short_way_across_pi():
    headings = np.array([3.1, -3.1])
    mid = interpolate_angle(np.array([0, 100]), headings, np.array([50]))[0]
    assert abs(abs(mid) - math.pi) < 1e-9


def test_proposal_states_hold_last_pose_and_start_at_ego():
    initial = _state(10.0, 20.0, 0.5, v=3.0, accel=0.2)
    poses = np.stack([np.array([1.0, 0.0, 0.0]) * (k + 1) for k in range(4)])  # only 2 s of plan
    states = proposal_states_from_relative_poses(initial, poses, interval=0.5)
    assert states.shape == (41, STATE_SIZE)
    np.testing.assert_allclose(states[0, :3], initial[:3])
    assert states[0, S.VELOCITY_X] == 3.0  # the ego's own dynamics at t0 ...
    assert states[5, S.VELOCITY_X] == 0.0  # ... the poses carry none
    last = relative_to_global(poses[-1:], initial[:3])[0]
    np.testing.assert_allclose(states[20:, :3], np.tile(last, (21, 1)), atol=1e-9)
    np.testing.assert_allclose(states[2, :2], initial[:2] + 0.4 * (relative_to_global(poses[:1], initial[:3])[0, :2]
                                                                  - initial[:2]), atol=1e-9)


def test_pose_time_stamps_truncate_like_nuplan():
    np.testing.assert_array_equal(pose_times_us(0, 8, 0.5), np.arange(1, 9) * 500_000)
    # A real-log t0 (not a multiple of 1 s): float seconds then int() may land 1 us early, never late.
    t0_us = 1_617_000_123_456_789
    times = pose_times_us(t0_us, 8, 0.5)
    offsets = times - t0_us - np.arange(1, 9) * 500_000
    assert set(offsets.tolist()) <= {-1, 0, 1} and offsets.min() >= -1


def test_trajectory_rejects_bad_poses():
    with pytest.raises(ValueError, match="poses"):
        proposal_states_from_relative_poses(_state(), np.zeros((8, 2)))
    with pytest.raises(ValueError, match="non-finite"):
        proposal_states_from_relative_poses(_state(), np.full((8, 3), np.inf))
