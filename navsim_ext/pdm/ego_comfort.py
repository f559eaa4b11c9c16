"""History comfort (EPDMS HC) of candidate trajectories, computed from what the agent itself sees.

The v2 scorer's HC prepends the ego's logged past states to the *simulated* proposal (LQR tracker on the kinematic
bicycle, :mod:`navsim_ext.pdm.simulator`) and checks nuPlan's six comfort bounds over the whole sequence. Both halves
are known to a planner: the past states are its own ``AgentInput.ego_statuses`` (pose in the current ego frame,
velocity, acceleration), and the simulation starts from the current status. The bounds depend on accelerations,
jerks and heading rates only, so computing them in the current ego frame instead of the global one changes nothing:
a planner can check HC of each of its candidates before it commits to one. Shapes in each docstring.
"""
from __future__ import annotations

from typing import Optional

import numpy as np

from navsim_ext.pdm.context import DT, NUM_POSES
from navsim_ext.pdm.metrics.comfort import comfort_checks_with_history
from navsim_ext.pdm.simulator import simulate
from navsim_ext.pdm.states import STATE_SIZE
from navsim_ext.pdm.trajectory import proposal_states_from_relative_poses, sample_states_us

HISTORY_COLUMNS = ("x", "y", "heading", "vx", "vy", "ax", "ay")  # one row per history frame, oldest first
COMFORT_CHECK_NAMES = ("lon_acc", "lat_acc", "jerk", "lon_jerk", "yaw_acc", "yaw_rate")  # comfort_checks' order


def ego_history_array(ego_statuses) -> np.ndarray:
    """``AgentInput.ego_statuses`` (H frames, oldest first, poses in the current ego frame) -> (H, 7) float64 rows of
    :data:`HISTORY_COLUMNS`."""
    rows = [np.concatenate([np.asarray(s.ego_pose, dtype=np.float64).reshape(-1)[:3],
                            np.asarray(s.ego_velocity, dtype=np.float64).reshape(-1)[:2],
                            np.asarray(s.ego_acceleration, dtype=np.float64).reshape(-1)[:2]]) for s in ego_statuses]
    if not rows:
        raise ValueError("ego_history_array: no ego statuses")
    return np.stack(rows)


def _states(history: np.ndarray) -> np.ndarray:
    """(H, 7) -> (H, 11) state rows with zero steering and yaw rate (as the metric cache builds them)."""
    states = np.zeros((len(history), STATE_SIZE), dtype=np.float64)
    states[:, :7] = history
    return states


def past_states(history: np.ndarray, interval: float = 0.5) -> Optional[np.ndarray]:
    """The scorer's HC prefix: the (H, 7) history sampled every 0.1 s from its first frame, the last sample (the
    current frame) dropped; (S, 11), or None with fewer than two frames (then HC is 1, as in the scorer)."""
    if len(history) < 2:
        return None
    times = np.round(np.arange(len(history)) * interval * 1e6).astype(np.int64)
    sample = np.arange(times[0], times[-1], int(round(DT * 1e6)), dtype=np.int64)[:-1]
    states = _states(history)
    return sample_states_us(times, states[:, :3], sample, states[:, 3:8])


def _check_inputs(candidates: np.ndarray, history: np.ndarray, what: str) -> tuple:
    candidates = np.asarray(candidates, dtype=np.float64)
    history = np.asarray(history, dtype=np.float64)
    if candidates.ndim != 3 or candidates.shape[-1] != 3 or not len(candidates):
        raise ValueError(f"{what}: candidates must be (K, P, 3) with K >= 1, got {candidates.shape}")
    if history.ndim != 2 or history.shape[-1] != len(HISTORY_COLUMNS) or not len(history):
        raise ValueError(f"{what}: history must be (H, {len(HISTORY_COLUMNS)}), got {history.shape}")
    if not (np.all(np.isfinite(candidates)) and np.all(np.isfinite(history))):
        raise ValueError(f"{what}: non-finite candidates or history")
    return candidates, history


def simulate_candidates(candidates: np.ndarray, history: np.ndarray, interval: float = 0.5) -> np.ndarray:
    """The path the scorer will drive for each candidate: its LQR tracker on the kinematic bicycle from the current
    status, as in :func:`navsim_ext.pdm.scorer.pdm_score_batch`, in the current rear-axle frame.

    :param candidates: (K, P, 3) poses (x, y, heading) in the current rear-axle frame at ``interval``, 2*interval,
        ... seconds. :param history: (H, 7) :data:`HISTORY_COLUMNS`, oldest first, the last row the current frame.
    :return: (K, NUM_POSES + 1, 11) StateIndex rows 0.1 s apart, the first the current state.
    """
    candidates, history = _check_inputs(candidates, history, "simulate_candidates")
    current = _states(history[-1:])[0]
    current[:3] = 0.0  # the candidates' frame is the current rear axle
    # the current frame's own pose in the history is ~0 already; using exactly 0 keeps both halves consistent
    proposals = proposal_states_from_relative_poses(current, candidates, interval, NUM_POSES, DT)
    return simulate(current, proposals, DT)


def candidate_comfort_checks(candidates: np.ndarray, history: np.ndarray, interval: float = 0.5,
                             simulated: Optional[np.ndarray] = None) -> np.ndarray:
    """The six HC bounds of each candidate, as the v2 scorer would evaluate them.

    :param candidates: (K, P, 3) and :param history: (H, 7) as in :func:`simulate_candidates`; :param simulated:
        its result for these inputs when the caller has it already (the simulation is most of the cost).
    :return: (K, 6) bool, True = within the bound (:data:`COMFORT_CHECK_NAMES`); HC passes where a row is all True.
    """
    candidates, history = _check_inputs(candidates, history, "candidate_comfort_checks")
    prefix = past_states(history, interval)
    if prefix is None:
        return np.ones((len(candidates), len(COMFORT_CHECK_NAMES)), dtype=bool)
    if simulated is None:
        simulated = simulate_candidates(candidates, history, interval)
    elif simulated.shape[:2] != (len(candidates), NUM_POSES + 1):
        raise ValueError(f"candidate_comfort_checks: simulated {simulated.shape} must be ({len(candidates)}, "
                         f"{NUM_POSES + 1}, 11)")
    return comfort_checks_with_history(simulated, prefix, DT)


def candidate_history_comfort(candidates: np.ndarray, history: np.ndarray, interval: float = 0.5) -> np.ndarray:
    """(K, P, 3) candidates, (H, 7) history -> (K,) float64 HC (1 = comfortable), see
    :func:`candidate_comfort_checks`."""
    return candidate_comfort_checks(candidates, history, interval).all(axis=-1).astype(np.float64)


__all__ = ["HISTORY_COLUMNS", "COMFORT_CHECK_NAMES", "ego_history_array", "past_states", "candidate_comfort_checks",
           "candidate_history_comfort"]
