"""bench/training_step_profile.py on the tiny preset: every recipe is stepped, timed by phase and block, profiled
and its cache files read back; the overrides reach the network (the extra inputs appear); bad flags are refused."""
from __future__ import annotations

import json

import pytest

from tests._bench_helpers import bench_module


def test_profile_times_each_recipe_in_both_precisions(tmp_path):
    bench = bench_module("training_step_profile")
    out = tmp_path / "profile.json"
    report = bench.main(["--preset", "tiny", "--scenes", "2", "--batch", "2", "--warmup", "0", "--steps", "2",
                         "--image-size", "128x72", "--compare", "--precision", "both", "--name", "gp",
                         "--config", "ground_projection=true", "--config", "earlier_lidar_input=2",
                         "--top-ops", "0", "--out", str(out)])
    assert json.loads(out.read_text()) == json.loads(json.dumps(report))
    assert list(report["recipes"]) == ["tiny", "tiny_bf16", "gp", "gp_bf16"]
    for name, recipe in report["recipes"].items():
        assert recipe["bf16_autocast"] == name.endswith("_bf16")
        assert len(recipe["step_ms"]) == 2
        phases = recipe["phases_ms_median"]
        # the step is timed around its four phases, so it is at least their sum (medians of two samples each)
        assert phases["step"] > 0 and all(phases[p] >= 0 for p in ("forward", "loss", "backward", "optimiser"))
        assert "backbone" in recipe["forward_blocks_ms"] and "trajectory_head" in recipe["forward_blocks_ms"]
        assert recipe["forward_blocks_ms"]["backbone"] <= phases["forward"] * 2  # mean of 2 within 2x the median
        assert recipe["top_ops_self_cpu_ms"] == {}  # --top-ops 0: no profiled step
        loading = recipe["data_loading"]
        assert 0 < loading["cache_bytes_per_sample"] < loading["raw_bytes_per_sample"]  # gzip compresses
    plain, lifted = report["recipes"]["tiny"], report["recipes"]["gp"]
    assert plain["overrides"] == {} and lifted["overrides"] == {"ground_projection": True, "earlier_lidar_input": 2}
    assert "ground_feature" not in plain["input_shapes"] and "previous_lidar_feature" not in plain["input_shapes"]
    assert lifted["input_shapes"]["ground_feature"][0] == 2 and "previous_lidar_feature" in lifted["input_shapes"]
    assert lifted["parameters"] > plain["parameters"]  # the first LiDAR convolution takes the extra channels
    assert report["preset"] == "tiny" and report["batch"] == 2


def test_top_operators_of_one_profiled_step(tmp_path):
    bench = bench_module("training_step_profile")
    report = bench.main(["--preset", "tiny", "--scenes", "1", "--batch", "1", "--warmup", "0", "--steps", "1",
                         "--image-size", "128x72", "--top-ops", "4", "--out", str(tmp_path / "p.json")])
    ops = report["recipes"]["recipe"]["top_ops_self_cpu_ms"]
    assert len(ops) == 4 and list(ops.values()) == sorted(ops.values(), reverse=True)
    assert all(isinstance(name, str) and name for name in ops) and sum(ops.values()) > 0


def test_bad_flags_are_refused(tmp_path):
    bench = bench_module("training_step_profile")
    with pytest.raises(ValueError, match="not_a_field"):
        bench.parse_overrides(["not_a_field=1"])
    with pytest.raises(ValueError, match="FIELD=VALUE"):
        bench.parse_overrides(["ground_projection"])
    assert bench.parse_overrides(["lidar_height_bands=[0.2,2.5,100]"]) == {"lidar_height_bands": [0.2, 2.5, 100]}
    with pytest.raises(ValueError, match="needs at least as many --scenes"):
        bench.main(["--preset", "tiny", "--scenes", "2", "--batch", "3", "--out", str(tmp_path / "x.json")])
    with pytest.raises(ValueError, match="--top-ops"):
        bench.main(["--top-ops", "-1", "--out", str(tmp_path / "x.json")])
