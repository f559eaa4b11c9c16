"""Metric caches from scenes + vector map: NAVSIM layout, content, determinism, resume."""
from __future__ import annotations

import glob
import os

import numpy as np
import pytest

from _eval_helpers import world_fixture
from navsim_ext.common import SensorConfig
from navsim_ext.evaluation.sources import _scene_loader
from navsim_ext.pdm import MetricCacheLoader, load_metric_cache, pdm_score
from navsim_ext.pdm.caching import build_metric_cache, cache_split


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    yield from world_fixture(tmp_path_factory)


def _files(root):
    return sorted(glob.glob(os.path.join(root, "*", "unknown", "*", "metric_cache.pkl")))


def test_layout_index_and_content(world):
    root = world["metric_cache"]
    files = _files(root)
    tokens = [t for ts in world["tokens_per_log"].values() for t in ts]
    assert len(files) == len(tokens) and world["caching"]["failed"] == {}
    loader = MetricCacheLoader(root)
    assert sorted(loader.tokens) == sorted(tokens)
    scene_loader = _scene_loader(world["split"].navsim_log_path, None, world["split"].filter_for(),
                                 SensorConfig.build_no_sensors())
    token = tokens[3]
    cache, scene = loader.get_from_token(token), scene_loader.get_scene_from_token(token)
    now = scene.frames[scene.scene_metadata.num_history_frames - 1]
    assert cache.version == "v2" and cache.token == token and cache.scene_type == 0
    np.testing.assert_allclose(cache.ego_state[:3], now.ego_status.ego_pose)
    np.testing.assert_allclose(cache.human_poses, scene.get_future_trajectory(8).poses)
    assert cache.object_present.shape[0] == 41 and cache.red_light_active.shape[0] == 41
    assert cache.past_human_states.shape == (4, 11)
    # the PDM-Closed reference starts at the ego (projected on its path) and drives forward for 5 s
    assert len(cache.reference_poses) == 51
    assert np.linalg.norm(cache.reference_poses[0, :2] - cache.ego_state[:2]) < 1.5
    forward = np.cos(cache.ego_state[2]) * (cache.reference_poses[-1, 0] - cache.ego_state[0]) + \
        np.sin(cache.ego_state[2]) * (cache.reference_poses[-1, 1] - cache.ego_state[1])
    assert forward >= 0.0
    # red lights only on route lane connectors, with NAVSIM's token names; drivable map has the NAVSIM layer types
    route = set(cache.route_lane_ids)
    assert all(t.startswith("red_light_") and t[len("red_light_"):] in route for t in cache.red_light_tokens)
    assert set(np.unique(cache.map_types)) <= {0, 1, 11, 15, 17}
    assert 17 in set(cache.map_types) and 0 in set(cache.map_types)
    # the human trajectory of its own scene is scored as a (near) perfect driver
    assert pdm_score(cache, cache.human_poses)["no_at_fault_collisions"] == 1.0


def test_built_twice_identical_and_resume_keeps_valid(world, tmp_path):
    a, b = str(tmp_path / "a"), str(tmp_path / "b")
    cache_split(world["split"], a, worker="sequential", show_progress=False)
    cache_split(world["split"], b, worker="sequential", show_progress=False)
    files_a, files_b = _files(a), _files(b)
    assert [os.path.relpath(f, a) for f in files_a] == [os.path.relpath(f, b) for f in files_b]
    for fa, fb in zip(files_a, files_b):
        with open(fa, "rb") as ha, open(fb, "rb") as hb:
            assert ha.read() == hb.read(), fa
    # resume: valid caches are kept untouched, a corrupted one is rebuilt identically
    stamps = {f: os.stat(f).st_mtime_ns for f in files_a}
    with open(files_a[0], "wb") as handle:
        handle.write(b"torn")
    summary = cache_split(world["split"], a, worker="sequential", show_progress=False)
    assert summary["built"] == 1 and summary["kept"] == len(files_a) - 1
    assert all(os.stat(f).st_mtime_ns == stamps[f] for f in files_a[1:])
    with open(files_a[0], "rb") as ha, open(files_b[0], "rb") as hb:
        assert ha.read() == hb.read()


def test_scene_without_map_is_reported(world):
    scene_loader = _scene_loader(world["split"].navsim_log_path, None, world["split"].filter_for(),
                                 SensorConfig.build_no_sensors())
    scene = scene_loader.get_scene_from_token(scene_loader.tokens[0])
    scene.map_api = None
    with pytest.raises(ValueError, match=scene_loader.tokens[0]):
        build_metric_cache(scene)
    assert load_metric_cache(_files(world["metric_cache"])[0]).token in scene_loader.tokens


def test_a_map_that_is_not_ours_is_refused_by_name(world):
    scene_loader = _scene_loader(world["split"].navsim_log_path, None, world["split"].filter_for(),
                                 SensorConfig.build_no_sensors())
    scene = scene_loader.get_scene_from_token(scene_loader.tokens[0])
    scene.map_api = type("NuPlanMap", (), {})()  # what a scene of navsim's loader carries on nuPlan's GPKG maps
    with pytest.raises(ValueError, match="is a NuPlanMap; our metric caching reads our vector maps"):
        build_metric_cache(scene)


def test_resume_rebuilds_caches_of_changed_logs(world, tmp_path):
    """A cache whose scene changed since (regenerated logs) is not kept: its t0 / ego pose no longer match."""
    import pickle

    log = sorted(world["tokens_per_log"])[0]
    logs = os.path.join(str(tmp_path), "navsim_logs")
    os.makedirs(logs)
    source = os.path.join(world["split"].navsim_log_path, f"{log}.pkl")
    with open(source, "rb") as handle:
        frames = pickle.load(handle)
    with open(os.path.join(logs, f"{log}.pkl"), "wb") as handle:
        pickle.dump(frames, handle)
    from navsim_ext.evaluation import SceneSplit

    split = SceneSplit(logs, dict(world["split"].scene_filter))
    root = str(tmp_path / "cache")
    first = cache_split(split, root, worker="sequential", show_progress=False)
    for frame in frames:  # the "regenerated" log: every pose moved by 1 m
        frame["ego2global_translation"] = frame["ego2global_translation"] + np.array([1.0, 0.0, 0.0])
    with open(os.path.join(logs, f"{log}.pkl"), "wb") as handle:
        pickle.dump(frames, handle)
    second = cache_split(split, root, worker="sequential", show_progress=False)
    assert first["built"] == second["built"] == 15 and second["kept"] == 0
