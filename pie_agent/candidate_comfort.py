"""History comfort of PIE's candidates as re-ranker features - not in the paper.

EPDMS's history comfort (HC) joins the ego's logged past to the simulated candidate and checks six comfort bounds
over the whole sequence. Both halves are the agent's own: the past is ``AgentInput.ego_statuses`` and the
simulation starts from the current status, so :mod:`navsim_ext.pdm.ego_comfort` computes each candidate's HC
exactly (it equals the official scorer's on every reference pair). The feature builder writes the history
(:data:`EGO_HISTORY_KEY`); :func:`comfort_features` turns it and the candidates into :data:`COMFORT_FEATURE_NAMES`
columns: the HC verdict and each bound's, 1 = within it. Shapes in each docstring.
"""
from __future__ import annotations

import numpy as np
import torch

from navsim_ext.pdm.ego_comfort import COMFORT_CHECK_NAMES, HISTORY_COLUMNS, candidate_comfort_checks, \
    ego_history_array

EGO_HISTORY_KEY = "ego_history_feature"  # (H, 7) float64: HISTORY_COLUMNS of every history frame, oldest first
COMFORT_FEATURE_NAMES = ("hc_pass",) + tuple(f"hc_{name}" for name in COMFORT_CHECK_NAMES)


def ego_history_feature(ego_statuses) -> torch.Tensor:
    """``AgentInput.ego_statuses`` -> (H, 7) float64 tensor of :data:`HISTORY_COLUMNS` (float64: the jerk bounds
    difference the history twice, and float32 rounding would move candidates across them)."""
    return torch.from_numpy(ego_history_array(ego_statuses))


def comfort_features(candidates: torch.Tensor, ego_history: torch.Tensor, interval: float = 0.5,
                     simulated=None) -> torch.Tensor:
    """(B, K, P, 3) candidate poses in the current rear-axle frame and (B, H, 7) histories -> (B, K, 7) float32
    :data:`COMFORT_FEATURE_NAMES` (1.0 = comfortable / within the bound). One LQR + bicycle simulation of the K
    candidates per sample on the CPU (~5 ms for 20), or none with ``simulated`` (B, K, 41, 11), the caller's
    :func:`pie_agent.tracked_path.simulate_batch` of the same inputs."""
    if candidates.ndim != 4 or ego_history.ndim != 3 or len(candidates) != len(ego_history) or \
            ego_history.shape[-1] != len(HISTORY_COLUMNS):
        raise ValueError(f"comfort_features: candidates {tuple(candidates.shape)} must be (B, K, P, 3) and "
                         f"ego_history {tuple(ego_history.shape)} (B, H, {len(HISTORY_COLUMNS)})")
    poses = candidates.detach().double().cpu().numpy()
    history = ego_history.detach().double().cpu().numpy()
    rows = []
    for index, (sample_poses, sample_history) in enumerate(zip(poses, history)):
        checks = candidate_comfort_checks(sample_poses, sample_history, interval,
                                          None if simulated is None else simulated[index])  # (K, 6)
        rows.append(np.concatenate([checks.all(axis=-1, keepdims=True), checks], axis=-1))
    return torch.from_numpy(np.stack(rows).astype(np.float32)).to(candidates.device)


def gate_on_comfort(scores, features):
    """(..., K) scores and (..., K, F) re-ranker features whose last :data:`COMFORT_FEATURE_NAMES` columns are the
    comfort ones -> the scores with every candidate that fails HC pushed below every one that passes (numpy or
    torch, same type back). A sample without a passing candidate keeps its scores: the gate never empties a choice.
    Why a hard gate on top of a learned score: HC is known exactly (not predicted), so the fit need not learn it."""
    passes = features[..., -len(COMFORT_FEATURE_NAMES)] > 0.5  # (..., K) the hc_pass column
    if isinstance(scores, torch.Tensor):
        any_pass = passes.any(dim=-1, keepdim=True)
        spread = (scores.max(dim=-1, keepdim=True).values - scores.min(dim=-1, keepdim=True).values) + 1.0
    else:
        scores, passes = np.asarray(scores, dtype=np.float64), np.asarray(passes)
        any_pass = passes.any(axis=-1, keepdims=True)
        spread = np.ptp(scores, axis=-1, keepdims=True) + 1.0
    # subtracting more than the spread keeps the order within each group and puts all failures below all passes
    return scores - spread * (any_pass & ~passes)


__all__ = ["EGO_HISTORY_KEY", "COMFORT_FEATURE_NAMES", "ego_history_feature", "comfort_features", "gate_on_comfort"]
