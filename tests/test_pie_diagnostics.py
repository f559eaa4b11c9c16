"""trajectory_fit: the split of the chosen trajectory's L1 into oracle / nearest-anchor / hit rate is consistent."""
import pytest
import torch

from pie_agent.config import PIEConfig
from pie_agent.diagnostics import trajectory_fit
from pie_agent.model.pie import PIEModel


def _batches(config: PIEConfig, n: int, batch: int = 3):
    generator = torch.Generator().manual_seed(1)
    for _ in range(n):
        features = {"camera_feature": torch.rand(batch, 3, config.camera_height, config.camera_width, generator=generator),
                    "lidar_feature": torch.rand(batch, 1, config.lidar_resolution, config.lidar_resolution,
                                                generator=generator),
                    "status_feature": torch.cat([torch.eye(4)[torch.tensor([0, 1, 2][:batch])],
                                                 torch.rand(batch, 4, generator=generator) * 5], dim=1)}
        steps = torch.arange(1, config.num_poses + 1, dtype=torch.float32)
        trajectory = torch.stack([steps[None].expand(batch, -1) * 2.0, torch.zeros(batch, config.num_poses),
                                  torch.zeros(batch, config.num_poses)], dim=-1)
        yield features, {"trajectory": trajectory}


@pytest.mark.parametrize("diffusion", [True, False])
def test_trajectory_fit_is_consistent_and_reproducible(diffusion):
    config = PIEConfig.tiny(diffusion_head=diffusion)
    torch.manual_seed(0)
    model = PIEModel(config).train()
    first = trajectory_fit(model, _batches(config, 2))
    assert model.training  # restored
    assert first == trajectory_fit(model, _batches(config, 2))  # seeded diffusion noise
    assert first["samples"] == 6 and first["l1_chosen"] > 0 and first["final_point_error_m"] > 0
    if diffusion:
        assert first["l1_oracle"] <= first["l1_chosen"] + 1e-6
        assert first["l1_oracle"] <= first["l1_at_nearest_anchor"] + 1e-6
        assert 0.0 <= first["mode_hit_rate"] <= 1.0
    else:
        assert "l1_oracle" not in first and "mode_hit_rate" not in first
    assert trajectory_fit(model, _batches(config, 5), max_samples=4)["samples"] == 6  # stops after the batch reaching 4


def test_trajectory_fit_refuses_empty_input():
    with pytest.raises(ValueError, match="no batches"):
        trajectory_fit(PIEModel(PIEConfig.tiny()), [])


# ---- agent_detection: the perception the planner conditions on ----

import math  # noqa: E402

import numpy as np  # noqa: E402

from pie_agent.diagnostics import agent_detection, match_agents  # noqa: E402


def test_match_agents_gates_by_radius_and_confidence():
    pred_xy = np.array([[10.0, 0.0], [10.5, 0.2], [30.0, 5.0], [-5.0, 1.0]])
    prob = np.array([0.9, 0.8, 0.95, 0.1])  # the last one sits on a target but is not confident
    gt_xy = np.array([[10.4, 0.0], [-5.0, 1.0], [0.0, 0.0]])
    valid = np.array([True, True, False])  # the padded row at the origin is no target
    p, g = match_agents(pred_xy, prob, gt_xy, valid, radius_m=2.0, threshold=0.5)
    # One target, two nearby confident boxes: the closer one (row 1, 0.22 m) takes it; row 2 is 20 m away.
    assert p.tolist() == [1] and g.tolist() == [0]
    assert match_agents(pred_xy, prob, gt_xy, valid, threshold=0.05)[1].tolist() == [0, 1]
    empty = match_agents(pred_xy, np.zeros(4), gt_xy, valid)
    assert len(empty[0]) == len(empty[1]) == 0


class _FixedPredictions(torch.nn.Module):
    """Returns the same agent predictions whatever the features: the metric is checked, not a network."""

    def __init__(self, states, logits, velocities):
        super().__init__()
        self.out = {"agent_states": states, "agent_labels": logits, "agent_velocities": velocities}

    def forward(self, features):
        return self.out


def test_agent_detection_counts_and_errors_by_hand():
    # Sample 0: targets at (5, 0) heading 3.1 and (20, 0); predictions (5.6, 0.8) heading -3.1 -> match at 1.0 m with a
    # wrapped heading error of 2 pi - 6.2; a confident false positive at (-25, 0); a miss at (20, 0).
    states = torch.zeros(1, 3, 5)
    states[0, 0, :3] = torch.tensor([5.6, 0.8, -3.1])
    states[0, 1, :2] = torch.tensor([-25.0, 0.0])
    logits = torch.tensor([[3.0, 3.0, -3.0]])
    velocities = torch.tensor([[[4.0, 0.0], [0.0, 0.0], [0.0, 0.0]]])
    gt_states = torch.zeros(1, 4, 5)
    gt_states[0, 0, :3] = torch.tensor([5.0, 0.0, 3.1])
    gt_states[0, 1, :2] = torch.tensor([20.0, 0.0])
    targets = {"agent_states": gt_states, "agent_labels": torch.tensor([[True, True, False, False]]),
               "agent_velocities": torch.tensor([[[7.0, 4.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]]])}
    model = _FixedPredictions(states, logits, velocities).train()
    report = agent_detection(model, [({}, targets)], radius_m=2.0, near_m=16.0)
    assert model.training
    assert (report["gt_agents"], report["predicted_agents"], report["matched"]) == (2, 2, 1)
    assert report["recall"] == 0.5 and report["precision"] == 0.5 and report["recall_within_16m"] == 1.0
    assert report["centre_error_m"] == pytest.approx(1.0, abs=1e-4)
    assert report["heading_error_rad"] == pytest.approx(2 * math.pi - 6.2, abs=1e-4)
    assert report["velocity_error_mps"] == pytest.approx(5.0, abs=1e-4)  # |(4, 0) - (7, 4)|
    assert report["velocity_error_if_zero_mps"] == pytest.approx(math.hypot(7, 4), abs=1e-4)


def test_agent_detection_without_matches_reports_none_and_refuses_empty_input():
    model = _FixedPredictions(torch.zeros(1, 2, 5), torch.full((1, 2), -5.0), torch.zeros(1, 2, 2))
    targets = {"agent_states": torch.zeros(1, 2, 5), "agent_labels": torch.zeros(1, 2, dtype=torch.bool),
               "agent_velocities": torch.zeros(1, 2, 2)}
    report = agent_detection(model, [({}, targets)])
    assert report["recall"] is None and report["precision"] is None and report["centre_error_m"] is None
    with pytest.raises(ValueError, match="no batches"):
        agent_detection(model, [])


def _no_agents(config, n):
    """Agent targets of ``n`` samples with no object in any box slot."""
    return {"agent_states": torch.zeros(n, config.num_bounding_boxes, 5),
            "agent_labels": torch.zeros(n, config.num_bounding_boxes, dtype=torch.bool),
            "agent_velocities": torch.zeros(n, config.num_bounding_boxes, 2)}


def test_agent_detection_runs_on_a_pie_model():
    config = PIEConfig.tiny()
    torch.manual_seed(0)
    model = PIEModel(config)
    batches = []
    for features, targets in _batches(config, 1):
        targets.update(_no_agents(config, 3))
        targets["agent_states"][:, 0, :2] = torch.tensor([8.0, 1.0])
        targets["agent_labels"][:, 0] = True
        batches.append((features, targets))
    report = agent_detection(model, batches)
    assert report["samples"] == 3 and report["gt_agents"] == 3
    assert 0 <= report["matched"] <= 3 and "velocity_error_mps" in report
    assert report == agent_detection(model, batches)  # seeded diffusion noise, same numbers


# ---- bev_segmentation: does the trunk see the road? ----

from pie_agent.bev_semantic import BEV_CLASS_NAMES, CENTERLINE, ROAD, VEHICLE  # noqa: E402
from pie_agent.diagnostics import bev_segmentation, diagnose  # noqa: E402


class _FixedBEV(torch.nn.Module):
    def __init__(self, chosen: torch.Tensor):
        super().__init__()
        self.logits = torch.nn.functional.one_hot(chosen, len(BEV_CLASS_NAMES)).permute(0, 3, 1, 2).float()

    def forward(self, features):
        return {"bev_semantic_map": self.logits}


def test_bev_segmentation_iou_by_hand():
    # One 2x4 frame. Target: road road centre background / vehicle background background background.
    # Prediction: road centre centre background / background background background vehicle.
    target = torch.tensor([[[ROAD, ROAD, CENTERLINE, 0], [VEHICLE, 0, 0, 0]]])
    chosen = torch.tensor([[[ROAD, CENTERLINE, CENTERLINE, 0], [0, 0, 0, VEHICLE]]])
    report = bev_segmentation(_FixedBEV(chosen), [({}, {"bev_semantic_map": target})])
    iou = report["iou"]
    assert iou["road"] == 0.5  # 1 shared / (2 target + 1 predicted - 1)
    assert iou["centerline"] == 0.5  # 1 / (1 + 2 - 1)
    assert iou["vehicle"] == 0.0  # 0 / (1 + 1 - 0)
    assert iou["background"] == 0.6  # 3 / (5 + 4 - 3)
    assert iou["walkway"] is None and iou["pedestrian"] is None  # absent from both: no number
    assert report["drivable_iou"] == 1.0  # road and centre line together: the same three pixels
    assert report["pixel_accuracy"] == pytest.approx(5 / 8, abs=1e-4)
    assert report["mean_iou"] == pytest.approx((0.5 + 0.5 + 0.0) / 3, abs=1e-4)
    with pytest.raises(ValueError, match="does not fit"):
        bev_segmentation(_FixedBEV(chosen), [({}, {"bev_semantic_map": target[:, :, :3]})])


def test_diagnose_is_the_three_diagnostics_in_one_pass():
    config = PIEConfig.tiny()
    torch.manual_seed(0)
    model = PIEModel(config)
    batches = []
    for features, targets in _batches(config, 2):
        targets.update(**_no_agents(config, 3),
                       bev_semantic_map=torch.randint(0, config.num_bev_classes, (3, *config.bev_semantic_frame)))
        targets["agent_states"][:, 0, :2] = torch.tensor([6.0, -1.0])
        targets["agent_labels"][:, 0] = True
        batches.append((features, targets))
    report = diagnose(model, batches)
    fit = {k: v for k, v in report.items() if k not in ("agent_detection", "bev_segmentation")}
    assert fit == trajectory_fit(model, batches)
    assert report["agent_detection"] == agent_detection(model, batches)
    assert report["bev_segmentation"] == bev_segmentation(model, batches)
    assert report["bev_segmentation"]["samples"] == 6
