"""Learning curve of a PIE run (pie_agent.learning_curve; bench/learning.py --learning-curve-every)."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from pie_agent.learning_curve import (add_differences_to_final, curve_points, curve_table, epoch_checkpoints,
                                      plot_learning_curve, select_points, val_losses_by_epoch)


def _ckpt(path, step):
    torch.save({"global_step": step, "epoch": 0, "state_dict": {"w": torch.zeros(3)}}, path)


def test_epoch_checkpoints_read_the_true_step_and_skip_other_files(tmp_path):
    for epoch, step in ((2, 714), (0, 238), (10, 2618)):
        _ckpt(tmp_path / f"epoch={epoch:03d}.ckpt", step)
    _ckpt(tmp_path / "last.ckpt", 4000)
    (tmp_path / "notes.txt").write_text("x")
    found = epoch_checkpoints(tmp_path)
    assert [(c["epoch"], c["step"]) for c in found] == [(0, 238), (2, 714), (10, 2618)]
    assert found[1]["path"].endswith("epoch=002.ckpt")


def test_epoch_checkpoints_errors_name_the_problem(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        epoch_checkpoints(tmp_path / "missing")
    torch.save({"state_dict": {}}, tmp_path / "epoch=001.ckpt")
    with pytest.raises(ValueError, match=r"epoch=001\.ckpt.*global_step"):
        epoch_checkpoints(tmp_path)


def test_select_points_every_kth_epoch_before_the_final_step():
    kept = [{"epoch": e, "step": 238 * (e + 1)} for e in range(17)]
    assert [c["epoch"] for c in select_points(kept, 3, 4000)] == [2, 5, 8, 11, 14]
    assert [c["epoch"] for c in select_points(kept, 8, 238 * 16)] == [7]  # epoch 15 ends at the final step: skipped
    with pytest.raises(ValueError, match="every"):
        select_points(kept, 0, 4000)


def test_val_losses_by_epoch_merges_rows_and_skips_train_rows():
    rows = [{"epoch": "0", "step": "5", "train/loss_step": "9.0", "val/loss_epoch": ""},
            {"epoch": "0", "step": "237", "val/loss_epoch": "61.4", "val/trajectory_loss_epoch": ""},
            {"epoch": "0", "step": "237", "val/trajectory_loss_epoch": "20.5"},
            {"epoch": "1", "step": "475", "val/loss_epoch": "40.0", "val/trajectory_loss_epoch": "12.0"}]
    assert val_losses_by_epoch(rows) == {0: {"val/loss_epoch": 61.4, "val/trajectory_loss_epoch": 20.5},
                                         1: {"val/loss_epoch": 40.0, "val/trajectory_loss_epoch": 12.0}}


def _summary(value):
    return {"EPDMS": {"score": value}, "PDMS": {"score": value - 0.05}}


def test_curve_points_differences_and_table(tmp_path):
    rng = np.random.default_rng(0)
    tokens = [f"tok{i}" for i in range(40)]
    per_token = {"pie": rng.uniform(0.4, 1.0, 40), "pie_t0": rng.uniform(0.5, 1.0, 40)}
    per_token["pie_step714"] = per_token["pie"] - 0.1 + rng.normal(0, 0.02, 40)  # ~10 points worse
    per_token["pie_step714_t0"] = per_token["pie_t0"] - 0.02 + rng.normal(0, 0.02, 40)
    epdms = {row: dict(zip(tokens, values.tolist())) for row, values in per_token.items()}
    scores = {row: _summary(float(np.mean(values))) for row, values in per_token.items()}
    points = [{"epoch": 2, "step": 714, "path": "x"}]
    names = {"714": {"t8": "pie_step714", "t0": "pie_step714_t0"}}
    final = {"epoch": 16, "step": 4000, "rows": {"t8": "pie", "t0": "pie_t0"}}
    entries = curve_points(points, scores, names, {2: {"val/loss_epoch": 30.0}}, final)
    assert [e["step"] for e in entries] == [714, 4000]
    assert entries[0]["val_losses"] == {"val/loss_epoch": 30.0} and entries[1]["val_losses"] == {}
    assert entries[0]["scores"]["t8"]["EPDMS"] == pytest.approx(np.mean(per_token["pie_step714"]))
    assert entries[1]["scores"]["t0"]["row"] == "pie_t0"
    add_differences_to_final(entries, epdms, seed=0)
    for label, row, final_row in (("t8", "pie_step714", "pie"), ("t0", "pie_step714_t0", "pie_t0")):
        gap = entries[0]["scores"][label]["minus_final"]
        expected = 100 * np.mean(per_token[row] - per_token[final_row])
        assert gap["mean_difference"] == pytest.approx(expected, abs=0.006) and gap["low"] < expected < gap["high"]
    assert "minus_final" not in entries[1]["scores"]["t8"]
    table = curve_table(entries).splitlines()
    assert len(table) == 2 and "step    714" in table[0] and "t0 " in table[0] and "val loss 30.00" in table[0]
    path = plot_learning_curve(entries, {"ego_status_mlp": 0.67, "human": 0.958}, str(tmp_path / "curve.png"))
    assert open(path, "rb").read(8) == b"\x89PNG\r\n\x1a\n"


def test_keep_checkpoints_reaches_the_hydra_tree_only_when_set(tmp_path):
    from hydra import compose, initialize_config_module

    from pie_agent.pipeline import PipelineConfig, agent_overrides

    plain = agent_overrides(PipelineConfig(out=str(tmp_path), pie_steps=40), "pie", "a.npz")
    kept = agent_overrides(PipelineConfig(out=str(tmp_path), pie_steps=40, pie_keep_checkpoints=True), "pie", "a.npz")
    assert "checkpoint.save_top_k=1" in plain  # the step key of runs made before the option is unchanged
    assert [o for o in kept if o != "checkpoint.save_top_k=-1"] == [o for o in plain if o != "checkpoint.save_top_k=1"]
    with initialize_config_module(config_module="navsim_ext.configs.training", version_base=None):
        cfg = compose(config_name="default_training",
                      overrides=["agent=pie_agent_small", *[o for o in kept if "anchor_path" not in o]])
    assert cfg.checkpoint.save_top_k == -1
