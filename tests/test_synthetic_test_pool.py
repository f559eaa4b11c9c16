"""``test_pool``: a bigger world of the same seed keeps a smaller one's test split and training logs (the
data-scaling probe of bench/learning.py ``--test-pool``)."""
from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import pytest
import yaml

from navsim_ext.synthetic.generator import GeneratorConfig, generate
from navsim_ext.synthetic.splits import assign_splits
from pie_agent import pipeline
from pie_agent.pipeline import PipelineConfig


def _rows(n):
    return [{"log_name": f"log-{i:04d}", "log_index": i, "map_location": "town"} for i in range(n)]


def _split(rows, name):
    return {r["log_name"] for r in rows if r["split"] == name}


def test_pool_keeps_the_smaller_worlds_split():
    small, big = _rows(120), _rows(400)
    assign_splits(SimpleNamespace(test_maps=(), test_fraction=0.1, test_logs=20), small)
    assign_splits(SimpleNamespace(test_maps=(), test_fraction=0.1, test_logs=20, test_pool=120), big)
    assert _split(big, "test") == _split(small, "test") and len(_split(big, "test")) == 20
    assert _split(small, "train") < _split(big, "train") and len(_split(big, "train")) == 380
    unpooled = _rows(400)
    assign_splits(SimpleNamespace(test_maps=(), test_fraction=0.1, test_logs=20), unpooled)
    assert _split(unpooled, "test") != _split(small, "test")  # without the pool the bigger world's test set moves
    with pytest.raises(ValueError, match="among the first 10"):
        assign_splits(SimpleNamespace(test_maps=(), test_fraction=0.1, test_logs=20, test_pool=10), _rows(40))
    with pytest.raises(ValueError, match="no log_index"):
        assign_splits(SimpleNamespace(test_maps=(), test_fraction=0.1, test_logs=2, test_pool=10),
                      [{"log_name": "a", "map_location": "town"}])


def test_generator_refuses_a_pool_it_cannot_honour(tmp_path):
    for bad in ({"test_pool": 5}, {"test_pool": 1, "test_logs": 2}, {"test_pool": 9, "test_logs": 2},
                {"test_pool": 5, "test_logs": 2, "test_maps": ("town_a",)}):
        with pytest.raises(ValueError, match="test_pool"):
            GeneratorConfig(out_dir=str(tmp_path), num_scenes=8, **bad)


def test_bigger_generated_world_keeps_test_tokens_and_log_files(tmp_path):
    def world(name, scenes, **split):
        cfg = GeneratorConfig(out_dir=str(tmp_path / name), num_scenes=scenes, seed=3, cameras=False, lidar=False,
                              test_logs=2, **split)
        rows = generate(cfg, workers=1, progress=False)
        return Path(cfg.out_dir), {r["token"]: r["split"] for r in rows}

    small_root, small = world("small", 6)
    big_root, big = world("big", 10, test_pool=6)
    assert {t for t, s in big.items() if s == "test"} == {t for t, s in small.items() if s == "test"}
    assert {t for t, s in small.items() if s == "train"} < {t for t, s in big.items() if s == "train"}
    for path in (small_root / "navsim_logs" / "synthetic").glob("*.pkl"):  # the shared logs are the same bytes
        assert path.read_bytes() == (big_root / "navsim_logs" / "synthetic" / path.name).read_bytes()
    test_yaml = [yaml.safe_load((root / "splits" / "synthetic_test.yaml").read_text())["log_names"]
                 for root in (small_root, big_root)]
    assert test_yaml[0] == test_yaml[1] and len(test_yaml[0]) == 2


def test_pipeline_passes_the_pool_and_keys_the_world_with_it(tmp_path, monkeypatch):
    with pytest.raises(ValueError, match="--test-pool 200"):
        PipelineConfig(out=str(tmp_path), train_scenes=2000, test_scenes=300, test_pool=200)
    with pytest.raises(ValueError, match="--test-maps"):
        PipelineConfig(out=str(tmp_path), train_scenes=20, test_scenes=3, test_pool=10, test_maps="town_a")
    plain = PipelineConfig(out=str(tmp_path), train_scenes=20, test_scenes=3)
    pooled = PipelineConfig(out=str(tmp_path), train_scenes=20, test_scenes=3, test_pool=10)
    assert "test_pool" not in plain.world_settings()  # worlds written before the option keep their step key
    assert pooled.world_settings() == {**plain.world_settings(), "test_pool": 10}
    seen = []

    def fake_generate(cfg, workers, progress):
        seen.append(cfg)
        (Path(cfg.out_dir) / "metadata").mkdir(parents=True)
        (Path(cfg.out_dir) / "metadata" / "summary.json").write_text('{"num_scenes": 23, "num_logs": 23}')

    monkeypatch.setattr("navsim_ext.synthetic.generator.generate", fake_generate)
    assert pipeline.generate_world(pooled)["scenes"] == 23
    assert seen[0].test_pool == 10 and seen[0].test_logs == 3 and seen[0].num_scenes == 23


def test_synthetic_cli_checks_the_pool(tmp_path):
    from navsim_ext.cli.synthetic import build_parser, config_from_args

    ok = config_from_args(build_parser().parse_args(["--out", str(tmp_path), "--scenes", "8", "--test-logs", "2",
                                                     "--test-pool", "6"]))
    assert ok.test_pool == 6
    with pytest.raises(SystemExit, match="--test-pool must be in"):
        config_from_args(build_parser().parse_args(["--out", str(tmp_path), "--scenes", "8", "--test-logs", "2",
                                                    "--test-pool", "9"]))
