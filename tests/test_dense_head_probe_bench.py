"""bench/dense_head_probe.py: the hook keeps the dense head's input, a head trained on fixed features learns them."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from _pie_model_helpers import synthetic_batch
from pie_agent import PIEConfig
from pie_agent.model.dense_agent_head import DenseAgentHead, dense_targets
from pie_agent.model.pie import PIEModel
from tests._bench_helpers import bench_module

RADIUS, GRID = 8.0, 16  # 1 m cells: a centre cell alone is within the 2 m match


def test_the_hook_keeps_the_dense_heads_input_and_the_targets_in_order():
    probe = bench_module("dense_head_probe")
    torch.manual_seed(0)
    config = PIEConfig.tiny(dense_agent_head=True)
    model = PIEModel(config).eval()
    features, targets = synthetic_batch(config, 3)
    samples = [({k: v[i] for k, v in features.items()}, {k: v[i] for k, v in targets.items()}) for i in range(3)]
    kept, stacked = probe.bev_features(model, samples, batch_size=2)
    captured = []
    handle = model.dense_agent_head.register_forward_hook(lambda m, i, o: captured.append(i[0]))
    with torch.no_grad():
        model(features)
    handle.remove()
    assert kept.shape == captured[0].shape and torch.allclose(kept, captured[0], atol=1e-5)
    assert torch.equal(stacked["agent_states"], targets["agent_states"].float())
    assert not any(h for h in model.dense_agent_head._forward_hooks.values())  # the hook is removed again


def _learnable(n: int, seed: int):
    """Features that show each vehicle's centre heatmap and its regression targets in their channels."""
    rng = np.random.default_rng(seed)
    states = torch.zeros(n, 2, 5)
    states[:, 0, 0] = torch.as_tensor(rng.uniform(-7, -1, n), dtype=torch.float32)  # one behind, one ahead
    states[:, 1, 0] = torch.as_tensor(rng.uniform(1, 7, n), dtype=torch.float32)
    states[..., 1] = torch.as_tensor(rng.uniform(-7, 7, (n, 2)), dtype=torch.float32)
    states[..., 2], states[..., 3], states[..., 4] = 0.3, 2.0, 1.0
    valid, velocities = torch.ones(n, 2, dtype=torch.bool), torch.zeros(n, 2, 2)
    target = dense_targets(states, valid, velocities, GRID, RADIUS)
    features = torch.zeros(n, 8, GRID, GRID)
    features[:, 0] = 10.0 * target["heatmap"]  # strong enough for a few hundred steps to learn
    features[:, 1] = 1.0  # a constant channel the regression can scale
    return features, {"agent_states": states, "agent_labels": valid, "agent_velocities": velocities}


def test_a_head_trained_on_fixed_features_learns_what_they_show():
    probe = bench_module("dense_head_probe")
    torch.manual_seed(0)
    head = DenseAgentHead(8, RADIUS, 2)
    history = probe.train_head(head, _learnable(64, 0), _learnable(16, 1), epochs=20, lr=3e-2, bev_radius=RADIUS,
                               seed=0)
    assert [h["epoch"] for h in history] == list(range(21)) and history[0]["recall"] == 0.0  # the 1 % prior
    assert history[-1]["recall"] >= 0.9 and history[-1]["train_loss"] < history[1]["train_loss"]
    assert history[0]["train_recall"] == 0.0 and history[-1]["train_recall"] >= 0.9


def test_bad_arguments_and_a_checkpoint_without_the_dense_head_are_refused(tmp_path):
    probe = bench_module("dense_head_probe")
    with pytest.raises(SystemExit, match="--epochs 0"):
        probe.main(["--work", str(tmp_path), "--epochs", "0"])
    with pytest.raises(SystemExit, match="dense_agent_head=true"):
        probe.main(["--work", str(tmp_path), "--checkpoint", str(tmp_path / "none.ckpt")])


def test_the_decode_probe_refuses_bad_radii_and_a_checkpoint_without_the_dense_head(tmp_path):
    probe = bench_module("dense_decode_probe")
    with pytest.raises(SystemExit, match="comma-separated"):
        probe.main(["--work", str(tmp_path), "--radii", "two"])
    with pytest.raises(SystemExit, match="must be > 0"):
        probe.main(["--work", str(tmp_path), "--radii", "2,0"])
    with pytest.raises(SystemExit, match="dense_agent_head=true"):
        probe.main(["--work", str(tmp_path), "--checkpoint", str(tmp_path / "none.ckpt")])
