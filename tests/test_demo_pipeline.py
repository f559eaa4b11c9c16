"""The demo pipeline's pure pieces: step reuse/resume/redo, the summary table, picture choice, submission writing.

The whole demo (minutes of CPU) is not run here; see docs/demo.md for its measured run.
"""
from __future__ import annotations

import json
import math

import numpy as np
import torch
import pytest

from pie_agent.cli.demo import build_parser
from pie_agent.pipeline import PipelineConfig
from pie_agent.pipeline_outputs import (TABLE_COLUMNS, choose_picture_tokens, markdown_table, summary_rows, text_table,
                                        write_trajectories_submission)
from pie_agent.pipeline_steps import (REDO, RESUME, REUSE, RUN, StepRunner, finite_json, plan_step, read_stamp,
                                      remove_paths, step_key, write_stamp)


def _quiet_runner(out, total=0):
    messages = []
    return StepRunner(out, total_steps=total, log=messages.append), messages


def test_plan_step_decisions():
    assert plan_step(None, "k") == RUN
    assert plan_step({"key": "k", "status": "done"}, "k") == REUSE
    assert plan_step({"key": "k", "status": "started"}, "k") == RESUME
    assert plan_step({"key": "old", "status": "done"}, "k") == REDO
    assert plan_step({"key": "old", "status": "started"}, "k") == REDO


def test_step_key_depends_on_settings_and_upstream():
    base = step_key("a", {"x": 1}, ["u1"])
    assert base == step_key("a", {"x": 1}, ["u1"])
    assert base != step_key("a", {"x": 2}, ["u1"])
    assert base != step_key("a", {"x": 1}, ["u2"])
    assert base != step_key("b", {"x": 1}, ["u1"])


def test_second_run_reuses_and_returns_stored_outputs(tmp_path):
    calls = []

    def work(resume):
        calls.append(resume)
        (tmp_path / "product.txt").write_text("made")
        return {"value": 3}

    first, _ = _quiet_runner(tmp_path)
    assert first.run("make", {"n": 1}, [], [tmp_path / "product.txt"], work) == {"value": 3}
    second, messages = _quiet_runner(tmp_path)
    assert second.run("make", {"n": 1}, [], [tmp_path / "product.txt"], work) == {"value": 3}
    assert calls == [False]  # not called again
    assert second.timings["make"]["action"] == REUSE and "reused" in messages[0]
    assert (tmp_path / "product.txt").read_text() == "made"


def test_deleted_outputs_are_redone(tmp_path):
    calls = []

    def work(resume):
        calls.append(resume)
        (tmp_path / "product.txt").write_text("made")
        return {}

    for _ in range(2):
        runner, _ = _quiet_runner(tmp_path)
        runner.run("make", {}, [], [tmp_path / "product.txt"], work)
        (tmp_path / "product.txt").unlink()
    assert calls == [False, False] and runner.timings["make"]["action"] == REDO


def test_changed_setting_redoes_step_and_everything_downstream(tmp_path):
    calls = []

    def step(name):
        def work(resume):
            calls.append(name)
            (tmp_path / f"{name}.txt").write_text(name)
            return {}
        return work

    for n in (1, 1, 2):
        runner, _ = _quiet_runner(tmp_path)
        runner.run("up", {"n": n}, [], [tmp_path / "up.txt"], step("up"))
        runner.run("down", {}, ["up"], [tmp_path / "down.txt"], step("down"))
    assert calls == ["up", "down", "up", "down"]  # the second round reused both, the third redid both
    assert runner.timings["down"]["action"] == REDO


def test_redoing_an_upstream_step_for_any_reason_redoes_downstream(tmp_path):
    calls = []

    def step(name):
        def work(resume):
            calls.append(name)
            (tmp_path / f"{name}.txt").write_text(name)
            return {}
        return work

    for round_ in range(2):
        runner, _ = _quiet_runner(tmp_path)
        runner.run("up", {}, [], [tmp_path / "up.txt"], step("up"))
        runner.run("down", {}, ["up"], [tmp_path / "down.txt"], step("down"))
        (tmp_path / "steps" / "up.json").unlink()  # same settings, but "up" will be redone
    assert calls == ["up", "down", "up", "down"]


def test_redo_clears_stale_outputs_before_running(tmp_path):
    stale = tmp_path / "cache"
    stale.mkdir()
    (stale / "old.bin").write_text("stale")
    write_stamp(tmp_path, {"name": "cache", "key": "not-this-one", "status": "done"})
    seen = []
    runner, _ = _quiet_runner(tmp_path)
    runner.run("cache", {}, [], [stale], lambda resume: seen.append(stale.exists()) or {})
    assert seen == [False]


def test_killed_step_resumes_in_place(tmp_path):
    runner, _ = _quiet_runner(tmp_path)
    def killed(resume):
        raise RuntimeError("killed mid-step")

    with pytest.raises(RuntimeError, match="killed"):
        runner.run("train", {"lr": 1}, [], [tmp_path / "ckpt"], killed)
    assert read_stamp(tmp_path, "train")["status"] == "started"
    (tmp_path / "ckpt").write_text("partial")  # what the killed run left
    seen = []
    runner, _ = _quiet_runner(tmp_path)
    runner.run("train", {"lr": 1}, [], [tmp_path / "ckpt"],
               lambda resume: seen.append((resume, (tmp_path / "ckpt").exists())) or {"ok": True})
    assert seen == [(True, True)]  # resume flag set and the partial work kept
    assert read_stamp(tmp_path, "train")["status"] == "done"


def test_unknown_upstream_and_paths_outside_are_refused(tmp_path):
    runner, _ = _quiet_runner(tmp_path / "out")
    with pytest.raises(RuntimeError, match="depends on"):
        runner.run("down", {}, ["never_ran"], [], lambda resume: {})
    with pytest.raises(ValueError, match="refusing to delete"):
        remove_paths([tmp_path / "elsewhere"], tmp_path / "out")
    with pytest.raises(ValueError, match="refusing to delete"):
        remove_paths([tmp_path / "out"], tmp_path / "out")


def test_unreadable_stamp_names_the_file(tmp_path):
    (tmp_path / "steps").mkdir()
    (tmp_path / "steps" / "world.json").write_text("{not json")
    with pytest.raises(ValueError, match="world.json"):
        read_stamp(tmp_path, "world")


def test_finite_json_makes_strict_json():
    value = finite_json({"a": float("nan"), "b": np.float32(0.5), "c": np.arange(2), "d": (np.int64(3), float("inf"))})
    assert value == {"a": None, "b": 0.5, "c": [0, 1], "d": [3, None]}
    json.dumps(value, allow_nan=False)


def _scores(epdms, pdms, ec=float("nan")):
    sub_v2 = {"no_at_fault_collisions": 1.0, "drivable_area_compliance": 0.5, "driving_direction_compliance": 0.75,
              "traffic_light_compliance": 1.0, "ego_progress": 0.25, "time_to_collision_within_bound": 0.875,
              "lane_keeping": 0.625, "history_comfort": 0.125, "two_frame_extended_comfort": ec}
    sub_v1 = {"no_at_fault_collisions": 1.0, "drivable_area_compliance": 0.5, "ego_progress": 0.3,
              "time_to_collision_within_bound": 0.875, "comfort": 0.375, "driving_direction_compliance": 0.75}
    return {"EPDMS": {"score": epdms, "subscores": sub_v2}, "PDMS": {"score": pdms, "subscores": sub_v1}}


def test_summary_rows_are_percent_with_missing_values_as_none():
    scores = {"pie": _scores(0.5, 0.625), "constant_velocity": _scores(0.25, 0.375, ec=0.5),
              "ego_status_mlp": {"EPDMS": _scores(0.1, 0.2)["EPDMS"]}, "human": _scores(0.9, 0.8)}
    rows = summary_rows(scores)
    assert [r["agent"] for r in rows] == ["pie", "constant_velocity", "ego_status_mlp", "human"]
    pie = rows[0]
    assert pie["EPDMS"] == 50.0 and pie["PDMS"] == 62.5 and pie["DAC"] == 50.0 and pie["HC"] == 12.5
    assert pie["EP"] == 25.0  # EP from the EPDMS run, not the PDMS run's 0.3
    assert pie["C"] == 37.5  # comfort only exists in the PDMS run
    assert pie["EC"] is None and rows[1]["EC"] == 50.0
    assert rows[2]["PDMS"] is None and rows[2]["C"] is None  # no PDMS run for that agent
    with pytest.raises(KeyError, match="constant_velocity"):
        summary_rows({"pie": scores["pie"]})


def test_tables_show_every_column_and_agent():
    rows = summary_rows({name: _scores(0.5, 0.5) for name in ("pie", "constant_velocity", "ego_status_mlp", "human")})
    text = text_table(rows).splitlines()
    assert [c for c, _, _ in TABLE_COLUMNS] == text[0].split()[1:]
    assert len(text) == 2 + len(rows) and "50.0" in text[2] and text[2].split()[-2] == "-"  # EC empty
    markdown = markdown_table(rows).splitlines()
    assert markdown[0].count("|") == len(TABLE_COLUMNS) + 2 and len(markdown) == 2 + len(rows)


def test_choose_picture_tokens_prefers_distinct_commands():
    tokens, labels = ["a", "b", "c", "d", "e"], [1, 1, 2, -1, 0]
    assert choose_picture_tokens(tokens, labels, 3) == ["e", "a", "c"]
    assert choose_picture_tokens(tokens, labels, 5) == ["e", "a", "c", "b", "d"]
    assert choose_picture_tokens(tokens, labels, 1) == ["e"]
    assert choose_picture_tokens(["x", "y"], [1, 1], 3) == ["x", "y"]
    with pytest.raises(ValueError, match="labels"):
        choose_picture_tokens(["x"], [], 1)


def test_submission_from_trajectories_file_round_trips(tmp_path):
    from navsim_ext.submission import read_submission

    poses = np.random.default_rng(0).normal(size=(3, 8, 3))
    path = tmp_path / "trajectories_pie.npz"
    np.savez(path, tokens=np.asarray(["t0", "t1", "t2"]), poses=poses, interval_length=0.5)
    meta = {"team_name": "T", "authors": "A", "email": "e@x", "institution": "I", "country": "C"}
    written = write_trajectories_submission(str(path), str(tmp_path / "sub.pkl"), meta)
    assert written["tokens"] == 3
    submission = read_submission(written["path"])
    assert sorted(submission.first_stage) == ["t0", "t1", "t2"]
    np.testing.assert_allclose(submission.first_stage["t1"].poses, poses[1], rtol=0, atol=1e-6)
    assert submission.metadata["country / region"] == "C"


def test_demo_defaults_and_config_validation():
    args = build_parser().parse_args([])
    assert args.out == "runs/demo" and not args.fresh and args.pie_minutes > 0
    assert 0 < args.pie_warmup_steps < args.pie_steps  # a step budget: the demo's model does not depend on the clock
    assert args.train_scenes > args.test_scenes > 0
    with pytest.raises(ValueError, match="pie-minutes"):
        PipelineConfig(out="x", pie_minutes=0)
    with pytest.raises(ValueError, match="sensor-frames"):
        PipelineConfig(out="x", sensor_frames="some")
    assert not math.isclose(PipelineConfig(out="x").pie_minutes, 0.0)


def test_pie_training_budget_overrides_compose_with_the_hydra_tree(tmp_path):
    from hydra import compose, initialize_config_module
    from hydra.utils import instantiate

    from pie_agent.pipeline_train import pie_overrides

    steps = pie_overrides("tiny", str(tmp_path / "a.npz"), 1e-3, 60.0, 4, steps=50, warmup_steps=80)
    timed = pie_overrides("tiny", str(tmp_path / "a.npz"), 1e-3, 2.5, 4)
    assert not any("max_time" in o for o in steps) and not any("max_steps" in o for o in timed)
    with pytest.raises(ValueError, match="pie-steps"):
        PipelineConfig(out="x", pie_steps=-1)
    for overrides in (steps, timed):
        with initialize_config_module(config_module="navsim_ext.configs.training", version_base=None):
            cfg = compose(config_name="default_training",
                          overrides=["agent=pie_agent_small", *[o for o in overrides if "anchor_path" not in o]])
        agent = instantiate(cfg.agent)
        result = agent.get_optimizers()
        if overrides is steps:  # step budget: per-step warm-up (clipped below the budget) + cosine
            assert cfg.trainer.params.max_steps == 50 and cfg.trainer.params.max_epochs == -1
            assert result["lr_scheduler"]["interval"] == "step" and agent._warmup_steps == 49
        else:  # wall-time budget: constant lr
            assert cfg.trainer.params.max_time == {"minutes": 2.5}
            assert isinstance(result, torch.optim.Optimizer)


def test_pie_training_precision_is_resolved_and_validated(monkeypatch):
    from pie_agent.pipeline_train import pie_overrides, training_precision

    assert training_precision("32-true") == "32-true" and training_precision("bf16-mixed") == "bf16-mixed"
    with pytest.raises(ValueError, match="fp8"):
        training_precision("fp8")
    with pytest.raises(ValueError, match="pie-precision"):
        PipelineConfig(out="x", pie_precision="half")
    # auto: bf16 only where oneDNN has bf16 kernels (emulated bf16 would be slower than float32)
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    monkeypatch.setattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", lambda: False, raising=False)
    assert training_precision("auto") == "32-true"
    monkeypatch.setattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", lambda: True, raising=False)
    assert training_precision("auto") == "bf16-mixed"
    overrides = pie_overrides("tiny", "a.npz", 1e-3, 1.0, 4, precision="auto", gradient_clip=50)
    assert {"trainer.params.precision=bf16-mixed", "trainer.params.gradient_clip_val=50.0"} <= set(overrides)
    with pytest.raises(ValueError, match="gradient-clip"):
        PipelineConfig(out="x", pie_gradient_clip=-1)


def test_results_name_the_cpu_and_its_bf16_kernels(monkeypatch, tmp_path):
    import builtins

    from pie_agent import pipeline_train

    monkeypatch.setattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", lambda: True, raising=False)
    assert pipeline_train.cpu_has_bf16_kernels() is True
    monkeypatch.setattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", lambda: False, raising=False)
    assert pipeline_train.cpu_has_bf16_kernels() is False
    cpuinfo = tmp_path / "cpuinfo"
    cpuinfo.write_text("processor\t: 0\nvendor_id\t: AuthenticAMD\nmodel name\t: AMD EPYC 9B45\nflags\t: fpu\n")
    real_open = builtins.open
    monkeypatch.setattr(builtins, "open", lambda path, *a, **k: real_open(cpuinfo if path == "/proc/cpuinfo" else path,
                                                                          *a, **k))
    assert pipeline_train.cpu_model() == "AMD EPYC 9B45"
    cpuinfo.unlink()  # unreadable: None, not an error
    assert pipeline_train.cpu_model() is None


def test_pie_ema_and_config_overrides_reach_the_hydra_tree_only_when_set(tmp_path):
    from hydra import compose, initialize_config_module
    from hydra.utils import instantiate

    from pie_agent.pipeline import agent_overrides

    plain = PipelineConfig(out=str(tmp_path), pie_steps=40, pie_warmup_steps=5)
    tuned = PipelineConfig(out=str(tmp_path), pie_steps=40, pie_warmup_steps=5, pie_ema_decay=0.99, pie_seed=7,
                           pie_config=("trajectory_cls_weight=30", "focal_gamma=1.5", "weight_decay=0.05"))
    base = agent_overrides(plain, "pie", "a.npz")
    extra = agent_overrides(tuned, "pie", "a.npz")
    assert not any("ema" in o or "cls_weight" in o or "seed" in o for o in base)  # earlier runs keep their keys
    assert extra[:len(base)] == base
    with initialize_config_module(config_module="navsim_ext.configs.training", version_base=None):
        cfg = compose(config_name="default_training",
                      overrides=["agent=pie_agent_small", *[o for o in extra if "anchor_path" not in o]])
    assert cfg.ema_decay == 0.99 and cfg.ema_start_step == 5 and cfg.seed == 7
    config = instantiate(cfg.agent).config
    assert config.trajectory_cls_weight == 30.0 and config.focal_gamma == 1.5 and config.weight_decay == 0.05
    for bad in ("trajectory_cls_weight", "no_such_field=1", "lr=1e-3"):
        with pytest.raises(ValueError, match="pie-config"):
            PipelineConfig(out="x", pie_config=(bad,))
    with pytest.raises(ValueError, match="pie-ema-decay"):
        PipelineConfig(out="x", pie_ema_decay=1.0)


def test_evaluation_agents_get_the_training_overrides(tmp_path):
    """Overrides that change the network (ground_projection) must reach the agents that load the checkpoint."""
    from pie_agent.config import PIEConfig
    from pie_agent.pipeline import pie_agent_config

    cfg = PipelineConfig(out=str(tmp_path), pie_preset="tiny",
                         pie_config=("ground_projection=true", "ground_height=0.25", "trajectory_cls_weight=30"))
    values = pie_agent_config(cfg, "a.npz", inference_start_timestep=0)
    assert values == {"preset": "tiny", "anchor_path": "a.npz", "ground_projection": True, "ground_height": 0.25,
                      "trajectory_cls_weight": 30, "inference_start_timestep": 0}
    config = PIEConfig.from_dict(dict(values, anchor_path=None))
    assert config.ground_projection and config.ground_height == 0.25 and config.inference_start_timestep == 0


def test_feature_changing_overrides_key_the_feature_step_and_others_do_not(tmp_path):
    """A frame or resolution override changes what PIE's builders write: it must key the feature step (a reused
    work folder would otherwise train on stale features); a loss weight must not."""
    from pie_agent.pipeline import feature_inputs

    cfg = PipelineConfig(out=str(tmp_path), pie_config=("trajectory_cls_weight=30", "bev_radius=64",
                                                        "ground_projection=true", "lidar_resolution=512"))
    assert feature_inputs(cfg) == ["bev_radius=64", "ground_projection=true", "lidar_resolution=512"]
    assert feature_inputs(PipelineConfig(out=str(tmp_path), pie_config=("trajectory_cls_weight=30",))) == []
