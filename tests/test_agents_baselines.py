"""Baseline agents (constant velocity, ego-status MLP, human) on loader scenes, and their Hydra YAMLs."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from hydra.utils import instantiate
from omegaconf import OmegaConf

from _common_helpers import FRAME_DT, make_openscene_dataset
from navsim_ext.agents.constant_velocity_agent import ConstantVelocityAgent
from navsim_ext.agents.ego_status_mlp_agent import EgoStatusMLPAgent
from navsim_ext.agents.human_agent import HumanAgent
from navsim_ext.compat import SceneFilter, SceneLoader, SensorConfig, Trajectory, TrajectorySampling

AGENT_CONFIGS = Path(__file__).resolve().parents[1] / "navsim_ext" / "configs" / "agent"


@pytest.fixture(scope="module")
def loader_and_data(tmp_path_factory):
    data = make_openscene_dataset(tmp_path_factory.mktemp("openscene"), num_logs=2, frames_per_log=20,
                                  with_sensors=False, seed=5)
    loader = SceneLoader(data["data_path"], data["sensor_path"], SceneFilter(frame_interval=1),
                         sensor_config=SensorConfig.build_no_sensors())
    return loader, data


def _log_of(data, token):
    return next(log for log, frames in data["frames"].items() if any(f["token"] == token for f in frames))


def _expected_future(motion, num_poses):
    """Future poses on the log's constant speed / yaw-rate arc, in the current ego frame (closed form)."""
    v, w = motion["speed"], motion["yaw_rate"]
    t = FRAME_DT * np.arange(1, num_poses + 1)
    return np.stack([(v / w) * np.sin(w * t), (v / w) * (1 - np.cos(w * t)), w * t], axis=1)


@pytest.mark.parametrize("name, cls", [("constant_velocity_agent", ConstantVelocityAgent),
                                       ("ego_status_mlp_agent", EgoStatusMLPAgent), ("human_agent", HumanAgent)])
def test_yaml_instantiates(name, cls):
    agent = instantiate(OmegaConf.load(AGENT_CONFIGS / f"{name}.yaml"))
    assert type(agent) is cls
    sampling = agent._trajectory_sampling
    assert isinstance(sampling, TrajectorySampling) and (sampling.num_poses, sampling.interval_length) == (8, 0.5)
    assert agent.requires_scene is (cls is HumanAgent)
    if cls is EgoStatusMLPAgent:
        hidden = agent._mlp[0]
        assert (hidden.in_features, hidden.out_features, agent._lr) == (8, 512, 1e-4)  # NAVSIM's values


def test_constant_velocity_drives_straight_at_current_speed(loader_and_data):
    loader, data = loader_and_data
    agent = ConstantVelocityAgent()
    agent.initialize()
    for token in loader.tokens[:4]:
        speed = data["motion"][_log_of(data, token)]["speed"]  # ego_dynamic_state = [v, 0, 0, v * w]
        trajectory = agent.compute_trajectory(loader.get_agent_input_from_token(token))
        assert isinstance(trajectory, Trajectory) and trajectory.poses.dtype == np.float32
        expected = np.zeros((8, 3))
        expected[:, 0] = speed * 0.5 * np.arange(1, 9)
        np.testing.assert_allclose(trajectory.poses, expected, rtol=1e-5, atol=1e-5)


def test_human_replays_logged_future(loader_and_data):
    loader, data = loader_and_data
    agent = HumanAgent()
    for token in loader.tokens[:4]:
        motion = data["motion"][_log_of(data, token)]
        trajectory = agent.compute_trajectory(loader.get_agent_input_from_token(token), loader.get_scene_from_token(token))
        np.testing.assert_allclose(trajectory.poses, _expected_future(motion, 8), atol=1e-4)
    with pytest.raises(ValueError, match="needs the scene"):
        agent.compute_trajectory(loader.get_agent_input_from_token(loader.tokens[0]))
    short = HumanAgent(TrajectorySampling(num_poses=4, interval_length=0.5))
    token = loader.tokens[0]
    poses = short.compute_trajectory(None, loader.get_scene_from_token(token)).poses
    np.testing.assert_allclose(poses, _expected_future(data["motion"][_log_of(data, token)], 4), atol=1e-4)


def test_ego_mlp_builders_forward_and_inference(loader_and_data, tmp_path):
    loader, data = loader_and_data
    token = loader.tokens[0]
    motion = data["motion"][_log_of(data, token)]
    agent = EgoStatusMLPAgent(hidden_layer_dim=16, lr=1e-3)
    (feature_builder,), (target_builder,) = agent.get_feature_builders(), agent.get_target_builders()
    assert (feature_builder.get_unique_name(), target_builder.get_unique_name()) == ("ego_status_feature", "trajectory_target")
    scene = loader.get_scene_from_token(token)
    for agent_input in (loader.get_agent_input_from_token(token), scene.get_agent_input()):  # float32 and float64 inputs
        feature = feature_builder.compute_features(agent_input)["ego_status"]
        command = data["frames"][_log_of(data, token)][0]["driving_command"]
        expected = [motion["speed"], 0.0, 0.0, motion["speed"] * motion["yaw_rate"], *command]
        assert feature.dtype == torch.float32
        np.testing.assert_allclose(feature.numpy(), expected, rtol=1e-5, atol=1e-6)
    target = target_builder.compute_targets(scene)["trajectory"]
    assert target.dtype == torch.float32 and target.shape == (8, 3)
    np.testing.assert_allclose(target.numpy(), _expected_future(motion, 8), atol=1e-4)

    batch = torch.stack([feature, feature])
    predictions = agent.forward({"ego_status": batch})
    assert predictions["trajectory"].shape == (2, 8, 3)
    loss = agent.compute_loss({}, {"trajectory": torch.stack([target, target])}, predictions)
    assert loss.shape == () and loss.item() > 0
    trajectory = agent.compute_trajectory(loader.get_agent_input_from_token(token))
    assert trajectory.poses.shape == (8, 3)
    optimizer = agent.get_optimizers()
    assert isinstance(optimizer, torch.optim.Adam) and optimizer.param_groups[0]["lr"] == 1e-3

    plain = tmp_path / "plain.pt"
    torch.save(agent.state_dict(), plain)  # a plain state dict loads too
    restored = EgoStatusMLPAgent(hidden_layer_dim=16, checkpoint_path=str(plain))
    restored.initialize()
    np.testing.assert_array_equal(restored.compute_trajectory(loader.get_agent_input_from_token(token)).poses,
                                  trajectory.poses)


def test_ego_mlp_bad_checkpoints(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.ckpt"):
        EgoStatusMLPAgent(checkpoint_path=str(tmp_path / "nope.ckpt")).initialize()
    small = tmp_path / "small.pt"
    torch.save({"state_dict": {f"agent.{k}": v for k, v in EgoStatusMLPAgent(hidden_layer_dim=8).state_dict().items()}},
               small)
    with pytest.raises(RuntimeError, match="small.pt"):
        EgoStatusMLPAgent(hidden_layer_dim=16, checkpoint_path=str(small)).initialize()
    garbage = tmp_path / "garbage.ckpt"
    garbage.write_bytes(b"not a checkpoint")
    with pytest.raises(RuntimeError, match="garbage.ckpt"):
        EgoStatusMLPAgent(checkpoint_path=str(garbage)).initialize()
