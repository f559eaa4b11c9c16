"""Pseudo-simulation against the official NAVSIM v2 intermediates (shared/navsim_reference/v2).

For every candidate of every scene: the 10 Hz simulator input equals ``cand<k>_interpolated_prediction``, the
simulated prediction equals ``simulated_states``, the simulated PDM-Closed reference equals
``cand<k>_pdm_reference_sim_states``, and the human simulated alone equals ``human_sim_states``.
"""
from __future__ import annotations

import json
import os

import numpy as np
import pytest

from navsim_ext.pdm.simulator import simulate
from navsim_ext.pdm.trajectory import proposal_sample_times_us, proposal_states_from_relative_poses, sample_states_us

# Achieved: interpolation <= 1e-15, simulated states <= 6e-11 (1 ulp of the UTM-like coordinates).
INTERPOLATION_TOL = 1e-12
SIMULATION_TOL = 1e-9


@pytest.fixture(scope="module")
def reference_v2(shared_dir):
    root = os.path.join(shared_dir, "navsim_reference", "v2")
    path = os.path.join(root, "expected.json")
    if not os.path.isfile(path):
        pytest.skip(f"no official reference results at {path}")
    with open(path) as handle:
        expected = json.load(handle)
    scenes = []
    for token, scene in sorted(expected["scenes"].items()):
        debug = dict(np.load(os.path.join(root, "debug", f"{token}.npz")))
        scenes.append((token, scene, debug, root))
    return scenes


def _initial_and_poses(scene):
    candidates = scene["candidates"]
    initial = np.array(candidates[0]["simulated_states"], dtype=np.float64)[0]
    poses = np.array([c["poses"] for c in candidates], dtype=np.float64)
    return initial, poses


def test_interpolated_prediction_matches_official(reference_v2):
    worst = 0.0
    for token, scene, debug, _ in reference_v2:
        initial, poses = _initial_and_poses(scene)
        t0_us = int(round(scene["start_time_s"] * 1e6))
        states = proposal_states_from_relative_poses(initial, poses, interval=0.5, t0_us=t0_us)
        for k in range(len(poses)):
            error = np.abs(states[k] - debug[f"cand{k}_interpolated_prediction"]).max()
            assert error <= INTERPOLATION_TOL, f"{token} candidate {k}: interpolation error {error}"
            worst = max(worst, error)
    assert worst <= INTERPOLATION_TOL


@pytest.mark.parametrize("method", ["python", "numpy"])
def test_simulated_states_match_official(reference_v2, method):
    """Each pair simulated as the official call does: [PDM-Closed reference, prediction] in one batch."""
    checked = 0
    for token, scene, debug, _ in reference_v2:
        initial, _ = _initial_and_poses(scene)
        reference_input = debug["interpolated_pdm_reference"]
        for k, candidate in enumerate(scene["candidates"]):
            inputs = np.stack([reference_input, debug[f"cand{k}_interpolated_prediction"]])
            simulated = simulate(initial, inputs, dt=0.1, method=method)
            prediction_error = np.abs(simulated[1] - np.array(candidate["simulated_states"])).max()
            reference_error = np.abs(simulated[0] - debug[f"cand{k}_pdm_reference_sim_states"]).max()
            assert prediction_error <= SIMULATION_TOL, f"{token} cand {k} ({candidate['name']}): {prediction_error}"
            assert reference_error <= SIMULATION_TOL, f"{token} cand {k}: reference error {reference_error}"
            checked += 1
    assert checked == 340


def test_whole_scene_batch_matches_official(reference_v2):
    """Batching more proposals (reference + all 10 candidates, numpy path) does not change any proposal."""
    for token, scene, debug, _ in reference_v2:
        initial, _ = _initial_and_poses(scene)
        inputs = np.stack(
            [debug["interpolated_pdm_reference"]]
            + [debug[f"cand{k}_interpolated_prediction"] for k in range(len(scene["candidates"]))]
        )
        simulated = simulate(initial, inputs[:, :, :3], dt=0.1, method="numpy")  # only x, y, heading are used
        official = np.stack([np.array(c["simulated_states"]) for c in scene["candidates"]])
        assert np.abs(simulated[1:] - official).max() <= SIMULATION_TOL, token


def test_human_simulated_alone_matches_official(reference_v2):
    checked = 0
    for token, scene, debug, _ in reference_v2:
        if "human_sim_states" not in debug:
            assert scene["scene_type"] == 1, f"{token}: ORIGINAL scene without human_sim_states"
            continue
        initial, poses = _initial_and_poses(scene)
        names = [c["name"] for c in scene["candidates"]]
        human = poses[names.index("human_log")]  # ORIGINAL scenes: the cache's human trajectory
        t0_us = int(round(scene["start_time_s"] * 1e6))
        inputs = proposal_states_from_relative_poses(initial, human, t0_us=t0_us)[None]
        error = np.abs(simulate(initial, inputs)[0] - debug["human_sim_states"]).max()
        assert error <= SIMULATION_TOL, f"{token}: human simulation error {error}"
        checked += 1
    assert checked > 0


def test_reference_sampling_from_cache_matches_official(reference_v2):
    """End to end with the metric-cache reader: the cache's 51-pose PDM-Closed trajectory -> simulator row 0."""
    cache_module = pytest.importorskip("navsim_ext.pdm.cache")
    for token, scene, debug, root in reference_v2:
        cache = cache_module.load_metric_cache(os.path.join(root, scene["cache_file"]))
        sampled = sample_states_us(
            cache.reference_times_us, cache.reference_poses, proposal_sample_times_us(cache.t0_us)
        )
        error = np.abs(sampled - debug["interpolated_pdm_reference"]).max()
        assert error <= INTERPOLATION_TOL, f"{token}: reference sampling error {error}"
