"""PIE training loss (paper Sec. III-D): L = L_DD + lambda_v * L_Vel + lambda_a * L_Act (+ the MoE balancing term).

L_DD is DiffusionDrive's loss: per diffusion-decoder layer, sigmoid focal classification of the anchor nearest
the ground truth plus L1 on that mode, and Transfuser's auxiliary terms (Hungarian-matched agent class BCE and
box L1, BEV semantic cross-entropy). L_Vel is an L1 on the velocities of the matched ground-truth agents;
L_Act a cross-entropy of the A-Head against the command (left/straight/right), unknown commands masked.
Every weight lives in :class:`pie_agent.config.PIEConfig`. :func:`pie_loss` returns the weighted parts and
their sum under ``"loss"``.
"""
from __future__ import annotations

from typing import Dict, List, Optional, Tuple

import numpy as np
import torch
import torch.nn.functional as F
from scipy.optimize import linear_sum_assignment

from pie_agent.config import PIEConfig
from pie_agent.model.anchors import command_to_action
from pie_agent.model.dense_agent_head import dense_agent_loss

Tensor = torch.Tensor


def sigmoid_focal_loss(logits: Tensor, targets: Tensor, alpha: float = 0.25, gamma: float = 2.0) -> Tensor:
    """Focal loss (Lin et al. 2017) on independent sigmoids, mean over all entries. logits, targets (B, K)."""
    logits, targets = logits.float(), targets.float()  # bf16 logits under mixed precision: loss in float32
    prob = logits.sigmoid()
    p_t = prob * targets + (1 - prob) * (1 - targets)
    alpha_t = alpha * targets + (1 - alpha) * (1 - targets)
    bce = F.binary_cross_entropy_with_logits(logits, targets, reduction="none")
    return (alpha_t * (1 - p_t).pow(gamma) * bce).mean()


def nearest_anchor(anchors: Tensor, trajectory: Tensor) -> Tensor:
    """Index of the anchor closest to the GT: argmin_k mean_p ||xy_gt - anchor_k||. (B, K, P, 2), (B, P, >=2) -> (B,)."""
    distance = (anchors - trajectory[:, None, :, :2]).norm(dim=-1).mean(dim=-1)
    return distance.argmin(dim=-1)


def diffusion_layer_loss(poses: Tensor, scores: Tensor, anchors: Tensor, trajectory: Tensor,
                         config: PIEConfig) -> Tensor:
    """One layer of L_DD: cls_w * focal(scores, one-hot nearest anchor) + reg_w * L1(poses[nearest], GT)."""
    positive = nearest_anchor(anchors, trajectory)
    onehot = F.one_hot(positive, scores.shape[-1]).to(scores.dtype)
    focal = sigmoid_focal_loss(scores, onehot, config.focal_alpha, config.focal_gamma)
    chosen = poses[torch.arange(poses.shape[0], device=poses.device), positive]
    return config.trajectory_cls_weight * focal + config.trajectory_reg_weight * F.l1_loss(chosen, trajectory)


def hungarian_match(pred_states: Tensor, pred_logits: Tensor, gt_states: Tensor, gt_valid: Tensor,
                    class_weight: float, box_weight: float) -> List[Tuple[np.ndarray, np.ndarray]]:
    """Transfuser's assignment per sample on cost = class_w * BCE(logit, valid) + box_w * valid * |dxy|_1.

    pred_states (B, Np, 5), pred_logits (B, Np), gt_states (B, Ng, 5), gt_valid (B, Ng) bool ->
    per sample (pred_indices, gt_indices) of length min(Np, Ng).
    """
    with torch.no_grad():
        logits = pred_logits.float()[:, :, None]  # (B, Np, 1)
        valid = gt_valid.float()[:, None, :]  # (B, 1, Ng)
        bce = F.binary_cross_entropy_with_logits(logits.expand(-1, -1, valid.shape[-1]),
                                                 valid.expand(-1, logits.shape[1], -1), reduction="none")
        l1 = (pred_states[:, :, None, :2].float() - gt_states[:, None, :, :2].float()).abs().sum(-1) * valid
        cost = (class_weight * bce + box_weight * l1).cpu().numpy()
    return [linear_sum_assignment(c) for c in cost]


def agent_losses(predictions: Dict[str, Tensor], targets: Dict[str, Tensor],
                 config: PIEConfig) -> Dict[str, Tensor]:
    """Unweighted ``agent_class`` (BCE over all predictions), ``agent_box`` (L1 summed over the 5 box values
    of matched valid GT / number of valid GT) and, when predicted, ``velocity`` (same for (vx, vy))."""
    pred_states, pred_logits = predictions["agent_states"], predictions["agent_labels"]
    gt_states = targets["agent_states"].to(pred_states.dtype)
    gt_valid = targets["agent_labels"].bool()
    if gt_states.shape[:2] != gt_valid.shape or gt_states.shape[0] != pred_states.shape[0]:
        raise ValueError(f"pie_loss: agent_states {tuple(gt_states.shape)} / agent_labels {tuple(gt_valid.shape)} "
                         f"do not match the prediction batch {tuple(pred_states.shape)}")
    matches = hungarian_match(pred_states, pred_logits, gt_states, gt_valid,
                              config.agent_class_weight, config.agent_box_weight)
    device = pred_states.device
    batch_idx = torch.cat([torch.full((len(p),), b, dtype=torch.long) for b, (p, _) in enumerate(matches)]).to(device)
    pred_idx = torch.cat([torch.as_tensor(p, dtype=torch.long) for p, _ in matches]).to(device)
    gt_idx = torch.cat([torch.as_tensor(g, dtype=torch.long) for _, g in matches]).to(device)
    matched_valid = gt_valid[batch_idx, gt_idx].to(pred_states.dtype)
    num_valid = gt_valid.sum().clamp(min=1).to(pred_states.dtype)

    class_targets = torch.zeros_like(pred_logits)
    class_targets[batch_idx, pred_idx] = matched_valid
    out = {"agent_class": F.binary_cross_entropy_with_logits(pred_logits, class_targets)}
    box_l1 = (pred_states[batch_idx, pred_idx] - gt_states[batch_idx, gt_idx]).abs().sum(-1)
    out["agent_box"] = (box_l1 * matched_valid).sum() / num_valid
    if "agent_velocities" in predictions:
        if "agent_velocities" not in targets:
            raise KeyError("pie_loss: the model predicts agent_velocities but targets lack 'agent_velocities'")
        gt_vel = targets["agent_velocities"].to(pred_states.dtype)[batch_idx, gt_idx]
        vel_l1 = (predictions["agent_velocities"][batch_idx, pred_idx] - gt_vel).abs().sum(-1)
        out["velocity"] = (vel_l1 * matched_valid).sum() / num_valid
    return out


def action_loss(logits: Tensor, labels: Tensor) -> Tensor:
    """CE(A-Head logits (B, 3), labels (B,) in {0, 1, 2}); label -1 (unknown command) is masked out."""
    known = labels >= 0
    if not bool(known.any()):
        return logits.sum() * 0.0  # keeps the graph (and DDP) happy when a batch has only unknown commands
    return F.cross_entropy(logits[known], labels[known].long())


def pie_loss(targets: Dict[str, Tensor], predictions: Dict[str, Tensor], config: PIEConfig,
             features: Optional[Dict[str, Tensor]] = None) -> Dict[str, Tensor]:
    """All weighted loss terms of PIE and their sum ``"loss"``.

    targets: ``trajectory (B, P, 3)``, ``agent_states (B, N, 5)``, ``agent_labels (B, N)``, ``agent_velocities
    (B, N, 2)`` (with the velocity head), ``bev_semantic_map (B, H, W)`` class ids, ``action_label (B,)``
    (-1 unknown; derived from ``features["status_feature"]`` when absent).
    """
    for key in ("trajectory", "agent_states", "agent_labels", "bev_semantic_map"):
        if key not in targets:
            raise KeyError(f"pie_loss: targets lack {key!r} (have {sorted(targets)})")
    trajectory = targets["trajectory"].to(predictions["trajectory"].dtype)
    if trajectory.shape != predictions["trajectory"].shape:
        raise ValueError(f"pie_loss: target trajectory {tuple(trajectory.shape)} vs predicted "
                         f"{tuple(predictions['trajectory'].shape)}")
    parts: Dict[str, Tensor] = {}
    layer_keys = sorted(k for k in predictions if k.startswith("diffusion_poses_"))
    if layer_keys:
        total = trajectory.new_zeros(())
        for key in layer_keys:
            index = key.rsplit("_", 1)[1]
            layer = config.trajectory_weight * diffusion_layer_loss(
                predictions[key], predictions[f"diffusion_scores_{index}"], predictions["anchors"], trajectory, config)
            parts[f"trajectory_loss_{index}"] = layer
            total = total + layer
        parts["trajectory_loss"] = total
    else:  # MLP head, or a diffusion model evaluated in eval mode (validation): L1 on the chosen trajectory
        parts["trajectory_loss"] = config.trajectory_weight * F.l1_loss(predictions["trajectory"], trajectory)

    agents = agent_losses(predictions, targets, config)
    parts["agent_class_loss"] = config.agent_class_weight * agents["agent_class"]
    parts["agent_box_loss"] = config.agent_box_weight * agents["agent_box"]
    if "velocity" in agents:
        parts["velocity_loss"] = config.velocity_weight * agents["velocity"]
    if "dense_heatmap" in predictions:  # PIEConfig.dense_agent_head (not in the paper)
        parts["dense_agent_loss"] = config.dense_agent_weight * dense_agent_loss(predictions, targets,
                                                                                 config.bev_radius)

    bev_logits, bev_target = predictions["bev_semantic_map"], targets["bev_semantic_map"]
    if bev_target.shape != (bev_logits.shape[0],) + tuple(bev_logits.shape[2:]):
        raise ValueError(f"pie_loss: bev_semantic_map target {tuple(bev_target.shape)} does not match the "
                         f"prediction frame {tuple(bev_logits.shape)} (config.bev_semantic_height/width)")
    if config.bev_class_weights is None:
        bev = F.cross_entropy(bev_logits, bev_target.long())
    else:  # float32 on both sides, whatever precision the logits come in
        weights = torch.as_tensor(config.bev_class_weights, dtype=torch.float32, device=bev_logits.device)
        bev = F.cross_entropy(bev_logits.float(), bev_target.long(), weight=weights)
    parts["bev_semantic_loss"] = config.bev_semantic_weight * bev

    if "action_logits" in predictions:
        if "action_label" in targets:
            labels = targets["action_label"].to(predictions["action_logits"].device).long()
        elif features is not None and "status_feature" in features:
            labels = command_to_action(features["status_feature"])
        else:
            raise KeyError("pie_loss: the model predicts action_logits but there is no 'action_label' target "
                           "and no status_feature to derive it from")
        parts["action_loss"] = config.action_weight * action_loss(predictions["action_logits"], labels)
    if "moe_aux_loss" in predictions:
        parts["moe_aux_loss"] = config.moe_aux_weight * predictions["moe_aux_loss"]

    parts["loss"] = torch.stack([v for k, v in parts.items() if not k.startswith("trajectory_loss_")]).sum()
    return parts


__all__ = ["pie_loss", "sigmoid_focal_loss", "nearest_anchor", "hungarian_match", "agent_losses", "action_loss",
           "diffusion_layer_loss"]
