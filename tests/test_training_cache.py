"""Feature/target cache and datasets (navsim_ext.training.feature_cache / dataset / log_split), with a stub loader."""
from __future__ import annotations

import gzip
import os
import pickle
from types import SimpleNamespace

import pytest
import torch

from navsim_ext.training import feature_cache
from navsim_ext.training.dataset import CacheOnlyDataset, Dataset
from navsim_ext.training.feature_cache import (
    CorruptCacheFileError,
    dump_feature_target_to_pickle,
    load_feature_target_from_pickle,
)
from navsim_ext.training.log_split import split_log_names


class StubLoader:
    """Minimal SceneLoader: tokens t0..t{n-1}, log = 'log<i % 2>', scene value = token index."""

    def __init__(self, num_tokens=6):
        self.tokens = [f"t{i}" for i in range(num_tokens)]
        self.scene_loads = 0

    def get_scene_from_token(self, token):
        self.scene_loads += 1
        index = int(token[1:])
        metadata = SimpleNamespace(log_name=f"log{index % 2}", initial_token=token)
        agent_input = SimpleNamespace(value=float(index))
        return SimpleNamespace(scene_metadata=metadata, value=float(index), get_agent_input=lambda: agent_input)


class CountingFeatureBuilder:
    def __init__(self, name="feat"):
        self.name, self.calls = name, 0

    def get_unique_name(self):
        return self.name

    def compute_features(self, agent_input):
        self.calls += 1
        return {self.name: torch.full((3,), agent_input.value)}


class CountingTargetBuilder:
    def __init__(self, name="targ"):
        self.name, self.calls = name, 0

    def get_unique_name(self):
        return self.name

    def compute_targets(self, scene):
        self.calls += 1
        return {self.name: torch.tensor([scene.value * 2.0])}


def test_file_format_is_navsims_gzip_pickle(tmp_path):
    path = tmp_path / "builder.gz"
    data = {"a": torch.arange(4), "b": torch.ones(2, 2)}
    dump_feature_target_to_pickle(path, data)
    with gzip.open(path, "rb") as handle:  # what NAVSIM's load_feature_target_from_pickle does
        loaded = pickle.load(handle)
    assert set(loaded) == {"a", "b"} and torch.equal(loaded["a"], data["a"])
    assert os.listdir(tmp_path) == ["builder.gz"]  # no temporary file left behind


def test_killed_write_leaves_no_file_and_keeps_old_one(tmp_path, monkeypatch):
    path = tmp_path / "builder.gz"
    dump_feature_target_to_pickle(path, {"x": torch.zeros(1)})

    def dying_dump(obj, handle):
        handle.write(b"partial bytes")
        raise KeyboardInterrupt  # as if the caching run were killed mid-write

    monkeypatch.setattr(feature_cache.pickle, "dump", dying_dump)
    with pytest.raises(KeyboardInterrupt):
        dump_feature_target_to_pickle(path, {"x": torch.ones(1)})
    assert os.listdir(tmp_path) == ["builder.gz"]
    assert torch.equal(load_feature_target_from_pickle(path)["x"], torch.zeros(1))
    with pytest.raises(KeyboardInterrupt):
        dump_feature_target_to_pickle(tmp_path / "new.gz", {"x": torch.ones(1)})
    assert not (tmp_path / "new.gz").exists()


@pytest.mark.parametrize(
    "content",
    [b"not gzip at all", gzip.compress(b"\x80\x04truncated", mtime=0), gzip.compress(pickle.dumps([1, 2]), mtime=0)],
    ids=["not_gzip", "truncated_pickle", "not_a_dict"],
)
def test_corrupt_file_error_names_the_file(tmp_path, content):
    path = tmp_path / "bad.gz"
    path.write_bytes(content)
    with pytest.raises(CorruptCacheFileError, match="bad.gz"):
        load_feature_target_from_pickle(path)


def test_builder_output_must_be_a_dict(tmp_path):
    with pytest.raises(TypeError, match="dict"):
        dump_feature_target_to_pickle(tmp_path / "x.gz", torch.zeros(2))


def test_dataset_layout_values_and_full_reuse(tmp_path):
    loader, feat, targ = StubLoader(), CountingFeatureBuilder(), CountingTargetBuilder()
    dataset = Dataset(loader, [feat], [targ], cache_path=str(tmp_path), show_progress=False)
    assert (feat.calls, targ.calls, dataset.num_computed_tokens) == (6, 6, 6)
    for index, token in enumerate(loader.tokens):
        token_dir = tmp_path / f"log{index % 2}" / token
        assert sorted(os.listdir(token_dir)) == ["feat.gz", "targ.gz"]
    features, targets = dataset[3]
    assert torch.equal(features["feat"], torch.full((3,), 3.0)) and torch.equal(targets["targ"], torch.tensor([6.0]))

    feat2, targ2, loader2 = CountingFeatureBuilder(), CountingTargetBuilder(), StubLoader()
    again = Dataset(loader2, [feat2], [targ2], cache_path=str(tmp_path), show_progress=False)
    assert (feat2.calls, targ2.calls, loader2.scene_loads, again.num_computed_tokens, again.num_reused_tokens) == (0, 0, 0, 0, 6)
    assert torch.equal(again[5][0]["feat"], torch.full((3,), 5.0))


def test_only_missing_builder_files_are_computed(tmp_path):
    Dataset(StubLoader(), [CountingFeatureBuilder()], [CountingTargetBuilder()], cache_path=str(tmp_path), show_progress=False)
    os.remove(tmp_path / "log0" / "t2" / "targ.gz")
    extra, feat, targ = CountingTargetBuilder("extra"), CountingFeatureBuilder(), CountingTargetBuilder()
    dataset = Dataset(StubLoader(), [feat], [targ, extra], cache_path=str(tmp_path), show_progress=False)
    assert (feat.calls, targ.calls, extra.calls) == (0, 1, 6)
    assert torch.equal(dataset[2][1]["targ"], torch.tensor([4.0]))

    forced = CountingFeatureBuilder()
    Dataset(StubLoader(), [forced], [CountingTargetBuilder()], cache_path=str(tmp_path), force_cache_computation=True,
            show_progress=False)
    assert forced.calls == 6


def test_dataset_recomputes_a_corrupt_file(tmp_path):
    Dataset(StubLoader(), [CountingFeatureBuilder()], [CountingTargetBuilder()], cache_path=str(tmp_path), show_progress=False)
    (tmp_path / "log1" / "t1" / "feat.gz").write_bytes(b"garbage")
    dataset = Dataset(StubLoader(), [CountingFeatureBuilder()], [CountingTargetBuilder()], cache_path=str(tmp_path),
                      show_progress=False)
    assert torch.equal(dataset[1][0]["feat"], torch.full((3,), 1.0))
    assert torch.equal(load_feature_target_from_pickle(tmp_path / "log1" / "t1" / "feat.gz")["feat"], torch.full((3,), 1.0))


def test_dataset_without_cache_computes_on_the_fly():
    feat = CountingFeatureBuilder()
    dataset = Dataset(StubLoader(3), [feat], [CountingTargetBuilder()], cache_path=None)
    assert feat.calls == 0 and len(dataset) == 3
    assert torch.equal(dataset[2][1]["targ"], torch.tensor([4.0])) and feat.calls == 1


def test_duplicate_builder_names_rejected(tmp_path):
    with pytest.raises(ValueError, match="feat"):
        Dataset(StubLoader(), [CountingFeatureBuilder()], [CountingTargetBuilder("feat")], cache_path=str(tmp_path))


def test_cache_only_dataset(tmp_path):
    Dataset(StubLoader(), [CountingFeatureBuilder()], [CountingTargetBuilder()], cache_path=str(tmp_path), show_progress=False)
    os.remove(tmp_path / "log0" / "t4" / "feat.gz")  # incomplete folder: skipped
    everything = CacheOnlyDataset(str(tmp_path), [CountingFeatureBuilder()], [CountingTargetBuilder()], show_progress=False)
    assert everything.tokens == ["t0", "t2", "t1", "t3", "t5"]  # sorted by log, then token
    only_log1 = CacheOnlyDataset(str(tmp_path), [CountingFeatureBuilder()], [CountingTargetBuilder()],
                                 log_names=["log1", "missing_log"], show_progress=False)
    assert only_log1.tokens == ["t1", "t3", "t5"] and only_log1.log_names == ["log1"]
    assert torch.equal(only_log1[1][1]["targ"], torch.tensor([6.0]))
    (tmp_path / "log1" / "t3" / "targ.gz").write_bytes(b"garbage")
    with pytest.raises(CorruptCacheFileError, match="t3"):
        only_log1[1]
    with pytest.raises(FileNotFoundError, match="nowhere"):
        CacheOnlyDataset(str(tmp_path / "nowhere"), [], [])


def test_split_log_names():
    logs = [f"log{i:03d}" for i in range(200)]
    train, val = split_log_names(logs, val_fraction=0.1)
    assert 5 <= len(val) <= 40 and not set(train) & set(val) and sorted(train + val) == logs
    assert split_log_names(list(reversed(logs)), val_fraction=0.1) == (train, val)  # order independent
    _, val_more = split_log_names(logs + ["extra_log"], val_fraction=0.1)
    assert set(val_more) - {"extra_log"} == set(val)  # adding a log moves no other log
    assert split_log_names(["only"], val_fraction=0.5) == (["only"], [])
    two_train, two_val = split_log_names(["a", "b"], val_fraction=0.1)
    assert len(two_train) == 1 and len(two_val) == 1
    assert split_log_names(logs, train_logs=["log001", "nope"], val_logs=["log002"]) == (["log001"], ["log002"])
    assert split_log_names(logs[:3], val_logs=["log000"]) == (["log001", "log002"], ["log000"])
    assert split_log_names(logs[:3], train_logs=["log000"]) == (["log000"], ["log001", "log002"])
    assert split_log_names(logs[:3], val_fraction=0.0) == (logs[:3], [])
    with pytest.raises(ValueError):
        split_log_names(logs, val_fraction=1.0)
