"""PIE loss terms (focal / nearest anchor / Hungarian agents / masked action) and tiny-model overfitting."""
from __future__ import annotations

import math

import pytest
import torch

from _pie_model_helpers import synthetic_batch
from pie_agent import PIEConfig, PIEModel
from pie_agent.loss import action_loss, agent_losses, nearest_anchor, pie_loss, sigmoid_focal_loss


def test_focal_loss_matches_definition():
    logits, targets = torch.tensor([[2.0, -1.0]]), torch.tensor([[1.0, 0.0]])
    p = 1 / (1 + math.exp(-2.0))
    q = 1 / (1 + math.exp(1.0))
    # FL = -alpha_t (1 - p_t)^gamma log(p_t); positive: p_t = p, alpha 0.25; negative: p_t = 1 - q, alpha 0.75
    expected = (-0.25 * (1 - p) ** 2 * math.log(p) - 0.75 * q ** 2 * math.log(1 - q)) / 2
    assert sigmoid_focal_loss(logits, targets).item() == pytest.approx(expected, rel=1e-5)


def test_nearest_anchor_is_by_mean_distance():
    anchors = torch.zeros(1, 3, 8, 2)
    anchors[0, 1, :, 0] = torch.arange(1, 9).float() * 5
    anchors[0, 2, :, 0] = torch.arange(1, 9).float() * 10
    gt = torch.zeros(1, 8, 3)
    gt[0, :, 0] = torch.arange(1, 9).float() * 6
    assert nearest_anchor(anchors, gt).item() == 1


def test_hungarian_agent_losses_are_permutation_invariant():
    config = PIEConfig.tiny()
    gt_states = torch.tensor([[[5.0, 1.0, 0.1, 4.0, 2.0], [-8.0, 3.0, 0.0, 5.0, 2.0], [0.0] * 5]])
    gt_valid = torch.tensor([[True, True, False]])
    gt_vel = torch.tensor([[[1.0, 0.0], [0.0, -2.0], [0.0, 0.0]]])
    order = [2, 0, 1]  # predictions hold the GT boxes in another order, confidently labelled
    pred = {"agent_states": gt_states[:, order].clone(), "agent_velocities": gt_vel[:, order].clone(),
            "agent_labels": torch.where(gt_valid[:, order], 20.0, -20.0)}
    targets = {"agent_states": gt_states, "agent_labels": gt_valid, "agent_velocities": gt_vel}
    losses = agent_losses(pred, targets, config)
    assert losses["agent_box"].item() == pytest.approx(0.0, abs=1e-6)
    assert losses["velocity"].item() == pytest.approx(0.0, abs=1e-6)
    assert losses["agent_class"].item() < 1e-6
    pred["agent_velocities"] = pred["agent_velocities"] + 1.0  # off by (1, 1) on both valid agents
    assert agent_losses(pred, targets, config)["velocity"].item() == pytest.approx(2.0, rel=1e-5)


def test_action_loss_masks_unknown_commands():
    logits = torch.tensor([[5.0, 0.0, 0.0], [0.0, 0.0, 5.0]], requires_grad=True)
    assert action_loss(logits, torch.tensor([-1, -1])).item() == 0.0
    mixed = action_loss(logits, torch.tensor([-1, 0]))
    assert mixed.item() == pytest.approx(torch.nn.functional.cross_entropy(logits[1:], torch.tensor([0])).item())
    mixed.backward()
    assert logits.grad[0].abs().sum() == 0


def test_total_is_sum_of_parts_and_weights_apply():
    config = PIEConfig.tiny()
    torch.manual_seed(0)
    model = PIEModel(config).train()
    features, targets = synthetic_batch(config, 2)
    prediction = model(features)
    parts = pie_loss(targets, prediction, config, features)
    summed = sum(v for k, v in parts.items() if k not in ("loss",) and not k.startswith("trajectory_loss_"))
    assert parts["loss"].item() == pytest.approx(summed.item(), rel=1e-6)
    assert parts["trajectory_loss"].item() == pytest.approx(
        (parts["trajectory_loss_0"] + parts["trajectory_loss_1"]).item(), rel=1e-6)
    doubled = pie_loss(targets, prediction, PIEConfig.tiny(velocity_weight=2.0), features)
    assert doubled["velocity_loss"].item() == pytest.approx(2 * parts["velocity_loss"].item(), rel=1e-6)
    no_label = {k: v for k, v in targets.items() if k != "action_label"}  # derived from the status command
    assert pie_loss(no_label, prediction, config, features)["action_loss"].item() == pytest.approx(
        parts["action_loss"].item(), rel=1e-6)
    with pytest.raises(ValueError, match="bev_semantic_map"):
        pie_loss(dict(targets, bev_semantic_map=targets["bev_semantic_map"][:, :4]), prediction, config, features)


def test_bev_class_weights_weight_the_cross_entropy(tmp_path):
    config = PIEConfig.tiny()
    torch.manual_seed(0)
    model = PIEModel(config).train()
    features, targets = synthetic_batch(config, 2)
    prediction = model(features)
    plain = pie_loss(targets, prediction, config, features)["bev_semantic_loss"]
    ones = pie_loss(targets, prediction, PIEConfig.tiny(bev_class_weights=[1.0] * 7), features)["bev_semantic_loss"]
    assert ones.item() == pytest.approx(plain.item(), rel=1e-5)
    weights = [1.0, 1.0, 1.0, 2.0, 1.0, 5.0, 5.0]
    weighted = pie_loss(targets, prediction, PIEConfig.tiny(bev_class_weights=weights), features)["bev_semantic_loss"]
    logits, target = prediction["bev_semantic_map"].float(), targets["bev_semantic_map"].long()
    per_pixel = -torch.log_softmax(logits, dim=1).gather(1, target[:, None])[:, 0]  # (B, H, W)
    w = torch.tensor(weights)[target]
    expected = config.bev_semantic_weight * (w * per_pixel).sum() / w.sum()  # torch's weighted mean
    assert weighted.item() == pytest.approx(expected.item(), rel=1e-5)
    assert target.unique().numel() > 1  # the striped target has several classes, so the weights matter
    # a YAML / Hydra list is held as a tuple and written back as a list
    config = PIEConfig.tiny(bev_class_weights=weights)
    assert config.bev_class_weights == tuple(weights) and config.to_dict()["bev_class_weights"] == weights
    config.to_yaml(str(tmp_path / "c.yaml"))
    assert PIEConfig.from_yaml(str(tmp_path / "c.yaml")).bev_class_weights == tuple(weights)
    from omegaconf import OmegaConf  # what a Hydra override (+agent.config.bev_class_weights=[...]) hands the agent
    hydra_list = OmegaConf.create({"w": [1, 1, 1, 2, 1, 5, 5]}).w
    assert PIEConfig.from_dict({"preset": "tiny", "bev_class_weights": hydra_list}).bev_class_weights == tuple(weights)
    for bad in ([1.0] * 6, [1.0] * 6 + [0.0], [1.0] * 6 + [float("nan")], "heavy", 3.0):
        with pytest.raises(ValueError, match="bev_class_weights"):
            PIEConfig.tiny(bev_class_weights=bad)


# The tiny preset shrunk further (32x128 camera, 32x32 LiDAR) so a hundred optimiser steps stay cheap.
MICRO = dict(camera_height=32, camera_width=128, lidar_resolution=32, img_vert_anchors=1, img_horz_anchors=4,
             lidar_vert_anchors=1, lidar_horz_anchors=1, bev_semantic_height=8, bev_semantic_width=16)


def _fit(config: PIEConfig, steps: int, lr: float = 3e-3):
    torch.manual_seed(0)
    model = PIEModel(config).train()
    features, targets = synthetic_batch(config, 2)

    def probe() -> float:  # same noise / gate draws before and after training
        state = torch.get_rng_state()
        torch.manual_seed(123)
        with torch.no_grad():
            value = pie_loss(targets, model(features), config, features)["loss"].item()
        torch.set_rng_state(state)
        return value

    start = probe()
    optimiser = torch.optim.Adam(model.parameters(), lr=lr)
    for _ in range(steps):
        loss = pie_loss(targets, model(features), config, features)["loss"]
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    return start, probe()


def test_tiny_model_overfits_two_samples():
    # Every PIE block (BDM, RED, velocity stage, A-Head, AMI) with the deterministic MLP trajectory head.
    start, end = _fit(PIEConfig.tiny(diffusion_head=False, **MICRO), steps=80)
    assert end < 0.1 * start, f"loss {start:.2f} -> {end:.2f}"


def test_tiny_diffusion_model_learns():
    # The diffusion head's regression has a floor: even at t = 0 the anchors carry noise of ~0.3 m, which a
    # tiny model needs far more steps to learn to cancel, so the bar here is lower than for the MLP head.
    start, end = _fit(PIEConfig.tiny(train_max_timestep=5, diffusion_dropout=0.0, **MICRO), steps=60)
    assert end < 0.4 * start, f"loss {start:.2f} -> {end:.2f}"
