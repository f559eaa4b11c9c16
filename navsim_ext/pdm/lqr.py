"""Batched LQR trajectory tracker, NAVSIM ``BatchLQRTracker`` (+ ``batch_lqr_utils``), on arrays.

Once per proposal, a reference speed and curvature profile are fitted to its poses by two regularised least-squares
problems (velocity/acceleration with a jerk penalty, curvature/curvature-rate with a curvature-rate penalty).
Per simulation step the tracker returns (acceleration, steering rate): a P-controller when both the reference speed
10 steps ahead and the ego speed are <= ``stopping_velocity``, otherwise a one-step longitudinal LQR on
v_N = v_0 + N dt a and a one-step lateral LQR on the N-step Euler-discretised, linearised error dynamics
(lateral error, heading error, steering angle; input steering rate).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Tuple

import numpy as np

from navsim_ext.pdm.states import StateIndex
from navsim_ext.pdm.trajectory import normalize_angle
from navsim_ext.pdm.vehicle import PACIFICA

# NAVSIM batch_lqr_utils.INITIAL_CURVATURE_PENALTY: keeps the curvature fit well-posed at zero speed.
INITIAL_CURVATURE_PENALTY = 1e-10


@dataclass(frozen=True)
class LQRConfig:
    """NAVSIM ``BatchLQRTracker`` defaults (``discretization_time`` is set to the proposal interval by PDMSimulator)."""

    q_longitudinal: float = 10.0  # velocity error weight
    r_longitudinal: float = 1.0  # acceleration weight
    q_lateral: Tuple[float, float, float] = (1.0, 10.0, 0.0)  # lateral error, heading error, steering angle
    r_lateral: float = 1.0  # steering rate weight
    discretization_time: float = 0.1
    tracking_horizon: int = 10
    jerk_penalty: float = 1e-4
    curvature_rate_penalty: float = 1e-2
    stopping_proportional_gain: float = 0.5
    stopping_velocity: float = 0.2  # [m/s]
    wheel_base: float = PACIFICA.wheel_base


# ------------------------------------------------------------------------------------------------ profile fitting


def _integration_matrix(num: int, dt: float) -> np.ndarray:
    """(num, num) map from (x0, rate_0..rate_{num-2}) to the profile x0 + dt * cumsum(rates) (zero-padded)."""
    matrix = np.tril(np.full((num, num), dt), k=0)
    matrix[:, 0] = 1.0
    return matrix


@lru_cache(maxsize=8)
def _velocity_fit_matrix(num_displacements: int, dt: float, jerk_penalty: float) -> np.ndarray:
    """(M, M) matrix W with velocity_profile = along_heading_displacements @ W.T (``_fit_initial_velocity_...``).

    NAVSIM solves min ||y - A x||^2 + jerk_penalty ||R x||^2 per proposal, x = (v0, a_0..a_{M-2}), where the row pair
    of displacement i is (cos h_i, sin h_i) * c_i with c_i0 = dt, c_ij = dt^2 (1 <= j <= i). Because
    cos^2 + sin^2 = 1, A^T A = C^T C does not depend on the headings and A^T y = C^T d with d_i the displacement
    along heading h_i, so the whole fit is one constant linear map of d.
    """
    m = num_displacements
    coeffs = np.tril(np.full((m, m), dt * dt), k=0)
    coeffs[:, 0] = dt
    # NAVSIM's ``_make_banded_difference_matrix`` writes +I then -I into overlapping column ranges, so the second
    # write clears all but the last +1: the "jerk" rows are -a_r, except the last, a_{M-2} - a_{M-3}. Reproduced.
    jerk = np.zeros((m - 2, m))
    jerk[np.arange(m - 2), np.arange(1, m - 1)] = -1.0
    jerk[m - 3, m - 1] = 1.0
    normal = coeffs.T @ coeffs + jerk_penalty * (jerk.T @ jerk)
    solution_map = np.linalg.solve(normal, coeffs.T)  # x = solution_map @ d
    return _read_only(_integration_matrix(m, dt) @ solution_map)


def _read_only(array: np.ndarray) -> np.ndarray:
    """Cached constants are shared between calls: make accidental in-place edits fail loudly."""
    array.setflags(write=False)
    return array


def _curvature_smoothing_tridiagonal(num: int, dt: float, curvature_rate_penalty: float) -> Tuple[np.ndarray, float]:
    """Diagonal (num,) and constant off-diagonal of penalty / dt^2 * D^T D + 1e-10 e_0 e_0^T (D: first differences)."""
    weight = curvature_rate_penalty / (dt * dt)
    diagonal = np.full(num, 2.0 * weight)
    diagonal[[0, -1]] = weight
    diagonal[0] += INITIAL_CURVATURE_PENALTY
    return diagonal, -weight


def _solve_tridiagonal_thomas(diagonal: np.ndarray, off_diagonal: float, rhs: np.ndarray) -> np.ndarray:
    """Batched Thomas algorithm for symmetric positive-definite tridiagonal systems (no pivoting needed).

    :param diagonal: (P, M); :param off_diagonal: the constant sub/super-diagonal; :param rhs: (P, M). :return: (P, M).
    """
    num = diagonal.shape[1]
    diag_t, rhs_t = diagonal.T, rhs.T  # rows are contiguous after the copies below
    upper = np.empty_like(diag_t)
    forward = np.empty_like(rhs_t)
    pivot = diag_t[0].copy()
    upper[0] = off_diagonal / pivot
    forward[0] = rhs_t[0] / pivot
    for i in range(1, num):
        pivot = diag_t[i] - off_diagonal * upper[i - 1]
        upper[i] = off_diagonal / pivot
        forward[i] = (rhs_t[i] - off_diagonal * forward[i - 1]) / pivot
    solution = np.empty_like(rhs_t)
    solution[-1] = forward[-1]
    for i in range(num - 2, -1, -1):
        solution[i] = forward[i] - upper[i] * solution[i + 1]
    return solution.T


# Dense batched LU is cheaper than the sequential Thomas sweep for small batches (numpy call overhead).
DENSE_SOLVE_MAX_PROPOSALS = 32


def fit_velocity_curvature_profiles(
    poses: np.ndarray, dt: float, jerk_penalty: float, curvature_rate_penalty: float
) -> Tuple[np.ndarray, np.ndarray]:
    """Reference speed and curvature profiles of pose sequences (``get_velocity_curvature_profiles_...``).

    The curvature problem min ||y - diag(v dt) kappa||^2 + penalty ||d kappa / dt||^2 + 1e-10 kappa_0^2 (y = heading
    increments) is the same as NAVSIM's fit over (kappa_0, curvature rates) after the change of variables
    kappa = integration(x), but its normal matrix is tridiagonal and far better conditioned.
    :param poses: (P, N, 3) poses sampled every dt seconds.
    :return: velocity (P, N-1) [m/s] and curvature (P, N-1) [1/m] profiles.
    """
    displacements = np.diff(poses, axis=1)  # (P, N-1, 3)
    headings = poses[:, :-1, 2]
    along_heading = displacements[..., 0] * np.cos(headings) + displacements[..., 1] * np.sin(headings)
    num = along_heading.shape[1]
    velocity = along_heading @ _velocity_fit_matrix(num, dt, jerk_penalty).T

    heading_increments = normalize_angle(displacements[..., 2])
    weights = velocity * dt  # (P, M): d heading_i = v_i dt kappa_i
    smoothing_diagonal, off_diagonal = _curvature_smoothing_tridiagonal(num, dt, curvature_rate_penalty)
    diagonal = smoothing_diagonal + weights * weights
    rhs = weights * heading_increments
    if len(poses) > DENSE_SOLVE_MAX_PROPOSALS:
        return velocity, _solve_tridiagonal_thomas(diagonal, off_diagonal, rhs)
    normal = np.zeros((len(poses), num, num))
    index = np.arange(num)
    normal[:, index, index] = diagonal
    normal[:, index[1:], index[:-1]] = off_diagonal
    normal[:, index[:-1], index[1:]] = off_diagonal
    return velocity, np.linalg.solve(normal, rhs[..., None])[..., 0]


# ------------------------------------------------------------------------------------------------ per-step control
#
# The lateral LQR linearises about speeds v_k = v + k c (k = 0..H-1; c = a_lqr dt, the LQR acceleration held over
# the horizon) and accumulates the H Euler steps  e <- (I + v_k dt E01 + v_k dt / L E12) e + B_in u + g_k  into
# e_H = A e_0 + B u + g. Every entry of A, B and g is a running sum of products of v_k (and the reference
# curvature kappa_k for g), i.e. a quadratic polynomial in (v, c). The coefficients depend only on (H, dt, L)
# and on kappa, so they are computed once instead of multiplying 10 batched 3x3 matrices at every step.

MONOMIALS = 5  # v, c, v*v, v*c, c*c


@lru_cache(maxsize=8)
def lateral_horizon_coefficients(horizon: int, dt: float, wheel_base: float) -> np.ndarray:
    """(5 monomials, 5) map to (A01, A12, A02, B0, B1) of the horizon dynamics (NAVSIM ``_lateral_lqr_controller``).

    A = prod_k M_k with M_k = I + m_k E01 + m_k / L E12 (m_k = v_k dt) has A01 = sum m_k, A12 = sum m_k / L and
    A02 = sum_{j<k} m_k m_j / L; B (input: steering rate, entering the steering angle with dt per step) has
    B1 = sum_k (m_k / L) k dt and B0 = sum_{j<k} m_k (m_j / L) j dt. B2 = H dt has zero weight in the cost.
    """
    k = np.arange(horizon, dtype=np.float64)
    kk, jj = np.meshgrid(k, k, indexing="ij")
    lower = jj < kk  # pairs (k, j) with j < k
    pair_k, pair_j = kk[lower], jj[lower]

    def linear(weights: np.ndarray) -> np.ndarray:  # sum_k w_k (v + k c)
        return np.array([weights.sum(), (weights * k).sum(), 0.0, 0.0, 0.0])

    def quadratic(weights: np.ndarray) -> np.ndarray:  # sum_{j<k} w_kj (v + k c)(v + j c)
        return np.array([0.0, 0.0, weights.sum(), (weights * (pair_k + pair_j)).sum(), (weights * pair_k * pair_j).sum()])

    ones_pairs = np.ones(len(pair_k))
    columns = [
        linear(np.full(horizon, dt)),  # A01
        linear(np.full(horizon, dt / wheel_base)),  # A12
        quadratic(ones_pairs * dt * dt / wheel_base),  # A02
        quadratic(pair_j * dt * dt * dt / wheel_base),  # B0
        linear(k * dt * dt / wheel_base),  # B1
    ]
    return _read_only(np.stack(columns, axis=1))


@lru_cache(maxsize=8)
def curvature_moment_weights(horizon: int, dt: float) -> np.ndarray:
    """(H, 5) weights w: (kappa_window @ w) are the monomial coefficients of the affine terms (curvature drift).

    Columns 0-1: g1 = -dt sum_k v_k kappa_k (coefficients of v, c); columns 2-4: g0 = -dt^2 sum_{j<k} v_k v_j kappa_j
    (coefficients of v*v, v*c, c*c). g2 = 0.
    """
    k = np.arange(horizon, dtype=np.float64)
    weights = np.zeros((horizon, MONOMIALS))
    weights[:, 0] = -dt
    weights[:, 1] = -dt * k
    for j in range(horizon):  # kappa_j pairs with every later step k > j
        later = k[j + 1 :]
        weights[j, 2] = -dt * dt * len(later)
        weights[j, 3] = -dt * dt * (later + j).sum()
        weights[j, 4] = -dt * dt * (later * j).sum()
    return _read_only(weights)


def longitudinal_gain(config: LQRConfig) -> float:
    """Closed-form one-step longitudinal LQR gain with B = N dt (NAVSIM ``_solve_one_step_longitudinal_lqr``)."""
    b = config.tracking_horizon * config.discretization_time
    q, r = config.q_longitudinal, config.r_longitudinal
    return -1.0 / (b * q * b + r) * b * q


def tracking_commands(
    states: np.ndarray,
    reference: np.ndarray,
    reference_velocity: np.ndarray,
    curvature_moments: np.ndarray,
    config: LQRConfig,
) -> Tuple[np.ndarray, np.ndarray]:
    """Acceleration and steering-rate commands for one step (NAVSIM ``BatchLQRTracker.track_trajectory``).

    :param states: (P, 11) current ego states.
    :param reference: (P, 3) reference pose at the current step index.
    :param reference_velocity: (P,) fitted reference speed ``tracking_horizon`` steps ahead (clamped to the end).
    :param curvature_moments: (P, 5) window of fitted curvature (next H steps, held at the end) @
        :func:`curvature_moment_weights`.
    :return: acceleration (P,) [m/s^2], steering rate (P,) [rad/s].
    """
    S = StateIndex
    dt = config.discretization_time
    x_error = states[:, S.X] - reference[:, 0]
    y_error = states[:, S.Y] - reference[:, 1]
    lateral_error = y_error * np.cos(reference[:, 2]) - x_error * np.sin(reference[:, 2])
    heading_error = normalize_angle(states[:, S.HEADING] - reference[:, 2])
    steering = states[:, S.STEERING_ANGLE]
    velocity = states[:, S.VELOCITY_X]

    velocity_error = velocity - reference_velocity
    stopping = (reference_velocity <= config.stopping_velocity) & (velocity <= config.stopping_velocity)
    lqr_accel = longitudinal_gain(config) * velocity_error

    increment = lqr_accel * dt
    monomials = np.stack([velocity, increment, velocity * velocity, velocity * increment, increment * increment])
    a01, a12, a02, b0, b1 = lateral_horizon_coefficients(config.tracking_horizon, dt, config.wheel_base).T @ monomials
    affine = curvature_moments * monomials.T  # (P, 5)
    g1 = affine[:, 0] + affine[:, 1]
    g0 = affine[:, 2] + affine[:, 3] + affine[:, 4]

    q_lateral, q_heading, q_steering = config.q_lateral
    error0 = lateral_error + a01 * heading_error + a02 * steering + g0
    error1 = normalize_angle(heading_error + a12 * steering + g1)
    weighted_b0, weighted_b1 = b0 * q_lateral, b1 * q_heading
    numerator = weighted_b0 * error0 + weighted_b1 * error1
    denominator = weighted_b0 * b0 + weighted_b1 * b1 + config.r_lateral
    if q_steering != 0.0:  # NAVSIM default 0: the steering angle error (B2 = H dt) does not enter the cost
        b2 = config.tracking_horizon * dt
        numerator = numerator + b2 * q_steering * normalize_angle(steering)
        denominator = denominator + b2 * q_steering * b2
    steering_rate = -numerator / denominator

    accel = np.where(stopping, -config.stopping_proportional_gain * velocity_error, lqr_accel)
    steering_rate = np.where(stopping, 0.0, steering_rate)
    return accel, steering_rate
