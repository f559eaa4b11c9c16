"""Shared helpers of the PDM scorer tests: reference data access, an import blocker, hand-built scenes."""
from __future__ import annotations

import importlib.abc
import json
import os
import sys
from contextlib import contextmanager
from typing import Dict, List, Optional, Sequence

import numpy as np
import shapely

from navsim_ext.pdm.cache import MetricCache
from navsim_ext.pdm.official_convert import box_corners
from navsim_ext.pdm.states import StateIndex

_EXPECTED: Dict[str, dict] = {}


def reference_dir(shared_dir: str) -> str:
    return os.path.join(shared_dir, "navsim_reference")


def expected(shared_dir: str, version: str) -> dict:
    """The official results ``<version>/expected.json`` (cached per session; inf/nan strings kept as is)."""
    path = os.path.join(reference_dir(shared_dir), version, "expected.json")
    if path not in _EXPECTED:
        with open(path) as handle:
            _EXPECTED[path] = json.load(handle)
    return _EXPECTED[path]


class _BlockDevkits(importlib.abc.MetaPathFinder):
    """Makes ``navsim`` and ``nuplan`` (and their submodules) unimportable."""

    blocked = ("navsim", "nuplan")

    def find_spec(self, fullname, path, target=None):
        if fullname.split(".")[0] in self.blocked:
            raise ImportError(f"{fullname} is blocked in this test: the reader must not need it")
        return None


@contextmanager
def devkits_unimportable():
    """Context in which ``import navsim`` / ``import nuplan`` fail (and none is already imported)."""
    assert not any(m.split(".")[0] in _BlockDevkits.blocked for m in sys.modules), "a devkit is already imported"
    blocker = _BlockDevkits()
    sys.meta_path.insert(0, blocker)
    try:
        yield
    finally:
        sys.meta_path.remove(blocker)


# ----------------------------------------------------------------------------------------------------------------
# Hand-built scenes: a straight road along +x, ego rear axle at the origin heading +x.
# ----------------------------------------------------------------------------------------------------------------

T_FRAMES = 41
LANE_WIDTH = 3.5


def rectangle(x0: float, x1: float, y0: float, y1: float):
    return shapely.box(x0, y0, x1, y1)


def straight_states(speed: float = 10.0, accel: float = 0.0, y: float = 0.0, num: int = T_FRAMES,
                    dt: float = 0.1, y_profile: Optional[np.ndarray] = None) -> np.ndarray:
    """(num, 11) states driving along +x from the origin (constant acceleration, speed clipped at 0)."""
    t = np.arange(num) * dt
    v = np.maximum(speed + accel * t, 0.0)
    x = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * dt)])
    states = np.zeros((num, 11))
    states[:, StateIndex.X] = x
    states[:, StateIndex.Y] = y if y_profile is None else y_profile
    states[:, StateIndex.VELOCITY_X] = v
    states[:, StateIndex.ACCELERATION_X] = np.where(v > 0, accel, 0.0)
    return states


def make_scene(objects: Sequence[dict] = (), red_light: Optional[dict] = None, extra_map: Sequence[tuple] = (),
               road_x: tuple = (-60.0, 200.0), ego_speed: float = 10.0) -> MetricCache:
    """A MetricCache with one roadblock of two lanes (ego lane y in [-1.75, 1.75] on the route, the left one not).

    ``objects``: dicts with ``x, y, heading, length, width`` (static pose) or per-frame arrays ``xs, ys``;
    ``type`` (0 vehicle default, 3 traffic cone ...), ``speed`` (first-seen |v|), ``frames`` (where present).
    ``red_light``: dict ``polygon`` and ``frames``. ``extra_map``: (token, type, polygon) entries.
    """
    half = LANE_WIDTH / 2.0
    x0, x1 = road_x
    tokens = ["rb", "lane_ego", "lane_left"]
    types = [17, 0, 0]
    polygons = [rectangle(x0, x1, -half, 3 * half), rectangle(x0, x1, -half, half), rectangle(x0, x1, half, 3 * half)]
    for token, kind, polygon in extra_map:
        tokens.append(token)
        types.append(kind)
        polygons.append(polygon)
    k = len(objects)
    present = np.zeros((T_FRAMES, k), dtype=bool)
    corners = np.full((T_FRAMES, k, 4, 2), np.nan)
    for j, obj in enumerate(objects):
        frames = obj.get("frames", range(T_FRAMES))
        for f in frames:
            x = obj["xs"][f] if "xs" in obj else obj["x"]
            y = obj["ys"][f] if "ys" in obj else obj.get("y", 0.0)
            present[f, j] = True
            corners[f, j] = box_corners(x, y, obj.get("heading", 0.0), obj.get("length", 4.5), obj.get("width", 2.0))
    red_tokens: List[str] = []
    red_polys = np.empty(0, dtype=object)
    red_active = np.zeros((T_FRAMES, 0), dtype=bool)
    if red_light is not None:
        red_tokens = ["red_light_lc"]
        red_polys = np.array([red_light["polygon"], None], dtype=object)[:1]
        red_active = np.zeros((T_FRAMES, 1), dtype=bool)
        red_active[list(red_light.get("frames", range(T_FRAMES))), 0] = True
    ego = np.zeros(11)
    ego[StateIndex.VELOCITY_X] = ego_speed
    reference = straight_states(ego_speed, num=51)
    center = ego[:2] + np.array([1.461, 0.0])
    return MetricCache(
        version="v2", token="handbuilt", log_name="handbuilt", t0_us=1_000_000_000, scene_type=1, ego_state=ego,
        ego_box_corners=box_corners(center[0], center[1], 0.0, 5.176, 2.297),
        reference_times_us=1_000_000_000 + np.arange(51, dtype=np.int64) * 100_000,
        reference_poses=reference[:, :3], human_poses=None, past_human_times_us=None, past_human_states=None,
        object_tokens=[f"obj{j}" for j in range(k)],
        object_types=np.array([o.get("type", 0) for o in objects], dtype=np.int64),
        object_is_agent=np.array([o.get("type", 0) <= 2 for o in objects], dtype=bool),
        object_first_speed=np.array([o.get("speed", 0.0) for o in objects], dtype=np.float64),
        object_first_seen_us=np.zeros(k, dtype=np.int64), object_present=present, object_corners=corners,
        red_light_tokens=red_tokens, red_light_polygons=red_polys, red_light_active=red_active,
        map_tokens=tokens, map_types=np.array(types, dtype=np.int64),
        map_polygons=np.array(polygons + [None], dtype=object)[:-1], route_lane_ids=["lane_ego"],
        centerline=np.stack([np.linspace(x0, x1, 200), np.zeros(200), np.zeros(200)], axis=1)).validate()
