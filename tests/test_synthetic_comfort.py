"""The expert ego drives like a comfortable human (issue #3 item 4): its logged motion passes NAVSIM's comfort bounds
(computed with the scorer's own comfort function, on the states the history comfort reads), its logged dynamic state
agrees with its poses, and it comes to rest without an acceleration step."""
from __future__ import annotations

import pickle
from pathlib import Path as FsPath

import numpy as np
import pytest

from navsim_ext.pdm.caching import ego_state_row
from navsim_ext.pdm.metrics.comfort import comfort_checks
from navsim_ext.pdm.trajectory import sample_states_us
from navsim_ext.synthetic.actors import make_ego, make_static
from navsim_ext.synthetic.generator import GeneratorConfig, generate
from navsim_ext.synthetic.paths import Path, Span
from navsim_ext.synthetic.traffic import EGO_COMFORT_DECEL, TrafficContext, step_traffic

CHECK_NAMES = ("lon accel", "lat accel", "jerk", "lon jerk", "yaw accel", "yaw rate")
FRAMES_PER_SCENE = 14


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """12 logs without sensors (maps of all four towns, every site kind is likely)."""
    out = tmp_path_factory.mktemp("synthetic_comfort")
    generate(GeneratorConfig(out_dir=str(out), num_scenes=12, seed=5, cameras=False, lidar=False), workers=1,
             progress=False)
    root = FsPath(out) / "navsim_logs" / "synthetic"
    return {p.stem: pickle.load(open(p, "rb")) for p in sorted(root.glob("*.pkl"))}


def _yaw(frame) -> float:
    q = frame["ego2global_rotation"]  # w, x, y, z of a yaw-only rotation
    return float(2.0 * np.arctan2(q[3], q[0]))


def _logged_states(frames):
    """(T, 11) scorer states of the frames (as the metric cache builds them) and their time stamps (µs)."""
    rows = [ego_state_row((f["ego2global_translation"][0], f["ego2global_translation"][1], _yaw(f)),
                          f["ego_dynamic_state"][:2], f["ego_dynamic_state"][2:4]) for f in frames]
    states = np.stack(rows)
    states[:, 2] = np.unwrap(states[:, 2])
    return states, np.array([f["timestamp"] for f in frames], dtype=np.int64)


def test_logged_expert_motion_passes_the_comfort_bounds(logs):
    """Every scene window, sampled at 0.1 s like ``_calculate_history_comfort``, passes all six v2 bounds."""
    checked = 0
    for name, frames in logs.items():
        for start in range(0, len(frames) - FRAMES_PER_SCENE + 1, FRAMES_PER_SCENE):
            states, times = _logged_states(frames[start:start + FRAMES_PER_SCENE])
            sample = np.arange(times[0], times[-1] + 1, 100000, dtype=np.int64)
            dense = sample_states_us(times, states[:, :3], sample, states[:, [3, 4, 5, 6, 7]])
            ok = comfort_checks(dense[None], (sample - sample[0]) * 1e-6, "v2")[0]
            failed = [c for c, passed in zip(CHECK_NAMES, ok) if not passed]
            assert not failed, f"log {name} frames {start}..: expert motion fails comfort bounds {failed}"
            checked += 1
    assert checked == len(logs)


def test_logged_dynamic_state_agrees_with_the_poses(logs):
    """Speed ~ step length / 0.5 s, acceleration ~ speed change / 0.5 s, v^2 kappa / v ~ heading change / 0.5 s."""
    for name, frames in logs.items():
        states, times = _logged_states(frames)
        dt = np.diff(times) * 1e-6
        v, acc, lat = states[:, 3], states[:, 5], states[:, 6]
        step = np.linalg.norm(np.diff(states[:, :2], axis=0), axis=1)
        np.testing.assert_allclose(step / dt, 0.5 * (v[1:] + v[:-1]), atol=0.25, err_msg=f"log {name}: speed")
        # the jerk-limited acceleration is near-linear over 0.5 s: trapezoid rule (standstill: no motion, no accel)
        np.testing.assert_allclose(np.diff(v) / dt, 0.5 * (acc[1:] + acc[:-1]), atol=0.35,
                                   err_msg=f"log {name}: acceleration vs speed change")
        moving = (v[1:] > 2.0) & (v[:-1] > 2.0)
        yaw_rate = lat / np.maximum(v, 1e-3)
        np.testing.assert_allclose((np.diff(states[:, 2]) / dt)[moving], (0.5 * (yaw_rate[1:] + yaw_rate[:-1]))[moving],
                                   atol=0.08, err_msg=f"log {name}: yaw rate vs heading change")


def _straight_path(length: float = 300.0, speed_limit: float = 13.0) -> Path:
    s = np.arange(0.0, length + 0.25, 0.5)
    points = np.stack([s, np.zeros_like(s)], axis=1)
    zeros = np.zeros_like(s)
    return Path(points, s, zeros, zeros, np.full_like(s, speed_limit),
                [Span(0.0, length + 1e6, "lane", False, None, None)], ["lane"])


def test_expert_stops_behind_an_obstacle_smoothly():
    """From 12 m/s towards a parked car: comfortable deceleration, jerk-limited, easing into standstill."""
    path = _straight_path()
    ego = make_ego(path, 10.0, 12.0)
    car = make_static(1, "vehicle", "blocker", (130.0, 0.0, 0.0), np.random.default_rng(0), size=(4.6, 1.9, 1.6))
    ctx = TrafficContext(api=None, conflicts=set())
    dt, accel, speed = 0.1, [ego.a], [ego.v]
    for k in range(300):
        step_traffic([ego, car], k * dt, dt, ctx)
        accel.append(ego.a)
        speed.append(ego.v)
    accel, speed = np.array(accel), np.array(speed)
    assert speed[-1] == 0.0 and accel[-1] == 0.0
    front_gap = 130.0 - 2.3 - (ego.s + ego.front)
    assert 0.5 < front_gap < 8.0, f"stopped {front_gap:.2f} m behind the car"
    assert accel.min() >= -EGO_COMFORT_DECEL - 1e-9
    assert np.abs(np.diff(accel) / dt).max() <= ego.jerk_limit + 1e-6
    stop = int(np.argmax(speed == 0.0))
    assert abs(accel[stop - 1]) < 0.5, "the brake is released while coming to rest, not in one step at standstill"
