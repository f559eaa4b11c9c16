"""LidarDetector (pie_agent/model/lidar_detector.py) and its probe's input loader (bench/lidar_detector_probe.py)."""
import math

import pytest
import torch

from bench.lidar_detector_probe import lidar_inputs
from pie_agent.diagnostics import AgentDetection
from pie_agent.model.dense_agent_head import dense_agent_loss
from pie_agent.model.lidar_detector import LidarDetector

RADIUS = 16.0  # 64 px of 0.5 m -> a 16 x 16 grid of 2 m cells
PIXELS = 64


def test_output_grid_is_a_quarter_of_the_histogram():
    detector = LidarDetector(2, RADIUS, max_agents=5, width=8, blocks=1)
    out = detector(torch.zeros(3, 2, PIXELS, PIXELS))
    assert out["dense_heatmap"].shape == (3, 1, 16, 16)
    assert out["dense_regression"].shape == (3, 8, 16, 16)
    assert out["dense_agent_states"].shape == (3, 5, 5)
    assert out["dense_agent_labels"].shape == (3, 5)
    assert out["dense_agent_velocities"].shape == (3, 5, 2)


@pytest.mark.parametrize("kwargs", [dict(in_channels=0), dict(width=1), dict(blocks=-1)])
def test_bad_sizes_refused(kwargs):
    args = {"in_channels": 1, "bev_radius": RADIUS, "max_agents": 4, "width": 8, "blocks": 1, **kwargs}
    with pytest.raises(ValueError, match="LidarDetector"):
        LidarDetector(**args)


def _one_car_scenes(n: int, generator: torch.Generator):
    """Histograms with one 4.5 x 2 m box of returns (rows x, columns y, 0.5 m pixels) and its target."""
    histograms = torch.zeros(n, 1, PIXELS, PIXELS)
    states = torch.zeros(n, 2, 5)
    labels = torch.zeros(n, 2, dtype=torch.bool)
    for i in range(n):
        row, col = torch.randint(8, PIXELS - 8, (2,), generator=generator).tolist()
        histograms[i, 0, row - 4:row + 5, col - 2:col + 2] = 1.0
        x = -RADIUS + (row + 0.5) * 0.5  # the box's centre pixel
        y = -RADIUS + col * 0.5
        states[i, 0] = torch.tensor([x, y, 0.0, 4.5, 2.0])
        labels[i, 0] = True
    return histograms, {"agent_states": states, "agent_labels": labels, "agent_velocities": torch.zeros(n, 2, 2)}


def test_detector_learns_to_find_a_box_of_returns():
    torch.manual_seed(0)
    generator = torch.Generator().manual_seed(0)
    detector = LidarDetector(1, RADIUS, max_agents=4, width=16, blocks=1)
    optimiser = torch.optim.AdamW(detector.parameters(), lr=3e-3)
    for _ in range(120):
        histograms, targets = _one_car_scenes(8, generator)
        loss = dense_agent_loss(detector(histograms), targets, RADIUS)
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    assert math.isfinite(float(loss))
    detector.eval()
    histograms, targets = _one_car_scenes(32, generator)  # unseen positions
    metric = AgentDetection(prefix="dense_")
    with torch.no_grad():
        metric.update(detector(histograms), targets)
    result = metric.result()
    assert result["recall"] >= 0.9 and result["precision"] >= 0.9, result
    assert result["centre_error_m"] < 1.0, result


def test_lidar_inputs_stacks_the_requested_histograms_and_names_a_missing_one():
    sample = ({"lidar_feature": torch.full((1, 8, 8), 0.2), "previous_lidar_feature": torch.full((1, 8, 8), 0.4)},
              {"agent_states": torch.zeros(3, 5), "agent_labels": torch.zeros(3), "agent_velocities": torch.zeros(3, 2)})
    inputs, targets = lidar_inputs([sample, sample], ("lidar_feature", "previous_lidar_feature"), "test")
    assert inputs.shape == (2, 2, 8, 8) and inputs.dtype == torch.float16
    assert torch.equal(inputs[:, 1].float(), torch.full((2, 8, 8), 0.4, dtype=torch.float16).float())
    assert targets["agent_states"].shape == (2, 3, 5)
    with pytest.raises(KeyError, match="previous_lidar_feature"):
        lidar_inputs([({"lidar_feature": torch.zeros(1, 8, 8)}, sample[1])], ("lidar_feature", "previous_lidar_feature"),
                     "test")



def test_the_probe_refuses_bad_arguments_and_a_folder_without_a_checkpoint(tmp_path):
    from bench.lidar_detector_probe import main

    with pytest.raises(SystemExit, match="--epochs 0"):
        main(["--work", str(tmp_path), "--epochs", "0"])
    with pytest.raises(SystemExit, match="strictly increasing"):
        main(["--work", str(tmp_path), "--bands", "2.5,0.2"])
    with pytest.raises(SystemExit, match="comma-separated"):
        main(["--work", str(tmp_path), "--bands", "low,high"])
    with pytest.raises(SystemExit, match="no stored PIE config"):
        main(["--work", str(tmp_path), "--checkpoint", str(tmp_path / "none.ckpt")])
