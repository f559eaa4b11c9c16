"""Where a trained PIE loses: trajectory fitting and mode selection, and the perception it plans on.

Each diagnostic is an accumulator fed by one seeded eval-mode pass (the paper's inference) over cached
``(features, targets)`` batches; :func:`diagnose` runs all three in one pass, and each also has a function of its
own. :func:`trajectory_fit` splits the L1 of the chosen trajectory into what the diffusion head could have done:

* ``l1_chosen`` - the trajectory the planner outputs (highest-scoring mode); the validation loss is 12x this;
* ``l1_oracle`` - the best of the K refined candidates: the regression ceiling with a perfect classifier;
* ``l1_at_nearest_anchor`` - the candidate grown from the anchor nearest the ground truth, the one the loss trains;
* ``mode_hit_rate`` - how often the chosen mode is that one;
* ``final_point_error_m`` - mean distance of the last waypoint (x, y) to the ground truth.

Run it on training logs and held-out logs: equal numbers mean the model underfits (more steps or a faster model
help, more data does not); a gap means it overfits. The MLP head has no candidates: only the first and last entries.

:func:`agent_detection` asks the same of the agent head: recall and precision of its confident boxes against the
target boxes (matched by centre distance), their centre / heading error and the velocity head's error next to what
predicting zero velocity would cost. :func:`bev_segmentation` scores the BEV semantic head (the auxiliary task that
teaches the trunk the road): per-class IoU of its argmax against the rasterised target, and ``drivable_iou`` of
road and centre-line pixels together (the surface DAC is scored on, whichever of the two a pixel is painted).
"""
from __future__ import annotations

from contextlib import contextmanager
from typing import Any, Dict, Iterable, Iterator, Mapping, Optional, Sequence, Tuple

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment

from navsim_ext.common.se2 import normalize_angle
from pie_agent.bev_semantic import BEV_CLASS_NAMES, CENTERLINE, ROAD
from pie_agent.loss import nearest_anchor

Batch = Tuple[Dict[str, torch.Tensor], Dict[str, torch.Tensor]]
Predictions = Dict[str, torch.Tensor]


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


def _ratio(numerator: float, denominator: float) -> Optional[float]:
    """A rounded ratio, None without a denominator (never a made-up 0)."""
    return round(numerator / denominator, 4) if denominator else None


class TrajectoryFit:
    """Accumulates the trajectory errors listed in the module docstring; ``targets["trajectory"]`` (B, P, 3), L1
    over x, y, heading (metres and radians, as the loss)."""

    def __init__(self) -> None:
        self.sums: Dict[str, float] = {}
        self.count = 0

    def update(self, pred: Predictions, targets: Mapping[str, torch.Tensor]) -> None:
        gt = targets["trajectory"].float()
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
            self.sums[key] = self.sums.get(key, 0.0) + float(values.sum())
        self.count += len(gt)

    def result(self) -> Dict[str, float]:
        return {"samples": self.count, **{key: round(value / self.count, 4) for key, value in self.sums.items()}}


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


class AgentDetection:
    """Accumulates the agent-head quality described in :func:`agent_detection`."""

    def __init__(self, radius_m: float = 2.0, threshold: float = 0.5, near_m: float = 16.0, prefix: str = "") -> None:
        self.radius_m, self.threshold, self.near_m = radius_m, threshold, near_m
        self.prefix = prefix  # "dense_": the dense vehicle head's boxes (PIEConfig.dense_agent_head)
        self.totals = dict(gt=0, predicted=0, matched=0, near=0, near_matched=0)
        self.errors: Dict[str, float] = dict(centre=0.0, heading=0.0, velocity=0.0, velocity_zero=0.0)
        self.samples, self.with_velocity = 0, False

    def update(self, pred: Predictions, targets: Mapping[str, torch.Tensor]) -> None:
        key = self.prefix
        pred_states = pred[f"{key}agent_states"].float().cpu().numpy()
        pred_prob = pred[f"{key}agent_labels"].float().sigmoid().cpu().numpy()
        gt_states = targets["agent_states"].float().cpu().numpy()
        gt_valid = targets["agent_labels"].bool().cpu().numpy()
        self.with_velocity = f"{key}agent_velocities" in pred and "agent_velocities" in targets
        if self.with_velocity:  # converted once per batch, indexed per sample below
            pred_vel = pred[f"{key}agent_velocities"].float().cpu().numpy()
            gt_vel = targets["agent_velocities"].float().cpu().numpy()
        totals, errors = self.totals, self.errors
        for b in range(len(gt_states)):
            p_rows, g_rows = match_agents(pred_states[b], pred_prob[b], gt_states[b], gt_valid[b], self.radius_m,
                                          self.threshold)
            near = gt_valid[b] & (np.linalg.norm(gt_states[b, :, :2], axis=-1) <= self.near_m)
            totals["gt"] += int(gt_valid[b].sum())
            totals["predicted"] += int((pred_prob[b] >= self.threshold).sum())
            totals["matched"] += len(g_rows)
            totals["near"] += int(near.sum())
            totals["near_matched"] += int(near[g_rows].sum())
            p, g = pred_states[b, p_rows], gt_states[b, g_rows]
            errors["centre"] += float(np.linalg.norm(p[:, :2] - g[:, :2], axis=-1).sum())
            errors["heading"] += float(np.abs(normalize_angle(p[:, 2] - g[:, 2])).sum())
            if self.with_velocity:
                v_pred, v_gt = pred_vel[b, p_rows], gt_vel[b, g_rows]
                errors["velocity"] += float(np.linalg.norm(v_pred - v_gt, axis=-1).sum())
                errors["velocity_zero"] += float(np.linalg.norm(v_gt, axis=-1).sum())
        self.samples += len(gt_states)

    def result(self) -> Dict[str, Optional[float]]:
        totals, errors, matched = self.totals, self.errors, self.totals["matched"]
        report = {"samples": self.samples, "gt_agents": totals["gt"], "predicted_agents": totals["predicted"],
                  "matched": matched, "recall": _ratio(matched, totals["gt"]),
                  "precision": _ratio(matched, totals["predicted"]),
                  f"recall_within_{self.near_m:g}m": _ratio(totals["near_matched"], totals["near"]),
                  "centre_error_m": _ratio(errors["centre"], matched),
                  "heading_error_rad": _ratio(errors["heading"], matched)}
        if self.with_velocity:
            report.update(velocity_error_mps=_ratio(errors["velocity"], matched),
                          velocity_error_if_zero_mps=_ratio(errors["velocity_zero"], matched))
        return report


class BEVSegmentation:
    """Accumulates the confusion matrix of the BEV semantic head: ``pred["bev_semantic_map"]`` (B, C, H, W) logits
    against ``targets["bev_semantic_map"]`` (B, H, W) class ids; IoU per class over all pixels of all samples."""

    def __init__(self, class_names: Sequence[str] = BEV_CLASS_NAMES,
                 drivable_classes: Sequence[int] = (ROAD, CENTERLINE)) -> None:
        self.class_names, self.drivable = tuple(class_names), list(drivable_classes)
        classes = len(self.class_names)
        self.confusion = torch.zeros(classes, classes, dtype=torch.int64)  # rows = target, columns = prediction
        self.samples = 0

    def update(self, pred: Predictions, targets: Mapping[str, torch.Tensor]) -> None:
        logits, target = pred["bev_semantic_map"], targets["bev_semantic_map"].long()
        classes = len(self.class_names)
        if logits.shape[1] != classes or logits.shape[-2:] != target.shape[-2:]:
            raise ValueError(f"bev_segmentation: prediction {tuple(logits.shape)} (B, C, H, W) does not fit the "
                             f"target {tuple(target.shape)} with {classes} classes")
        chosen = logits.argmax(dim=1)
        self.confusion += torch.bincount((target * classes + chosen).flatten().cpu(),
                                         minlength=classes * classes).reshape(classes, classes)
        self.samples += len(target)

    def result(self) -> Dict[str, Any]:
        confusion = self.confusion.double()
        hits, actual, predicted = confusion.diagonal(), confusion.sum(dim=1), confusion.sum(dim=0)
        iou = {name: _ratio(float(hits[c]), float(actual[c] + predicted[c] - hits[c]))
               for c, name in enumerate(self.class_names)}
        present = [value for name, value in list(iou.items())[1:] if value is not None]  # without background
        in_drivable = torch.zeros(len(self.class_names), dtype=torch.bool)
        in_drivable[self.drivable] = True
        both = float(confusion[in_drivable][:, in_drivable].sum())
        either = float(actual[in_drivable].sum() + predicted[in_drivable].sum()) - both
        return {"samples": self.samples, "pixel_accuracy": _ratio(float(hits.sum()), float(confusion.sum())),
                "mean_iou": round(sum(present) / len(present), 4) if present else None,
                "drivable_iou": _ratio(both, either), "iou": iou}


def run_diagnostics(model: torch.nn.Module, batches: Iterable[Batch], metrics: Mapping[str, Any], seed: int = 0,
                    max_samples: Optional[int] = None) -> Dict[str, Any]:
    """One seeded eval-mode pass of ``model`` over ``batches`` feeding every accumulator of ``metrics``
    (name -> object with ``update(pred, targets)`` and ``result()``) -> ``{name: result}``. Stops after the batch
    that reaches ``max_samples``; raises ValueError when ``batches`` is empty."""
    count = 0
    with torch.no_grad(), _seeded_eval(model, seed):
        for features, targets in batches:
            pred = model(features)
            for metric in metrics.values():
                metric.update(pred, targets)
            count += len(next(iter(targets.values())))
            if max_samples is not None and count >= max_samples:
                break
    if count == 0:
        raise ValueError(f"{', '.join(metrics)}: no batches (empty dataset?)")
    return {name: metric.result() for name, metric in metrics.items()}


def trajectory_fit(model: torch.nn.Module, batches: Iterable[Batch], seed: int = 0,
                   max_samples: Optional[int] = None) -> Dict[str, float]:
    """Mean trajectory errors of ``model`` (a :class:`pie_agent.model.pie.PIEModel`) over ``batches``; the
    diffusion noise is seeded, so a rerun gives the same numbers. Returns floats and ``samples``."""
    return run_diagnostics(model, batches, {"trajectory_fit": TrajectoryFit()}, seed, max_samples)["trajectory_fit"]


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
    metric = AgentDetection(radius_m, threshold, near_m)
    return run_diagnostics(model, batches, {"agent_detection": metric}, seed, max_samples)["agent_detection"]


def bev_segmentation(model: torch.nn.Module, batches: Iterable[Batch], seed: int = 0,
                     max_samples: Optional[int] = None) -> Dict[str, Any]:
    """BEV semantic head of ``model`` over ``batches``: ``pixel_accuracy``, ``iou`` per class of
    :data:`pie_agent.bev_semantic.BEV_CLASS_NAMES` (None for a class absent from both), ``mean_iou`` over the
    non-background classes present and ``drivable_iou`` (road and centre line as one class)."""
    return run_diagnostics(model, batches, {"bev_segmentation": BEVSegmentation()}, seed,
                           max_samples)["bev_segmentation"]


def diagnose(model: torch.nn.Module, batches: Iterable[Batch], seed: int = 0) -> Dict[str, Any]:
    """All three in one pass: the trajectory-fit entries at the top level (as :func:`trajectory_fit` returns them)
    plus ``agent_detection`` and ``bev_segmentation`` sub-dicts, and ``dense_agent_detection`` (the same measure of
    the dense vehicle head's boxes) for a model with ``dense_agent_head``."""
    metrics = {"fit": TrajectoryFit(), "agent_detection": AgentDetection(), "bev_segmentation": BEVSegmentation()}
    config = getattr(model, "config", None)
    if getattr(config, "dense_agent_head", False):
        metrics["dense_agent_detection"] = AgentDetection(prefix="dense_")
    report = run_diagnostics(model, batches, metrics, seed)
    return {**report.pop("fit"), **report}


__all__ = ["trajectory_fit", "match_agents", "agent_detection", "bev_segmentation", "diagnose", "run_diagnostics",
           "TrajectoryFit", "AgentDetection", "BEVSegmentation"]
