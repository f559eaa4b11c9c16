"""PIEConfig.earlier_lidar_input: the network's LiDAR branch reads an earlier frame's histogram as one more input
channel (not in the paper). Config checks, the encoder's width, the forward pass depends on the channel, the agent on
loader scenes and one training step through navsim_ext's training CLI."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_module

from _pie_agent_helpers import TINY, synthetic_world, use_world_maps, world_loader
from pie_agent.config import PIEConfig
from pie_agent.features import PREVIOUS_LIDAR_KEY, previous_lidar_histogram
from pie_agent.model.pie import PIEModel


def test_config_checks_the_frame_and_agrees_with_the_motion_features():
    assert PIEConfig.tiny().earlier_lidar_frames_back == 0
    assert PIEConfig.tiny(earlier_lidar_input=2).earlier_lidar_frames_back == 2
    assert PIEConfig.tiny(motion_lidar_frames_back=1).earlier_lidar_frames_back == 1
    assert PIEConfig.tiny(earlier_lidar_input=2, motion_lidar_frames_back=2).earlier_lidar_frames_back == 2
    for bad in (4, -1, True, 1.5):
        with pytest.raises(ValueError, match="earlier_lidar_input"):
            PIEConfig.tiny(earlier_lidar_input=bad)
    with pytest.raises(ValueError, match="one earlier frame"):
        PIEConfig.tiny(earlier_lidar_input=2, motion_lidar_frames_back=1)


def _features(config: PIEConfig, batch: int = 2, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    r = config.lidar_resolution
    return {"camera_feature": torch.rand(batch, 3, config.camera_height, config.camera_width, generator=g),
            "lidar_feature": (torch.rand(batch, 1, r, r, generator=g) > 0.9).float(),
            "status_feature": torch.cat([torch.eye(4)[[1] * batch], torch.rand(batch, 4, generator=g)], dim=1),
            PREVIOUS_LIDAR_KEY: (torch.rand(batch, 1, r, r, generator=g) > 0.9).float()}


def test_the_lidar_encoder_reads_one_more_channel_and_the_output_depends_on_it():
    assert PIEModel(PIEConfig.tiny()).backbone.lidar_encoder.conv1.in_channels == 1
    assert PIEModel(PIEConfig.tiny(ground_projection=True, earlier_lidar_input=1)
                    ).backbone.lidar_encoder.conv1.in_channels == 6  # histogram, 4 ground channels, earlier frame
    torch.manual_seed(0)
    model = PIEModel(PIEConfig.tiny(earlier_lidar_input=2)).eval()
    assert model.backbone.lidar_encoder.conv1.in_channels == 2
    features = _features(model.config)
    with torch.no_grad():
        torch.manual_seed(1)
        first = model(features)["trajectory"]
        torch.manual_seed(1)
        again = model(features)["trajectory"]
        torch.manual_seed(1)
        other = model({**features, PREVIOUS_LIDAR_KEY: torch.zeros_like(features[PREVIOUS_LIDAR_KEY])})["trajectory"]
    assert torch.equal(first, again) and not torch.allclose(first, other)
    with pytest.raises(KeyError, match=PREVIOUS_LIDAR_KEY):
        model({k: v for k, v in features.items() if k != PREVIOUS_LIDAR_KEY})
    with pytest.raises(ValueError, match="shaped like lidar_feature"):
        model({**features, PREVIOUS_LIDAR_KEY: features[PREVIOUS_LIDAR_KEY][:, :, :-1]})


def test_the_agent_loads_and_feeds_the_earlier_frame_on_loader_scenes(monkeypatch):
    from pie_agent.agent import PIEAgent

    world = synthetic_world()
    use_world_maps(monkeypatch, world)
    agent = PIEAgent(config={**TINY, "earlier_lidar_input": 2})
    assert agent.get_sensor_config().lidar_pc == [1, 3]
    builder = agent.get_feature_builders()[0]
    assert builder.get_unique_name().endswith("_motion2")  # the cache name says which earlier frame it holds
    loader = world_loader(world, agent.get_sensor_config())
    agent_input = loader.get_agent_input_from_token(loader.tokens[0])
    features = builder.compute_features(agent_input)
    assert np.array_equal(features[PREVIOUS_LIDAR_KEY].numpy(), previous_lidar_histogram(agent_input, 2, 64, 32.0))
    with pytest.warns(UserWarning, match="untrained"):
        agent.initialize()
    trajectory = agent.compute_trajectory(agent_input)
    assert trajectory.poses.shape == (8, 3) and np.isfinite(trajectory.poses).all()


def test_one_training_step_through_the_training_cli(tmp_path, monkeypatch):
    from navsim_ext.cli.run_training import run_training

    world = synthetic_world()
    use_world_maps(monkeypatch, world)
    overrides = [f"openscene_data_root={world}", f"navsim_exp_root={tmp_path}", "train_test_split=synthetic",
                 "experiment_name=pie", "experiment_uid=run", "agent=pie_agent_small", "agent.config.preset=tiny",
                 "+agent.config.earlier_lidar_input=2", "dataloader.params.batch_size=2",
                 "dataloader.params.num_workers=0", "trainer.params.max_epochs=1",
                 "trainer.params.enable_progress_bar=false", "val_log_fraction=0.5"]
    with initialize_config_module(config_module="navsim_ext.configs.training", version_base=None):
        cfg = compose(config_name="default_training", overrides=overrides)
    run = run_training(cfg, show_progress=False)
    assert run.trainer.global_step >= 1
    agent = run.lightning_module.agent
    assert agent.config.earlier_lidar_input == 2
    assert agent.model.backbone.lidar_encoder.conv1.weight.shape[1] == 2
    cached = {p.name for p in (tmp_path / "training_cache").rglob("*.gz")}
    assert agent.get_feature_builders()[0].get_unique_name() + ".gz" in cached


def test_candidates_keep_the_plain_layout_when_only_the_network_reads_the_frame(monkeypatch):
    from pie_agent.agent import PIEAgent
    from pie_agent.candidate_scorer import FEATURE_NAMES, MOTION_FEATURE_NAMES
    from pie_agent.candidate_selection import collect_candidates

    world = synthetic_world()
    use_world_maps(monkeypatch, world)
    widths = {}
    for name, extra in (("network", {"earlier_lidar_input": 2}),
                        ("both", {"earlier_lidar_input": 2, "motion_lidar_frames_back": 2})):
        agent = PIEAgent(config={**TINY, **extra})
        with pytest.warns(UserWarning, match="untrained"):
            agent.initialize()
        loader = world_loader(world, agent.get_sensor_config())
        widths[name] = collect_candidates(agent, loader, loader.tokens[:1], progress=False).features.shape[-1]
    assert widths == {"network": len(FEATURE_NAMES), "both": len(MOTION_FEATURE_NAMES)}
