"""PIEAgent: NAVSIM contract, training through the generic CLI + Lightning module, checkpoints, errors, YAMLs."""
from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_module
from hydra.utils import instantiate

from _pie_agent_helpers import TINY, synthetic_world, use_world_maps, world_loader
from navsim_ext.cli.run_training import run_training
from navsim_ext.compat import Trajectory
from pie_agent.agent import CONFIG_CHECKPOINT_KEY, PIEAgent, stored_config
from pie_agent.config import PIEConfig


@pytest.fixture(scope="module")
def world():
    return synthetic_world()


def _training_cfg(world, exp_root, *extra):
    overrides = [
        f"openscene_data_root={world}", f"navsim_exp_root={exp_root}", "train_test_split=synthetic",
        "experiment_name=pie", "experiment_uid=run", "agent=pie_agent_small", "agent.config.preset=tiny",
        "agent.visualization_every_n_steps=1", "dataloader.params.batch_size=2", "dataloader.params.num_workers=0",
        "trainer.params.max_epochs=1", "trainer.params.enable_progress_bar=false", "trainer.params.log_every_n_steps=1",
        "val_log_fraction=0.5", *extra,
    ]
    with initialize_config_module(config_module="navsim_ext.configs.training", version_base=None):
        return compose(config_name="default_training", overrides=overrides)


@pytest.fixture(scope="module")
def trained(world, tmp_path_factory):
    """One epoch (one step) of the tiny preset trained by navsim_ext's run_training CLI (cache included)."""
    monkeypatch = pytest.MonkeyPatch()
    use_world_maps(monkeypatch, world)
    exp_root = tmp_path_factory.mktemp("exp")
    run = run_training(_training_cfg(world, exp_root), show_progress=False)
    yield run
    monkeypatch.undo()


def test_training_step_through_cli_logs_named_loss_parts_and_pictures(trained):
    assert trained.trainer.global_step >= 1
    rows = list(csv.DictReader(open(trained.output_dir / "csv" / "metrics.csv")))
    logged = {key for row in rows for key, value in row.items() if value not in ("", None)}
    for part in ("train/loss_step", "train/trajectory_loss_step", "train/bev_semantic_loss_step",
                 "train/velocity_loss_step", "train/action_loss_step", "train/agent_box_loss_step"):
        assert part in logged, f"{part} not logged (have {sorted(logged)})"
    losses = [float(row["train/loss_step"]) for row in rows if row.get("train/loss_step")]
    assert losses and all(np.isfinite(losses))
    pictures = list((trained.output_dir / "visualizations").glob("step_*.png"))
    assert pictures and pictures[0].stat().st_size > 10_000
    cache_files = {p.name for p in (trained.output_dir.parents[1] / "training_cache").rglob("*.gz")}
    agent = trained.lightning_module.agent
    names = {b.get_unique_name() + ".gz" for b in agent.get_feature_builders() + agent.get_target_builders()}
    assert names == cache_files


def test_checkpoint_initialize_gives_identical_trajectory(trained, world, monkeypatch):
    use_world_maps(monkeypatch, world)
    checkpoint = trained.checkpoint_dir / "last.ckpt"
    payload = torch.load(checkpoint, map_location="cpu", weights_only=False)
    assert payload[CONFIG_CHECKPOINT_KEY]["d_model"] == PIEConfig.tiny().d_model
    assert all(k.startswith("agent.") for k in payload["state_dict"])

    trained_agent = trained.lightning_module.agent.cpu()
    loader = world_loader(world, trained_agent.get_sensor_config())
    agent_input = loader.get_agent_input_from_token(loader.tokens[0])
    expected = trained_agent.compute_trajectory(agent_input)
    fresh = PIEAgent(config=TINY, checkpoint_path=str(checkpoint))
    before = fresh.compute_trajectory(agent_input).poses
    fresh.initialize()
    got = fresh.compute_trajectory(agent_input)
    assert isinstance(got, Trajectory) and got.poses.shape == (8, 3) and got.poses.dtype == np.float32
    np.testing.assert_array_equal(got.poses, expected.poses)
    assert not np.array_equal(before, got.poses)  # the weights really changed

    plain = Path(trained.checkpoint_dir) / "plain.pt"
    torch.save(trained_agent.model.state_dict(), plain)  # a bare PIEModel state dict also loads
    other = PIEAgent(config=TINY, checkpoint_path=str(plain))
    other.initialize()
    np.testing.assert_array_equal(other.compute_trajectory(agent_input).poses, expected.poses)


def test_bad_checkpoint_path_and_mismatched_config_are_clear_errors(trained, tmp_path):
    with pytest.raises(FileNotFoundError, match="nowhere.ckpt"):
        PIEAgent(config=TINY, checkpoint_path=str(tmp_path / "nowhere.ckpt")).initialize()
    checkpoint = str(trained.checkpoint_dir / "last.ckpt")
    with pytest.raises(ValueError) as error:
        PIEAgent(config={"preset": "tiny", "d_model": 64, "d_ffn": 64}, checkpoint_path=checkpoint).initialize()
    message = str(error.value)
    assert "last.ckpt" in message and "shape mismatches" in message and "d_model=32" in message
    with pytest.raises(ValueError, match=r"unexpected keys: model\.ami\..*use_ami=True"):
        PIEAgent(config={"preset": "tiny", "use_ami": False}, checkpoint_path=checkpoint).initialize()
    # a ground-projection agent on this checkpoint: the 5-channel stem is named, and the stored config says why
    with pytest.raises(ValueError, match=r"lidar_encoder\.conv1.*ground_projection=False"):
        PIEAgent(config={"preset": "tiny", "ground_projection": True}, checkpoint_path=checkpoint).initialize()
    stored = stored_config(checkpoint)
    assert stored is not None and PIEConfig.from_dict(stored) == PIEConfig.tiny()  # what the visualiser rebuilds
    assert stored_config(str(tmp_path / "nowhere.ckpt")) is None


def test_sensor_config_only_front_cameras_and_lidar_of_current_frame():
    config = PIEAgent(config=TINY).get_sensor_config()
    for index in range(4):
        expected = ["cam_f0", "cam_l0", "cam_r0", "lidar_pc"] if index == 3 else []
        assert sorted(config.get_sensors_at_iteration(index)) == expected


def test_optimizer_is_paper_adamw_and_scheduler_configurable():
    result = PIEAgent(config=TINY, scheduler_epochs=7).get_optimizers()
    optimizer, scheduler = result["optimizer"], result["lr_scheduler"]["scheduler"]
    assert isinstance(optimizer, torch.optim.AdamW)
    assert optimizer.param_groups[0]["lr"] == pytest.approx(2e-4)
    assert optimizer.param_groups[0]["weight_decay"] == pytest.approx(0.01)
    assert isinstance(scheduler, torch.optim.lr_scheduler.CosineAnnealingLR) and scheduler.T_max == 7
    plain = PIEAgent(config={"preset": "tiny", "lr": 1e-3}, scheduler="none").get_optimizers()
    assert isinstance(plain, torch.optim.AdamW) and plain.param_groups[0]["lr"] == pytest.approx(1e-3)
    with pytest.raises(ValueError, match="scheduler"):
        PIEAgent(config=TINY, scheduler="step")


def test_warmup_cosine_schedule_steps_per_optimiser_step():
    result = PIEAgent(config={"preset": "tiny", "lr": 1e-3}, scheduler="warmup_cosine", scheduler_steps=10,
                      warmup_steps=2, min_lr_ratio=0.1).get_optimizers()
    assert result["lr_scheduler"]["interval"] == "step"
    optimizer, scheduler = result["optimizer"], result["lr_scheduler"]["scheduler"]
    lrs = []
    for _ in range(12):
        lrs.append(optimizer.param_groups[0]["lr"])
        optimizer.step()
        scheduler.step()
    assert lrs[0] == pytest.approx(5e-4) and lrs[1] == pytest.approx(1e-3)  # linear warm-up over 2 steps
    assert all(a >= b for a, b in zip(lrs[1:], lrs[2:]))  # then never increases
    assert lrs[6] == pytest.approx(1e-4 + 0.9e-3 * 0.5)  # cosine midpoint: half-way between peak and floor
    assert lrs[10] == pytest.approx(1e-4) and lrs[11] == pytest.approx(1e-4)  # floor at and after the end
    with pytest.raises(ValueError, match="scheduler_steps > warmup_steps"):
        PIEAgent(config=TINY, scheduler="warmup_cosine", scheduler_steps=5, warmup_steps=5)


def test_non_finite_prediction_is_never_returned(world, monkeypatch):
    use_world_maps(monkeypatch, world)
    agent = PIEAgent(config=TINY)
    loader = world_loader(world, agent.get_sensor_config())
    agent_input = loader.get_agent_input_from_token(loader.tokens[0])
    original = agent.model.forward

    def broken(features, targets=None):
        out = original(features, targets)
        out["trajectory"] = out["trajectory"] * float("nan")
        return out

    monkeypatch.setattr(agent.model, "forward", broken)
    with pytest.raises(FloatingPointError, match="not finite"):
        agent.compute_trajectory(agent_input)


@pytest.mark.parametrize("name, preset", [("pie_agent", "paper"), ("pie_agent_small", "small")])
def test_hydra_yamls_build_the_agent(name, preset):
    with initialize_config_module(config_module="navsim_ext.configs.training", version_base=None):
        cfg = compose(config_name="default_training", overrides=[f"agent={name}", "trainer.params.max_epochs=3"])
    assert cfg.agent.config.preset == preset and cfg.agent.checkpoint_path is None
    agent = instantiate(cfg.agent)
    assert isinstance(agent, PIEAgent) and agent.name() == "PIEAgent" and agent.requires_scene is False
    expected = getattr(PIEConfig, preset)()
    assert agent.config == expected and agent._scheduler_epochs == 3
