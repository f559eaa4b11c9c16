"""bench/reranker_ceilings.py: the privileged worlds it scores candidates in, on hand-built scenes."""
from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np

from tests._pdm_helpers import make_scene

ROOT = Path(__file__).resolve().parents[1]


def _bench():
    spec = importlib.util.spec_from_file_location("reranker_ceilings", ROOT / "bench" / "reranker_ceilings.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _scene():
    t = np.arange(41) * 0.1
    lead = {"xs": 20.0 + 8.0 * t, "ys": np.zeros(41), "heading": 0.0, "length": 4.0, "width": 2.0, "speed": 8.0}
    late = {"xs": np.full(41, 60.0), "ys": np.zeros(41), "heading": 0.0, "length": 4.0, "width": 2.0,
            "frames": range(10, 41)}  # appears after 1 s: no perception of now can know it
    return make_scene([lead, late])


def test_frozen_worlds_keep_the_current_objects_and_move_them_by_each_hypothesis():
    bench = _bench()
    cache = _scene()
    centre = lambda world, frame: world.object_corners[frame, 0].mean(axis=0)  # noqa: E731
    cv, brake, static = (bench.frozen_world(cache, bench.WORLDS[name]) for name in ("cv", "brake", "static"))
    for world in (cv, brake, static):
        assert world.object_present[:, 0].all() and not world.object_present[:, 1].any()  # the late one is gone
        assert np.isnan(world.object_corners[:, 1]).all() and world.scene_type == 1
        assert world.red_light_active.shape == cache.red_light_active.shape
    np.testing.assert_allclose(centre(cv, 40) - centre(cv, 0), [32.0, 0.0], atol=1e-6)  # 8 m/s for 4 s
    # 8 m/s braking at 3 m/s^2: stops after 8 / 3 s, 8^2 / (2 * 3) m on
    np.testing.assert_allclose(centre(brake, 40) - centre(brake, 0), [64.0 / 6.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(centre(brake, 10) - centre(brake, 0), [8.0 - 1.5, 0.0], atol=1e-6)
    np.testing.assert_allclose(centre(static, 40), centre(static, 0))
    assert cache.object_present[:, 1].any()  # the original is untouched


def test_scene_columns_judge_the_true_map_on_poses_and_on_the_tracked_path():
    bench = _bench()
    cache = _scene()
    t = 0.5 * np.arange(1, 9)
    on_lane = np.stack([10.0 * t, 0 * t, 0 * t], axis=1)
    off_road = np.stack([10.0 * t, 1.5 * t ** 2, np.arctan(3.0 * t / 10.0)], axis=1)  # 24 m left after 4 s
    columns = bench.scene_columns(cache, np.stack([on_lane, off_road]), bev_radius=32.0)
    assert set(columns) == set(bench.WORLDS) | {"dac"}
    assert columns["cv"].shape == (2, len(bench.WORLD_KEYS))
    np.testing.assert_array_equal(columns["dac"][0], [1.0, 1.0, 1.0])
    assert columns["dac"][1, 0] == 0.0 and columns["dac"][1, 1] == 0.0
    # the world rows are the scorer's: DAC of the tracked path equals its drivable-area compliance
    np.testing.assert_array_equal(columns["cv"][:, 1], columns["dac"][:, 1])
