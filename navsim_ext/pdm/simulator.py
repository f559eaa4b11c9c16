"""Pseudo-simulation of proposals: LQR tracking + kinematic bicycle (NAVSIM ``PDMSimulator.simulate_proposals``).

All proposals start from the same ego state; at each of the T steps the tracker turns the current state and the
proposal's reference into (acceleration, steering rate) and the bicycle model advances every proposal by dt.
Only x, y, heading of the reference are used.
"""
from __future__ import annotations

from dataclasses import replace
from typing import Optional

import numpy as np

from navsim_ext.pdm.bicycle import BicycleConfig, propagate_state
from navsim_ext.pdm.lqr import LQRConfig, curvature_moment_weights, fit_velocity_curvature_profiles, tracking_commands
from navsim_ext.pdm.simulator_scalar import rollout_scalar
from navsim_ext.pdm.states import STATE_SIZE

# Up to this many proposals the plain-Python rollout is faster than the batched numpy one (measured, 2-core VM).
SCALAR_MAX_PROPOSALS = 16


def simulate(
    initial_state: np.ndarray,
    reference_states: np.ndarray,
    dt: float = 0.1,
    lqr_config: Optional[LQRConfig] = None,
    bicycle_config: Optional[BicycleConfig] = None,
    method: str = "auto",
) -> np.ndarray:
    """Track every reference with the LQR controller on the kinematic bicycle model.

    :param initial_state: (11,) ego state at t0 (StateIndex layout); row 0 of the output.
    :param reference_states: (P, T+1, 11) or (P, T+1, 3) proposal states sampled every dt (simulator input).
    :param dt: [s] step length; NAVSIM sets the tracker's discretisation time to it as well.
    :param method: "numpy" (batched arrays), "python" (float loop per proposal) or "auto" (python for small P).
    :return: (P, T+1, 11) simulated states.
    """
    if method not in ("auto", "numpy", "python"):
        raise ValueError(f"simulate: unknown method {method!r} (auto, numpy, python)")
    initial_state = np.asarray(initial_state, dtype=np.float64).reshape(-1)
    if initial_state.shape != (STATE_SIZE,) or not np.all(np.isfinite(initial_state)):
        raise ValueError(f"simulate: initial_state must be a finite ({STATE_SIZE},) state, got {initial_state.shape}")
    reference_states = np.asarray(reference_states, dtype=np.float64)
    if reference_states.ndim != 3 or reference_states.shape[-1] not in (3, STATE_SIZE) or reference_states.shape[1] < 4 or len(reference_states) == 0:
        raise ValueError(
            f"simulate: reference_states must be (P, T+1, 3 or {STATE_SIZE}) with P >= 1, T >= 3, got {reference_states.shape}"
        )
    poses = reference_states[..., :3]
    if not np.all(np.isfinite(poses)):
        raise ValueError("simulate: reference poses contain non-finite values")
    config = lqr_config if lqr_config is not None else LQRConfig()
    if config.discretization_time != dt:  # PDMSimulator overwrites the tracker's discretisation time
        config = replace(config, discretization_time=dt)
    bicycle = bicycle_config if bicycle_config is not None else BicycleConfig()

    num_proposals, num_states = poses.shape[:2]
    horizon = config.tracking_horizon
    velocity, curvature = fit_velocity_curvature_profiles(
        poses, dt, config.jerk_penalty, config.curvature_rate_penalty
    )  # (P, T) each
    last = velocity.shape[1] - 1
    steps = np.arange(num_states - 1)
    reference_velocity = velocity[:, np.minimum(steps + horizon, last)]  # (P, T)
    curvature_windows = curvature[:, np.minimum(steps[:, None] + np.arange(horizon)[None, :], last)]  # (P, T, H)
    curvature_moments = curvature_windows @ curvature_moment_weights(horizon, dt)  # (P, T, 5)

    if method == "python" or (method == "auto" and num_proposals <= SCALAR_MAX_PROPOSALS):
        return rollout_scalar(initial_state, poses, reference_velocity, curvature_moments, dt, config, bicycle)

    simulated = np.empty((num_proposals, num_states, STATE_SIZE))
    simulated[:, 0] = initial_state
    for step in range(num_states - 1):
        accel, steering_rate = tracking_commands(
            simulated[:, step],
            poses[:, step],
            reference_velocity[:, step],
            curvature_moments[:, step],
            config,
        )
        simulated[:, step + 1] = propagate_state(simulated[:, step], accel, steering_rate, dt, bicycle)
    return simulated
