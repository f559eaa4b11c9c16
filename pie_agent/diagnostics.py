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
"""
from __future__ import annotations

from typing import Dict, Iterable, Optional, Tuple

import torch

from pie_agent.loss import nearest_anchor

Batch = Tuple[Dict[str, torch.Tensor], Dict[str, torch.Tensor]]


@torch.no_grad()
def trajectory_fit(model: torch.nn.Module, batches: Iterable[Batch], seed: int = 0,
                   max_samples: Optional[int] = None) -> Dict[str, float]:
    """Mean trajectory errors of ``model`` (a :class:`pie_agent.model.pie.PIEModel`) over ``batches``.

    batches yield (features, targets) with ``targets["trajectory"]`` (B, P, 3); L1 is over x, y, heading (metres and
    radians, as the loss). The diffusion noise is seeded, so a rerun gives the same numbers. Returns floats and
    ``samples``; raises ValueError when ``batches`` is empty.
    """
    was_training = model.training
    model.eval()
    torch.manual_seed(seed)
    sums: Dict[str, float] = {}
    count = 0
    try:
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
    finally:
        model.train(was_training)
    if count == 0:
        raise ValueError("trajectory_fit: no batches (empty dataset?)")
    return {"samples": count, **{key: round(value / count, 4) for key, value in sums.items()}}


__all__ = ["trajectory_fit"]
