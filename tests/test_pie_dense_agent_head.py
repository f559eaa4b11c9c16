"""The dense (CenterPoint-style) vehicle head: target encoding, decoding, loss, and where its boxes are read."""
from __future__ import annotations

import math

import pytest
import torch

from _pie_model_helpers import synthetic_batch
from pie_agent import PIEConfig
from pie_agent.agent_clearance import FREE, agent_clearance
from pie_agent.diagnostics import AgentDetection
from pie_agent.loss import pie_loss
from pie_agent.model.dense_agent_head import (REGRESSION_CHANNELS, centre_focal_loss, decode, dense_agent_loss,
                                              dense_targets)
from pie_agent.model.pie import PIEModel

RADIUS, GRID = 32.0, 16  # 4 m cells


def _agents():
    states = torch.tensor([[[10.3, -5.1, 0.4, 4.6, 1.9], [-20.7, 12.2, -2.9, 5.2, 2.1], [0.0, 0.0, 0.0, 0.0, 0.0]]])
    valid = torch.tensor([[True, True, False]])
    velocities = torch.tensor([[[6.0, -0.5], [-3.2, 1.1], [0.0, 0.0]]])
    return states, valid, velocities


def _perfect_prediction(states, valid, velocities):
    """Heatmap logits and regression maps that say exactly what the targets say."""
    target = dense_targets(states, valid, velocities, GRID, RADIUS)
    heat = torch.logit(target["heatmap"].clamp(1e-4, 1 - 1e-4))[:, None]
    regression = torch.zeros(1, REGRESSION_CHANNELS, GRID * GRID)
    for n in torch.nonzero(target["inside"][0]).flatten().tolist():
        regression[0, :, target["centre_cell"][0, n]] = target["regression"][0, n]
    return heat, regression.reshape(1, REGRESSION_CHANNELS, GRID, GRID), target


def test_targets_then_decode_recover_the_boxes_and_velocities():
    states, valid, velocities = _agents()
    heat, regression, target = _perfect_prediction(states, valid, velocities)
    assert target["inside"].tolist() == [[True, True, False]]
    assert torch.isclose(target["heatmap"].amax(), torch.tensor(1.0))
    out = decode(heat, regression, RADIUS, max_agents=5)
    confident = out["dense_agent_labels"][0].sigmoid() >= 0.5
    assert int(confident.sum()) == 2  # two centres; the Gaussians' shoulders are no local maxima
    decoded = out["dense_agent_states"][0, confident]
    order = decoded[:, 0].argsort(descending=True)  # the agent at x = 10.3 first
    assert torch.allclose(decoded[order][:, [0, 1, 3, 4]], states[0, :2][:, [0, 1, 3, 4]], atol=1e-4)
    heading_error = torch.remainder(decoded[order][:, 2] - states[0, :2, 2] + math.pi, 2 * math.pi) - math.pi
    assert heading_error.abs().max() < 1e-4
    assert torch.allclose(out["dense_agent_velocities"][0, confident][order], velocities[0, :2], atol=1e-4)


def test_focal_loss_prefers_the_right_heatmap():
    states, valid, velocities = _agents()
    heat, _, target = _perfect_prediction(states, valid, velocities)
    shifted = torch.roll(heat, shifts=3, dims=-1)
    right = centre_focal_loss(heat[:, 0], target["heatmap"])
    wrong = centre_focal_loss(shifted[:, 0], target["heatmap"])
    assert right < 0.05 * wrong


def test_loss_is_zero_for_a_perfect_regression_and_grows_with_an_error():
    states, valid, velocities = _agents()
    heat, regression, _ = _perfect_prediction(states, valid, velocities)
    targets = {"agent_states": states, "agent_labels": valid, "agent_velocities": velocities}
    perfect = dense_agent_loss({"dense_heatmap": heat, "dense_regression": regression}, targets, RADIUS)
    off = regression.clone()
    off[:, 6] += 1.0  # 5 m/s of vx everywhere
    worse = dense_agent_loss({"dense_heatmap": heat, "dense_regression": off}, targets, RADIUS)
    assert float(perfect) < 0.05 and float(worse) == pytest.approx(float(perfect) + 1.0, abs=1e-4)  # 1 unit per agent


def test_model_with_the_dense_head_trains_it():
    torch.manual_seed(0)
    config = PIEConfig.tiny(dense_agent_head=True, bev_radius=RADIUS)
    model = PIEModel(config)
    b, n = 2, config.num_bounding_boxes
    features, targets = synthetic_batch(config, b)
    pred = model(features)
    assert pred["dense_agent_states"].shape == (b, n, 5) and pred["dense_agent_labels"].shape == (b, n)
    parts = pie_loss(targets, pred, config, features)
    assert parts["dense_agent_loss"] > 0
    parts["loss"].backward()
    assert model.dense_agent_head.heatmap.weight.grad.abs().sum() > 0
    assert "dense_agent_head.heatmap.weight" not in PIEModel(PIEConfig.tiny()).state_dict()


def test_wider_deeper_trunk_trains_and_the_default_keeps_the_first_versions_keys():
    torch.manual_seed(0)
    config = PIEConfig.tiny(dense_agent_head=True, bev_radius=RADIUS, dense_head_channels=24, dense_head_convs=2)
    model = PIEModel(config)
    convs = [m for m in model.dense_agent_head.shared if isinstance(m, torch.nn.Conv2d)]
    assert [(c.in_channels, c.out_channels) for c in convs] == [(config.bev_features_channels, 24), (24, 24)]
    features, targets = synthetic_batch(config, 2)
    pie_loss(targets, model(features), config, features)["loss"].backward()
    assert convs[0].weight.grad.abs().sum() > 0
    first = {k for k in PIEModel(PIEConfig.tiny(dense_agent_head=True)).state_dict() if "dense_agent_head" in k}
    assert first == {"dense_agent_head.shared.0.weight", "dense_agent_head.shared.0.bias",
                     "dense_agent_head.heatmap.weight", "dense_agent_head.heatmap.bias",
                     "dense_agent_head.regression.weight", "dense_agent_head.regression.bias"}
    for field, value in (("dense_head_convs", 0), ("dense_head_channels", -1)):
        with pytest.raises(ValueError, match=field):
            PIEConfig.tiny(**{field: value})


def test_agent_clearance_reads_the_dense_boxes_when_present():
    poses = torch.zeros(1, 1, 2, 3)
    poses[0, 0, :, 0] = torch.tensor([5.0, 10.0])
    far = {"agent_states": torch.tensor([[[60.0, 60.0, 0.0, 4.0, 2.0]]]), "agent_labels": torch.tensor([[5.0]])}
    near = {"dense_agent_states": torch.tensor([[[10.0, 0.0, 0.0, 4.0, 2.0]]]),
            "dense_agent_labels": torch.tensor([[5.0]]), "dense_agent_velocities": torch.zeros(1, 1, 2)}
    queries_only = agent_clearance(poses, far, 0.5)
    with_dense = agent_clearance(poses, {**far, **near}, 0.5)
    assert queries_only.min() > 50.0 and with_dense[0, 0, 1] < 0.0 < FREE  # the dense box sits on pose 2


def test_detection_diagnostic_scores_the_dense_boxes():
    states, valid, _ = _agents()
    pred = {"agent_states": torch.zeros(1, 3, 5), "agent_labels": torch.full((1, 3), -5.0),
            "dense_agent_states": states + torch.tensor([0.5, 0.0, 0.0, 0.0, 0.0]),
            "dense_agent_labels": torch.tensor([[5.0, 5.0, -5.0]])}
    targets = {"agent_states": states, "agent_labels": valid}
    queries, dense = AgentDetection(), AgentDetection(prefix="dense_")
    queries.update(pred, targets)
    dense.update(pred, targets)
    assert queries.result()["recall"] == 0.0
    assert dense.result()["recall"] == 1.0 and dense.result()["centre_error_m"] == pytest.approx(0.5)


def test_pictures_draw_the_dense_boxes_in_their_own_colour():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import to_hex

    from pie_agent.plotting import draw_predicted_agents

    states, _, velocities = _agents()
    predictions = {"agent_states": states[0].numpy(), "agent_labels": [5.0, -5.0, -5.0],
                   "dense_agent_states": states[0].numpy(), "dense_agent_labels": [5.0, 5.0, -5.0],
                   "dense_agent_velocities": velocities[0].numpy()}
    fig, ax = plt.subplots()
    draw_predicted_agents(ax, predictions)
    draw_predicted_agents(ax, predictions, prefix="dense_", colour="#17becf", label="dense vehicle head")
    colours = [to_hex(patch.get_edgecolor()) for patch in ax.patches]
    plt.close(fig)
    assert colours.count("#ff7f0e") == 1 and colours.count("#17becf") == 2


@pytest.mark.parametrize("field, value", [("dense_agent_weight", -1.0), ("agent_box_weight", float("nan")),
                                          ("velocity_weight", "1")])
def test_loss_weights_must_be_finite_and_not_negative(field, value):
    with pytest.raises(ValueError, match=f"PIEConfig.{field}="):
        PIEConfig.tiny(**{field: value})


def test_centre_distance_suppression_keeps_neighbours_the_max_pool_merges():
    from pie_agent.model.dense_agent_head import decode

    grid, radius = 8, 8.0  # 2 m cells
    heatmap = torch.full((1, 1, grid, grid), -10.0)
    regression = torch.zeros(1, 8, grid, grid)
    heatmap[0, 0, 4, 4], heatmap[0, 0, 4, 5] = 3.0, 2.0  # two peaks in neighbouring cells (same row)
    regression[0, 1, 4, 4], regression[0, 1, 4, 5] = -0.4, 0.35  # decoded centres 3.5 m apart: two vehicles
    heatmap[0, 0, 1, 1], heatmap[0, 0, 1, 2] = 2.5, 2.4  # and a pair whose centres decode 0.3 m apart: one vehicle
    regression[0, 1, 1, 1], regression[0, 1, 1, 2] = 0.4, -0.45
    confident = lambda out: int((out["dense_agent_labels"][0] > 0).sum())
    assert confident(decode(heatmap, regression, radius, 4)) == 2  # the 3x3 max-pool merges both pairs
    kept = decode(heatmap, regression, radius, 4, suppression_radius_m=2.0)
    assert confident(kept) == 3  # the side-by-side pair survives, the duplicate does not
    ys = sorted(float(v) for v in kept["dense_agent_states"][0, kept["dense_agent_labels"][0] > 0, 1])
    assert ys == pytest.approx([-4.2, 0.2, 3.7], abs=1e-5)  # y = -8 + (col + 0.5 + offset) * 2
    assert kept["dense_agent_velocities"].shape == (1, 4, 2)


def test_the_decode_radius_is_a_config_option_that_changes_no_weights():
    from pie_agent.config import PIEConfig
    from pie_agent.model.pie import PIEModel

    plain = PIEModel(PIEConfig.tiny(dense_agent_head=True))
    wide = PIEModel(PIEConfig.tiny(dense_agent_head=True, dense_decode_radius_m=2.5))
    assert wide.dense_agent_head.suppression_radius_m == 2.5 and plain.dense_agent_head.suppression_radius_m == 0.0
    wide.load_state_dict(plain.state_dict())  # same keys and shapes: a trained checkpoint decodes either way
    for bad in (-1.0, float("inf"), True, "2"):
        with pytest.raises(ValueError, match="dense_decode_radius_m"):
            PIEConfig.tiny(dense_agent_head=True, dense_decode_radius_m=bad)
