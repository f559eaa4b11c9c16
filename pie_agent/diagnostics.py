"""Where a trained PIE loses its trajectory error: fitting, mode selection or regression.

:func:`trajectory_fit` runs a model in eval mode (the paper's inference) over cached ``(features, targets)`` batches
and splits the L1 of the chosen trajectory into what the diffusion head could have done:

* ``l1_chosen`` - the trajectory the planner outputs (highest-scoring mode); the validation loss is 12x this;
* ``l1_oracle`` - the best of the K refined candidates: the regression ceiling with a perfect classifier;
* ``l1_at_nearest_anchor`` - the candidate grown from the anchor nearest the ground truth, the one the loss trains;
* ``mode_hit_rate`` - how often the chosen mode is that one;
* ``final_point_error_m`` - mean distance of the last waypoint (x, y) to the ground truth.

Run it on training logs and held-out logs: equal numbers mean the model underfits (more steps or a faster model
help, more data does not); a gap means it overfits. The MLP head has no candidates: only the first and last entries.

:func:`agent_detection` asks the same of the perception the planner conditions on: recall and precision of the
agent head's confident boxes against the target boxes (matched by centre distance), their centre / heading error
and the velocity head's error next to what predicting zero velocity would cost.
"""
from __future__ import annotations

from contextlib import contextmanager
from typing import Dict, Iterable, Iterator, Optional, Tuple

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment

from navsim_ext.common.se2 import normalize_angle
from pie_agent.loss import nearest_anchor

Batch = Tuple[Dict[str, torch.Tensor], Dict[str, torch.Tensor]]


@contextmanager
def _seeded_eval(model: torch.nn.Module, seed: int) -> Iterator[None]:
    """Eval mode and a seeded diffusion noise for the block; the model's train/eval mode is restored after it."""
    was_training = model.training
    model.eval()
    torch.manual_seed(seed)
    try:
        yield
    finally:
        model.train(was_training)


@torch.no_grad()
def trajectory_fit(model: torch.nn.Module, batches: Iterable[Batch], seed: int = 0,
                   max_samples: Optional[int] = None) -> Dict[str, float]:
    """Mean trajectory errors of ``model`` (a :class:`pie_agent.model.pie.PIEModel`) over ``batches``.

    batches yield (features, targets) with ``targets["trajectory"]`` (B, P, 3); L1 is over x, y, heading (metres and
    radians, as the loss). The diffusion noise is seeded, so a rerun gives the same numbers. Returns floats and
    ``samples``; raises ValueError when ``batches`` is empty.
    """
    sums: Dict[str, float] = {}
    count = 0
    with _seeded_eval(model, seed):
        for features, targets in batches:
            gt = targets["trajectory"].float()
            pred = model(features)
            chosen = pred["trajectory"].float()
            parts = {"l1_chosen": (chosen - gt).abs().mean(dim=(1, 2)),
                     "final_point_error_m": (chosen[:, -1, :2] - gt[:, -1, :2]).norm(dim=-1)}
            if "trajectory_candidates" in pred:
                per_mode = (pred["trajectory_candidates"].float() - gt[:, None]).abs().mean(dim=(2, 3))  # (B, K)
                nearest = nearest_anchor(pred["anchors"], gt)
                rows = torch.arange(len(gt))
                parts.update(l1_oracle=per_mode.min(dim=-1).values, l1_at_nearest_anchor=per_mode[rows, nearest],
                             mode_hit_rate=(pred["trajectory_mode"] == nearest).float())
            for key, values in parts.items():
                sums[key] = sums.get(key, 0.0) + float(values.sum())
            count += len(gt)
            if max_samples is not None and count >= max_samples:
                break
    if count == 0:
        raise ValueError("trajectory_fit: no batches (empty dataset?)")
    return {"samples": count, **{key: round(value / count, 4) for key, value in sums.items()}}


def match_agents(pred_xy: np.ndarray, pred_prob: np.ndarray, gt_xy: np.ndarray, gt_valid: np.ndarray,
                 radius_m: float = 2.0, threshold: float = 0.5) -> Tuple[np.ndarray, np.ndarray]:
    """One sample: pred_xy (Np, 2), pred_prob (Np,), gt_xy (Ng, 2), gt_valid (Ng,) bool -> (pred_rows, gt_rows).

    Minimum-total-distance assignment (Hungarian) between the predictions with probability >= ``threshold`` and the
    valid targets; a pair farther apart than ``radius_m`` counts as no match. Rows index the original arrays.
    """
    pred_rows = np.flatnonzero(np.asarray(pred_prob) >= threshold)
    gt_rows = np.flatnonzero(np.asarray(gt_valid, dtype=bool))
    if len(pred_rows) == 0 or len(gt_rows) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    distance = np.linalg.norm(np.asarray(pred_xy)[pred_rows, None, :2] - np.asarray(gt_xy)[None, gt_rows, :2], axis=-1)
    # Gating by a large finite cost (not inf) keeps the assignment feasible; gated pairs are dropped afterwards.
    rows, cols = linear_sum_assignment(np.where(distance <= radius_m, distance, 1e6))
    keep = distance[rows, cols] <= radius_m
    return pred_rows[rows[keep]], gt_rows[cols[keep]]


@torch.no_grad()
def agent_detection(model: torch.nn.Module, batches: Iterable[Batch], radius_m: float = 2.0, threshold: float = 0.5,
                    near_m: float = 16.0, seed: int = 0, max_samples: Optional[int] = None) -> Dict[str, Optional[float]]:
    """Quality of the agent (and velocity) head of ``model`` over ``batches`` (eval mode, seeded).

    targets need ``agent_states`` (B, N, 5) [x, y, heading, length, width], ``agent_labels`` (B, N) and, for the
    velocity entries, ``agent_velocities`` (B, N, 2). A prediction is confident when sigmoid(logit) >= threshold;
    matching: :func:`match_agents`. Returns counts, ``recall``, ``precision``, ``recall_within_<near_m>m`` (targets
    whose centre is within ``near_m`` of the ego), mean ``centre_error_m`` and ``heading_error_rad`` of the matches
    and, when the model predicts velocities, ``velocity_error_mps`` (mean |v_pred - v_gt|) beside
    ``velocity_error_if_zero_mps`` (mean |v_gt|) of the same matches. A ratio without a denominator is None.
    """
    totals = dict(gt=0, predicted=0, matched=0, near=0, near_matched=0)
    errors: Dict[str, float] = dict(centre=0.0, heading=0.0, velocity=0.0, velocity_zero=0.0)
    samples, with_velocity = 0, False
    with _seeded_eval(model, seed):
        for features, targets in batches:
            pred = model(features)
            pred_states = pred["agent_states"].float().cpu().numpy()
            pred_prob = pred["agent_labels"].float().sigmoid().cpu().numpy()
            gt_states = targets["agent_states"].float().cpu().numpy()
            gt_valid = targets["agent_labels"].bool().cpu().numpy()
            with_velocity = "agent_velocities" in pred and "agent_velocities" in targets
            if with_velocity:  # converted once per batch, indexed per sample below
                pred_vel = pred["agent_velocities"].float().cpu().numpy()
                gt_vel = targets["agent_velocities"].float().cpu().numpy()
            for b in range(len(gt_states)):
                p_rows, g_rows = match_agents(pred_states[b], pred_prob[b], gt_states[b], gt_valid[b], radius_m,
                                              threshold)
                near = gt_valid[b] & (np.linalg.norm(gt_states[b, :, :2], axis=-1) <= near_m)
                totals["gt"] += int(gt_valid[b].sum())
                totals["predicted"] += int((pred_prob[b] >= threshold).sum())
                totals["matched"] += len(g_rows)
                totals["near"] += int(near.sum())
                totals["near_matched"] += int(near[g_rows].sum())
                p, g = pred_states[b, p_rows], gt_states[b, g_rows]
                errors["centre"] += float(np.linalg.norm(p[:, :2] - g[:, :2], axis=-1).sum())
                errors["heading"] += float(np.abs(normalize_angle(p[:, 2] - g[:, 2])).sum())
                if with_velocity:
                    v_pred, v_gt = pred_vel[b, p_rows], gt_vel[b, g_rows]
                    errors["velocity"] += float(np.linalg.norm(v_pred - v_gt, axis=-1).sum())
                    errors["velocity_zero"] += float(np.linalg.norm(v_gt, axis=-1).sum())
            samples += len(gt_states)
            if max_samples is not None and samples >= max_samples:
                break
    if samples == 0:
        raise ValueError("agent_detection: no batches (empty dataset?)")

    def ratio(numerator: float, denominator: float) -> Optional[float]:
        return round(numerator / denominator, 4) if denominator else None

    matched = totals["matched"]
    report = {"samples": samples, "gt_agents": totals["gt"], "predicted_agents": totals["predicted"],
              "matched": matched, "recall": ratio(matched, totals["gt"]),
              "precision": ratio(matched, totals["predicted"]),
              f"recall_within_{near_m:g}m": ratio(totals["near_matched"], totals["near"]),
              "centre_error_m": ratio(errors["centre"], matched), "heading_error_rad": ratio(errors["heading"], matched)}
    if with_velocity:
        report.update(velocity_error_mps=ratio(errors["velocity"], matched),
                      velocity_error_if_zero_mps=ratio(errors["velocity_zero"], matched))
    return report


__all__ = ["trajectory_fit", "match_agents", "agent_detection"]
