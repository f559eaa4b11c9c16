"""Drivable-area check of the diffusion candidates (not in the paper; PIEConfig.drivable_check)."""
import math

import pytest
import torch

from pie_agent.bev_semantic import ROAD, VEHICLE
from pie_agent.config import PIEConfig
from pie_agent.model.drivable_check import footprint_points, off_drivable_counts, select_on_drivable
from pie_agent.model.pie import PIEModel


def test_footprint_points_are_the_pacifica_box_around_the_rear_axle():
    points = footprint_points(torch.tensor([[0.0, 0.0, 0.0], [10.0, 2.0, math.pi / 2]]))
    assert points.shape == (2, 5, 2)
    centre, corner = points[0, 0], points[0, 1]  # heading 0: centre 1.461 m ahead of the rear axle
    assert centre.tolist() == pytest.approx([1.461, 0.0], abs=1e-4)
    assert corner.tolist() == pytest.approx([1.461 + 5.176 / 2, 2.297 / 2], abs=1e-4)
    # heading +90 deg: "ahead" is +y, "left" is -x
    assert points[1, 0].tolist() == pytest.approx([10.0, 2.0 + 1.461], abs=1e-4)
    assert points[1, 1].tolist() == pytest.approx([10.0 - 2.297 / 2, 2.0 + 1.461 + 5.176 / 2], abs=1e-4)


def _half_road_logits(height=16, width=32, classes=7):
    """Road on the left half of the frame (y > 0: columns >= width / 2), background elsewhere."""
    logits = torch.full((1, classes, height, width), -10.0)
    logits[0, 0] = 10.0
    logits[0, 0, :, width // 2:] = -10.0
    logits[0, ROAD, :, width // 2:] = 10.0
    return logits


def _straight(y: float, x0: float = 2.0, poses: int = 4) -> torch.Tensor:
    return torch.stack([torch.linspace(x0, x0 + 12.0, poses), torch.full((poses,), y), torch.zeros(poses)], dim=-1)


def test_off_drivable_counts_judge_only_points_inside_the_frame():
    radius = 32.0
    candidates = torch.stack([_straight(8.0), _straight(-8.0), _straight(-8.0, x0=-30.0)])[None]  # (1, 3, 4, 3)
    off = off_drivable_counts(candidates, _half_road_logits(), radius)
    # on the road: nothing off; on the right: all 4 poses x 5 footprint points; behind the ego: not judged
    assert off.tolist() == [[0, 20, 0]]
    beyond = _straight(-8.0, x0=40.0)[None, None]  # ahead of the frame
    assert off_drivable_counts(beyond, _half_road_logits(), radius).tolist() == [[0]]
    # a footprint straddling the edge (centre at y = 0.5): only its right-hand corners are off
    assert off_drivable_counts(_straight(0.5)[None, None], _half_road_logits(), radius).tolist() == [[8]]
    vehicle = _half_road_logits()
    vehicle[0, :, :, : 16] = -10.0
    vehicle[0, VEHICLE, :, : 16] = 10.0  # a vehicle painted over the road counts as drivable
    assert off_drivable_counts(candidates, vehicle, radius).tolist() == [[0, 0, 0]]


def test_drivable_margin_measures_to_the_predicted_road_edge():
    from pie_agent.model.drivable_check import drivable_margin

    bev = torch.full((1, 7, 16, 32), -10.0)  # 2 m x 2 m pixels: rows x in [0, 32), columns y in (-32, 32)
    bev[0, ROAD] = 10.0
    bev[0, ROAD, :, 21:] = -10.0  # nothing drivable from y = 10 m on (all classes equal: probability 3/7 < 0.5)
    points = torch.tensor([[[10.0, 0.5], [10.0, 9.0], [10.0, 11.0], [-5.0, 11.0]]])
    margin = drivable_margin(bev, points, bev_radius=32.0, cap=20.0)
    # pixel centre to pixel centre: y = 1 -> 11 is 10 m, y = 9 -> 11 is 2 m, on the edge 0, behind the ego not judged
    assert margin[0].tolist() == pytest.approx([10.0, 2.0, 0.0, 20.0])
    assert drivable_margin(bev, points, 32.0, cap=5.0)[0, 0].item() == 5.0
    bev[0, ROAD] = 10.0  # all road: every point is at the cap
    assert (drivable_margin(bev, points, 32.0, cap=5.0) == 5.0).all()


def test_select_on_drivable_prefers_the_fewest_off_then_the_score():
    scores = torch.tensor([[0.1, 0.9, 0.5, 0.4], [0.1, 0.9, 0.5, 0.4]])
    off = torch.tensor([[0, 3, 0, 1], [2, 2, 2, 2]])
    assert select_on_drivable(scores, off).tolist() == [2, 1]  # all equally off: the head's own pick


def test_pie_model_applies_the_check_at_inference_only():
    with pytest.raises(ValueError, match="drivable_check"):
        PIEConfig.tiny(drivable_check=True, diffusion_head=False)
    with pytest.raises(ValueError, match="drivable_check_threshold"):
        PIEConfig.tiny(drivable_check_threshold=1.0)
    config = PIEConfig.tiny(drivable_check=True)
    torch.manual_seed(0)
    model = PIEModel(config).eval()
    features = {"camera_feature": torch.rand(2, 3, config.camera_height, config.camera_width),
                "lidar_feature": torch.rand(2, 1, config.lidar_resolution, config.lidar_resolution),
                "status_feature": torch.cat([torch.eye(4)[:2], torch.rand(2, 4)], dim=1)}
    unchecked = PIEModel(PIEConfig.tiny()).eval()
    unchecked.load_state_dict(model.state_dict())
    with torch.no_grad():
        torch.manual_seed(1)
        pred = model(features)
        torch.manual_seed(1)
        plain = unchecked(features)
    rows = torch.arange(2)
    assert torch.equal(pred["trajectory_mode_unchecked"], plain["trajectory_mode"])  # same weights, same noise
    assert torch.equal(pred["trajectory"], pred["trajectory_candidates"][rows, pred["trajectory_mode"]])
    off = pred["trajectory_off_drivable"]
    assert torch.equal(off[rows, pred["trajectory_mode"]], off.min(dim=-1).values)
    model.train()
    assert "trajectory_mode_unchecked" not in model(features)  # training keeps the head's own pick
