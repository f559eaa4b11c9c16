"""End to end: the ego-status MLP trained by the run_training CLI on generated OpenScene logs, cache reuse,
per-epoch checkpoints, resume, cache-only training and the caching CLI."""
from __future__ import annotations

import csv
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
import pytorch_lightning as pl
import torch
from hydra import compose, initialize_config_module

from _common_helpers import make_openscene_dataset
from navsim_ext.agents import ego_status_mlp_agent as ego_mlp
from navsim_ext.cli.run_dataset_caching import run_dataset_caching
from navsim_ext.cli.run_training import run_training
from navsim_ext.training import weight_averaging

REPO = Path(__file__).resolve().parents[1]
BUILDER_FILES = ["ego_status_feature.gz", "trajectory_target.gz"]


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("openscene")
    return make_openscene_dataset(root, split="mini", num_logs=3, frames_per_log=20, with_sensors=False, seed=3)


def _overrides(data, exp_root, uid, *extra):
    return [
        f"openscene_data_root={Path(data['data_path']).parents[1]}",
        f"navsim_exp_root={exp_root}",
        "train_test_split=mini",
        "train_test_split.scene_filter.frame_interval=1",
        "experiment_name=ego_mlp",
        f"experiment_uid={uid}",
        "agent.hidden_layer_dim=32",
        "agent.lr=1e-3",
        "dataloader.params.batch_size=4",
        "dataloader.params.num_workers=0",
        "trainer.params.max_epochs=1",
        "trainer.params.enable_progress_bar=false",
        "trainer.params.log_every_n_steps=1",
        "val_log_fraction=0.34",
        *extra,
    ]


def _cfg(overrides):
    with initialize_config_module(config_module="navsim_ext.configs.training", version_base=None):
        return compose(config_name="default_training", overrides=overrides)


def _metrics(output_dir):
    with open(Path(output_dir) / "csv" / "metrics.csv") as handle:
        return list(csv.DictReader(handle))


def _cache_files(cache_root):
    return {str(p.relative_to(cache_root)): p.stat().st_mtime_ns for p in Path(cache_root).rglob("*.gz")}


def _count_calls(monkeypatch, cls, name, counter):
    original = getattr(cls, name)

    def counting(self, *args, **kwargs):
        counter[name] = counter.get(name, 0) + 1
        return original(self, *args, **kwargs)

    monkeypatch.setattr(cls, name, counting)


def test_one_epoch_then_second_run_reuses_whole_cache(data, tmp_path, monkeypatch):
    token_log = {frame["token"]: log for log, frames in data["frames"].items() for frame in frames}
    run = run_training(_cfg(_overrides(data, tmp_path, "run1")), show_progress=False)

    train_logs = {token_log[t] for t in run.train_data.tokens}
    val_logs = {token_log[t] for t in run.val_data.tokens}
    assert len(val_logs) == 1 and len(train_logs) == 2 and not train_logs & val_logs  # split by log name
    assert run.trainer.current_epoch == 1
    rows = _metrics(run.output_dir)
    assert [r["train/loss_epoch"] for r in rows if r["train/loss_epoch"]] and all(
        math.isfinite(float(r["val/loss_epoch"])) for r in rows if r["val/loss_epoch"]
    )
    assert sorted(os.listdir(run.checkpoint_dir)) == ["epoch=000.ckpt", "last.ckpt"]

    cache = tmp_path / "training_cache"
    for token in run.train_data.tokens + run.val_data.tokens:  # NAVSIM layout <cache>/<log>/<token>/<name>.gz
        assert sorted(os.listdir(cache / token_log[token] / token)) == BUILDER_FILES
    first_files = _cache_files(cache)
    assert len(first_files) == 2 * (len(run.train_data) + len(run.val_data))

    calls = {}
    _count_calls(monkeypatch, ego_mlp.EgoStatusFeatureBuilder, "compute_features", calls)
    _count_calls(monkeypatch, ego_mlp.TrajectoryTargetBuilder, "compute_targets", calls)
    again = run_training(_cfg(_overrides(data, tmp_path, "run2")), show_progress=False)
    assert calls == {}  # nothing computed
    assert again.train_data.num_computed_tokens == again.val_data.num_computed_tokens == 0
    assert _cache_files(cache) == first_files  # nothing rewritten
    assert (again.checkpoint_dir / "epoch=000.ckpt").is_file()


def test_checkpoint_every_epoch_resume_and_initialize(data, tmp_path):
    run = run_training(_cfg(_overrides(data, tmp_path, "a", "trainer.params.max_epochs=2")), show_progress=False)
    assert sorted(os.listdir(run.checkpoint_dir)) == ["epoch=000.ckpt", "epoch=001.ckpt", "last.ckpt"]
    losses = [float(r["train/loss_epoch"]) for r in _metrics(run.output_dir) if r["train/loss_epoch"]]
    assert len(losses) == 2 and losses[1] < losses[0]  # the MLP learns

    last = run.checkpoint_dir / "last.ckpt"
    resumed = run_training(
        _cfg(_overrides(data, tmp_path, "b", "trainer.params.max_epochs=3", f"resume={last}")), show_progress=False
    )
    assert resumed.trainer.current_epoch == 3
    assert sorted(os.listdir(resumed.checkpoint_dir)) == ["epoch=002.ckpt", "last.ckpt"]

    agent = ego_mlp.EgoStatusMLPAgent(hidden_layer_dim=32, checkpoint_path=str(last))
    agent.initialize()
    trained = run.lightning_module.agent.state_dict()
    assert all(torch.equal(value, trained[key]) for key, value in agent.state_dict().items())

    with pytest.raises(FileNotFoundError, match="missing.ckpt"):
        run_training(_cfg(_overrides(data, tmp_path, "c", f"resume={tmp_path / 'missing.ckpt'}")), show_progress=False)


def test_caching_cli_then_cache_only_training(data, tmp_path):
    cache = tmp_path / "cache"
    counts = run_dataset_caching(_cfg(_overrides(data, tmp_path, "x", f"cache_path={cache}")), show_progress=False)
    assert counts["computed"] > 0 and counts["reused"] == 0
    assert run_dataset_caching(_cfg(_overrides(data, tmp_path, "y", f"cache_path={cache}")), show_progress=False) == {
        "computed": 0, "reused": counts["computed"]}

    # No log pickles at all: proves the cache-only path never builds a SceneLoader.
    run = run_training(
        _cfg(_overrides(data, tmp_path, "z", f"cache_path={cache}", "use_cache_without_dataset=true",
                        f"openscene_data_root={tmp_path / 'nowhere'}")),
        show_progress=False,
    )
    assert len(run.train_data) + len(run.val_data) == counts["computed"] and len(run.val_data) > 0
    assert (run.checkpoint_dir / "last.ckpt").is_file()
    with pytest.raises(ValueError, match="force_cache_computation"):
        run_training(_cfg(_overrides(data, tmp_path, "w", f"cache_path={cache}", "use_cache_without_dataset=true",
                                     "force_cache_computation=true")), show_progress=False)


def test_empty_split_is_a_clear_error(data, tmp_path):
    with pytest.raises(ValueError, match="no training samples"):
        run_training(_cfg(_overrides(data, tmp_path, "e", "train_test_split.scene_filter.tokens=[not_a_token]")),
                     show_progress=False)


def test_console_entry_point_runs_hydra_main(data, tmp_path):
    """`pie-navsim-train` is navsim_ext.cli.run_training:main; run it as a process from an unrelated folder."""
    env = dict(os.environ, PYTHONPATH=str(REPO), OMP_NUM_THREADS="1", CUDA_VISIBLE_DEVICES="")
    result = subprocess.run(
        [sys.executable, "-m", "navsim_ext.cli.run_training", *_overrides(data, tmp_path, "cli")],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=240,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    output_dir = tmp_path / "ego_mlp" / "cli"
    assert (output_dir / "checkpoints" / "epoch=000.ckpt").is_file()
    assert (output_dir / "code" / "hydra" / "config.yaml").is_file()  # NAVSIM's output_subdir layout


def test_caching_cli_with_worker_processes(data, tmp_path):
    cache = tmp_path / "cache"
    counts = run_dataset_caching(_cfg(_overrides(data, tmp_path, "p", f"cache_path={cache}", "caching.num_workers=2")),
                                 show_progress=False)
    sequential = run_dataset_caching(_cfg(_overrides(data, tmp_path, "s", f"cache_path={tmp_path / 'seq'}")),
                                     show_progress=False)
    assert counts == sequential and counts["computed"] > 0
    assert sorted(p.relative_to(cache) for p in cache.rglob("*.gz")) == sorted(
        p.relative_to(tmp_path / "seq") for p in (tmp_path / "seq").rglob("*.gz"))


HAS_EMA = weight_averaging.EMAWeightAveraging is not None
needs_ema = pytest.mark.skipif(not HAS_EMA, reason="EMAWeightAveraging needs pytorch-lightning >= 2.5")


@needs_ema
def test_ema_checkpoint_holds_the_average_and_the_raw_weights(data, tmp_path, monkeypatch):
    """ema_decay=d: each checkpoint's state_dict is d-EMA of the weights after every step (what initialize() loads),
    current_model_state the raw weights; the trained module ends on the average."""
    import navsim_ext.cli.run_training as cli
    from navsim_ext.training.checkpoint import load_agent_state_dict

    snapshots = []

    class Recorder(pl.Callback):
        def on_train_batch_end(self, trainer, pl_module, *args):
            snapshots.append({k: v.detach().clone() for k, v in pl_module.agent.named_parameters()})

    original = cli.build_callbacks
    monkeypatch.setattr(cli, "build_callbacks", lambda *a, **k: original(*a, **k) + [Recorder()])
    decay = 0.5
    run = run_training(_cfg(_overrides(data, tmp_path, "ema", "trainer.params.max_epochs=2", f"ema_decay={decay}")),
                       show_progress=False)
    assert len(snapshots) >= 3
    expected = dict(snapshots[0])  # the average starts as a copy of the weights after the first step
    for weights in snapshots[1:]:
        expected = {k: decay * expected[k] + (1 - decay) * weights[k] for k in expected}

    last = run.checkpoint_dir / "last.ckpt"
    average, raw = load_agent_state_dict(last), load_agent_state_dict(last, key="current_model_state")
    for name, value in expected.items():
        assert torch.allclose(average[name], value, atol=1e-6), name
        assert torch.equal(raw[name], snapshots[-1][name]), name
    assert any(not torch.equal(average[k], raw[k]) for k in expected)
    final = run.lightning_module.agent.state_dict()
    assert all(torch.equal(final[k], average[k]) for k in expected)

    agent = ego_mlp.EgoStatusMLPAgent(hidden_layer_dim=32, checkpoint_path=str(last))
    agent.initialize()
    assert all(torch.equal(v, average[k]) for k, v in agent.state_dict().items())

    resumed = run_training(_cfg(_overrides(data, tmp_path, "ema2", "trainer.params.max_epochs=3", f"ema_decay={decay}",
                                           f"resume={last}")), show_progress=False)
    assert resumed.trainer.current_epoch == 3
    with pytest.raises(KeyError, match="current_model_state"):
        load_agent_state_dict(_plain(tmp_path), key="current_model_state")


def _plain(tmp_path):
    path = tmp_path / "plain.pt"
    torch.save({"layer.weight": torch.zeros(2)}, path)
    return path


def test_ema_options_are_checked(monkeypatch):
    from navsim_ext.training.weight_averaging import ema_callback

    assert ema_callback(None) is None
    if HAS_EMA:
        assert ema_callback(0.99, start_step=10).update_starting_at_step == 10
    for bad in (1.0, -0.1):
        with pytest.raises(ValueError, match="ema_decay"):
            ema_callback(bad)
    with pytest.raises(ValueError, match="ema_start_step"):
        ema_callback(0.9, start_step=-1)
    monkeypatch.setattr(weight_averaging, "EMAWeightAveraging", None)  # what Lightning 2.2 (NAVSIM's pin) gives
    with pytest.raises(RuntimeError, match="pytorch-lightning >= 2.5"):
        ema_callback(0.999)


@needs_ema
def test_ema_checkpoint_saved_after_fit_keeps_the_raw_weights(data, tmp_path):
    """pie_agent's pipeline saves a final checkpoint after fit, when Lightning has copied the average into the
    model: the raw weights must still be in it, equal to those of the last in-training checkpoint."""
    from navsim_ext.training.checkpoint import load_agent_state_dict

    run = run_training(_cfg(_overrides(data, tmp_path, "ema", "ema_decay=0.5")), show_progress=False)
    after = tmp_path / "after_fit.ckpt"
    run.trainer.save_checkpoint(str(after))
    last = run.checkpoint_dir / "last.ckpt"
    for key in ("state_dict", "current_model_state"):
        saved, during = load_agent_state_dict(after, key=key), load_agent_state_dict(last, key=key)
        assert all(torch.equal(saved[k], during[k]) for k in during), key
    average, raw = load_agent_state_dict(after), load_agent_state_dict(after, key="current_model_state")
    assert any(not torch.equal(average[k], raw[k]) for k in raw)
