"""The generated dataset: the NAVSIM-style loader reads it unchanged; splits, tokens, timing, commands."""
from __future__ import annotations

import os
import pickle
import re
from pathlib import Path

import numpy as np
import pytest
import yaml

from _synthetic_helpers import small_dataset
from navsim_ext.common import SceneFilter, SceneLoader, SensorConfig
from navsim_ext.common.map_api import clear_map_cache
from navsim_ext.maps import VectorMapAPI, driving_command, load_vector_map, route_centerline


@pytest.fixture(scope="module")
def data():
    return small_dataset()


def _logs(cfg):
    root = Path(cfg.out_dir) / "navsim_logs" / cfg.split_name
    return {p.stem: pickle.load(open(p, "rb")) for p in sorted(root.glob("*.pkl"))}


def test_loader_reads_scenes_with_sensors_and_map(data, monkeypatch):
    cfg, rows = data
    monkeypatch.setenv("NUPLAN_MAPS_ROOT", os.path.join(cfg.out_dir, "maps"))
    clear_map_cache()
    loader = SceneLoader(Path(cfg.out_dir) / "navsim_logs" / cfg.split_name,
                         Path(cfg.out_dir) / "sensor_blobs" / cfg.split_name, SceneFilter(),
                         sensor_config=SensorConfig.build_all_sensors(include=[3]))
    assert sorted(loader.tokens) == sorted(r["token"] for r in rows)
    scene = loader.get_scene_from_token(rows[0]["token"])
    assert isinstance(scene.map_api, VectorMapAPI) and scene.map_api.map_name == rows[0]["map_location"]
    assert len(scene.frames) == 14
    assert scene.get_future_trajectory().poses.shape == (10, 3)
    agent_input = loader.get_agent_input_from_token(rows[0]["token"])
    cam = agent_input.cameras[-1].cam_f0
    assert cam.image.shape == (cfg.image_size[1], cfg.image_size[0], 3) and cam.image.dtype == np.uint8
    assert agent_input.cameras[-1].cam_b0.image is not None
    lidar = agent_input.lidars[-1].lidar_pc
    assert lidar.shape[0] == 6 and lidar.shape[1] > 500 and lidar.dtype == np.float32
    np.testing.assert_allclose(agent_input.ego_statuses[-1].ego_pose, 0.0, atol=1e-5)
    clear_map_cache()


def test_frames_tokens_timestamps(data):
    cfg, _ = data
    tokens = set()
    for log_name, frames in _logs(cfg).items():
        ts = [f["timestamp"] for f in frames]
        assert all(b - a == 500_000 for a, b in zip(ts[:-1], ts[1:]))
        assert 1.6e15 < ts[0] < 2.0e15  # µs since 1970, in the 2020s
        for f in frames:
            assert re.fullmatch(r"[0-9a-f]{16}", f["token"])
            assert f["log_name"] == log_name and f["roadblock_ids"]
            assert f["driving_command"].sum() == 1
            assert f["anns"]["gt_boxes"].shape == (len(f["anns"]["track_tokens"]), 7)
            tokens.add(f["token"])
        assert frames[0]["sample_prev"] is None and frames[1]["sample_prev"] == frames[0]["token"]
    assert len(tokens) == sum(len(v) for v in _logs(cfg).values())


def test_split_files_are_scene_filters_over_the_logs(data):
    cfg, rows = data
    logs = set(_logs(cfg))
    splits = {}
    for name in ("synthetic_train", "synthetic_test", "synthetic_mini", "synthetic_all"):
        with open(os.path.join(cfg.out_dir, "splits", name + ".yaml")) as f:
            splits[name] = yaml.safe_load(f)
        fields = {k: v for k, v in splits[name].items() if not k.startswith("_")}
        SceneFilter(**fields)  # a valid filter
        assert set(fields["log_names"]) <= logs
    assert set(splits["synthetic_train"]["log_names"]).isdisjoint(splits["synthetic_test"]["log_names"])
    assert set(splits["synthetic_all"]["log_names"]) == logs
    assert set(splits["synthetic_mini"]["log_names"]) <= set(splits["synthetic_test"]["log_names"])


def test_driving_command_matches_the_route_centerline(data):
    """Recompute the command from the map route (NAVSIM's rule) for scenes without a lane change."""
    cfg, rows = data
    maneuver = {r["log_name"]: r["ego_maneuver"] for r in rows}
    agree = total = 0
    for log_name, frames in _logs(cfg).items():
        if maneuver[log_name]:
            continue
        api = load_vector_map(os.path.join(cfg.out_dir, "maps"), frames[0]["map_location"])
        for f in frames:
            xy = f["ego2global_translation"][:2]
            line = route_centerline(api, f["roadblock_ids"], start_xy=xy)
            agree += int(np.array_equal(driving_command(line, xy), f["driving_command"]))
            total += 1
    assert total > 0 and agree >= 0.95 * total


def test_metadata_summary_lists_shares(data):
    cfg, rows = data
    import json

    with open(os.path.join(cfg.out_dir, "metadata", "summary.json")) as f:
        summary = json.load(f)
    assert summary["num_scenes"] == len(rows) == 6
    for key in ("lead_brakes_or_red_light", "blocked_lane", "crossing_pedestrian", "turn_left", "turn_right"):
        assert 0.0 <= summary["shares"][key] <= 1.0


def test_exact_test_log_count_split_is_order_independent():
    from types import SimpleNamespace

    from navsim_ext.synthetic.splits import assign_splits

    rows = [{"log_name": f"log-{i:04d}", "map_location": "town"} for i in range(230)]
    cfg = SimpleNamespace(test_maps=(), test_fraction=0.13, test_logs=30)
    assign_splits(cfg, rows)
    test = {r["log_name"] for r in rows if r["split"] == "test"}
    assert len(test) == 30 and sum(r["split"] == "train" for r in rows) == 200
    shuffled = [dict(r) for r in reversed(rows)]
    assign_splits(cfg, shuffled)
    assert {r["log_name"] for r in shuffled if r["split"] == "test"} == test
    # without test_logs the per-log hash rule stands; its count only approximates the fraction
    fraction = SimpleNamespace(test_maps=(), test_fraction=0.13, test_logs=None)
    assign_splits(fraction, rows)
    assert 0 < sum(r["split"] == "test" for r in rows) < 230
    with pytest.raises(ValueError, match="test_logs=231"):
        assign_splits(SimpleNamespace(test_maps=(), test_fraction=0.1, test_logs=231), rows)


def test_synthetic_cli_rejects_more_test_logs_than_logs(tmp_path):
    from navsim_ext.cli.synthetic import build_parser, config_from_args

    ok = config_from_args(build_parser().parse_args(["--out", str(tmp_path), "--scenes", "6", "--test-logs", "2"]))
    assert ok.test_logs == 2 and ok.num_logs == 6
    args = build_parser().parse_args(["--out", str(tmp_path), "--scenes", "6", "--scenes-per-log", "2",
                                      "--test-logs", "4"])
    with pytest.raises(SystemExit, match=r"--test-logs must be in \[0, 3\]"):
        config_from_args(args)
