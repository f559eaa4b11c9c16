"""Restricted reader for official metric caches: every reference pickle loads without navsim/nuplan; malicious
pickles are refused before anything runs; our own format round-trips; NAVSIM's cache loader layout."""
from __future__ import annotations

import glob
import lzma
import os
import pickle

import numpy as np
import pytest

from navsim_ext.pdm import MetricCacheLoader, UnsafePickleError, load_metric_cache, pdm_score, save_metric_cache
from navsim_ext.pdm.cache import OWN_FORMAT
from navsim_ext.pdm.official_reader import load_official_metric_cache
from tests._pdm_helpers import devkits_unimportable, expected, reference_dir


def _cache_files(shared_dir, version):
    files = sorted(glob.glob(os.path.join(reference_dir(shared_dir), version, "metric_cache", "*", "unknown", "*",
                                          "metric_cache.pkl")))
    assert len(files) == 34, f"expected 34 {version} caches, found {len(files)}"
    return files


@pytest.mark.parametrize("version,frames", [("v2", 41), ("v1", 51)])
def test_every_reference_cache_loads_without_devkits(shared_dir, version, frames):
    scenes = expected(shared_dir, version)["scenes"]
    with devkits_unimportable():
        for path in _cache_files(shared_dir, version):
            cache = load_metric_cache(path)
            token = path.split(os.sep)[-2]
            assert cache.token == token and cache.version == version
            assert cache.num_frames == frames
            assert cache.ego_state.shape == (11,) and np.all(np.isfinite(cache.ego_state))
            assert cache.reference_poses.shape == (51, 3)
            if version == "v2":
                scene = scenes[token]
                assert cache.scene_type == scene["scene_type"]
                assert (cache.human_poses is None) == (scene["scene_type"] == 1)
                assert cache.t0_us == round(scene["start_time_s"] * 1e6)
                assert cache.past_human_states.shape == (4, 11)
                # red lights only ever come from on-route lane connectors of the drivable map
                for red in cache.red_light_tokens:
                    assert red.startswith("red_light_") and red[len("red_light_"):] in cache.route_lane_ids
            else:
                assert len(cache.red_light_tokens) == 0 and cache.past_human_states is None
            assert set(np.unique(cache.map_types)) <= {0, 1, 11, 15, 17}


def test_official_row0_state_matches_simulated_state0(shared_dir):
    """The converted initial ego state is what the official simulator starts from (row 0 of simulated_states)."""
    scenes = expected(shared_dir, "v2")["scenes"]
    for token, scene in list(scenes.items())[:10]:
        cache = load_metric_cache(os.path.join(reference_dir(shared_dir), "v2", scene["cache_file"]))
        np.testing.assert_array_equal(cache.ego_state, np.array(scene["candidates"][0]["simulated_states"][0]))


class _Evil:
    """An arbitrary class: its global must be refused."""

    def __init__(self):
        self.payload = 1


class _SystemCall:
    def __init__(self, command):
        self.command = command

    def __reduce__(self):
        return os.system, (self.command,)


class _EvalCall:
    def __init__(self, source):
        self.source = source

    def __reduce__(self):
        return eval, (self.source,)


def _write(path, obj, compress=True):
    data = pickle.dumps(obj, protocol=5)
    with open(path, "wb") as handle:
        handle.write(lzma.compress(data, preset=0) if compress else data)
    return str(path)


@pytest.mark.parametrize("compress", [True, False])
def test_os_system_is_refused_and_never_runs(tmp_path, compress):
    marker = tmp_path / "pwned"
    path = _write(tmp_path / "metric_cache.pkl", {"format": OWN_FORMAT, "x": _SystemCall(f"touch {marker}")}, compress)
    with pytest.raises(UnsafePickleError) as info:
        load_metric_cache(path)
    assert "system" in str(info.value) and path in str(info.value)
    assert not marker.exists()


def test_eval_is_refused_and_never_runs(tmp_path):
    marker = tmp_path / "pwned_eval"
    path = _write(tmp_path / "metric_cache.pkl", [1, 2, _EvalCall(f"open({str(marker)!r}, 'w')")])
    with pytest.raises(UnsafePickleError, match="builtins.eval"):
        load_official_metric_cache(path)
    assert not marker.exists()


def test_arbitrary_class_is_refused(tmp_path):
    path = _write(tmp_path / "metric_cache.pkl", _Evil())
    with pytest.raises(UnsafePickleError, match="_Evil"):
        load_metric_cache(path)


def test_refused_global_after_legitimate_content(tmp_path):
    """Allowed numpy content earlier in the stream does not let a later callable through."""
    marker = tmp_path / "pwned_nested"
    payload = {"format": OWN_FORMAT, "schema_version": 1, "ego_state": np.zeros(11),
               "centerline": _SystemCall(f"touch {marker}")}
    path = _write(tmp_path / "metric_cache.pkl", payload)
    with pytest.raises(UnsafePickleError, match="system"):
        load_metric_cache(path)
    assert not marker.exists()


def test_not_a_pickle_and_missing_file(tmp_path):
    bad = tmp_path / "metric_cache.pkl"
    bad.write_bytes(lzma.compress(b"not a pickle at all"))
    with pytest.raises(pickle.UnpicklingError, match="metric_cache.pkl"):
        load_metric_cache(str(bad))
    with pytest.raises(FileNotFoundError):
        load_metric_cache(str(tmp_path / "missing.pkl"))


def test_own_format_round_trip_scores_identically(shared_dir, tmp_path):
    scene_token, scene = next(iter(expected(shared_dir, "v2")["scenes"].items()))
    cache = load_metric_cache(os.path.join(reference_dir(shared_dir), "v2", scene["cache_file"]))
    out = tmp_path / "own.pkl"
    save_metric_cache(cache, out)
    with devkits_unimportable():
        again = load_metric_cache(out)
    assert again.token == scene_token and again.version == "v2"
    np.testing.assert_array_equal(again.object_corners, cache.object_corners)
    assert [p.equals_exact(q, 0.0) for p, q in zip(again.map_polygons, cache.map_polygons)] == [True] * len(
        cache.map_polygons)
    poses = np.array(scene["candidates"][2]["poses"])
    a, b = pdm_score(cache, poses), pdm_score(again, poses)
    assert a["pdm_score"] == b["pdm_score"] and a["ego_progress"] == b["ego_progress"]


def test_metric_cache_loader_reads_navsim_layout(shared_dir):
    loader = MetricCacheLoader(os.path.join(reference_dir(shared_dir), "v2", "metric_cache"))
    assert len(loader) == 34 and set(loader.tokens) == set(expected(shared_dir, "v2")["scenes"])
    token = loader.tokens[3]
    assert loader.get_from_token(token).token == token
    with pytest.raises(KeyError, match="not-a-token"):
        loader.get_from_token("not-a-token")


def test_malformed_caches_raise_naming_the_source(shared_dir, tmp_path):
    import dataclasses

    from navsim_ext.pdm.official_convert import CacheFormatError

    path = _cache_files(shared_dir, "v2")[0]
    cache = load_metric_cache(path)
    with pytest.raises(CacheFormatError, match="ego_state"):
        dataclasses.replace(cache, ego_state=np.zeros(7)).validate()
    with pytest.raises(CacheFormatError, match="frames"):
        dataclasses.replace(cache, object_present=cache.object_present[:30], object_corners=cache.object_corners[:30],
                            red_light_active=cache.red_light_active[:30]).validate()
    own = tmp_path / "own.pkl"
    save_metric_cache(cache, own)
    payload = pickle.loads(lzma.decompress(own.read_bytes()))
    del payload["centerline"]
    own.write_bytes(lzma.compress(pickle.dumps(payload, protocol=4)))
    with pytest.raises(CacheFormatError, match="centerline") as info:
        load_metric_cache(own)
    assert str(own) in str(info.value)
