"""Official NAVSIM numbers on every reference pair: v2 rows (each sub-score, product, weighted metrics, pdm_score
with the human filter), EC and the one-stage score, v1.1 rows, simulated states."""
from __future__ import annotations

import os

import numpy as np
import pytest

from navsim_ext.pdm import (infer_start_adjacent_mapping, load_metric_cache, one_stage_score, one_stage_scores, pdm_score,
                            pdm_score_batch, two_frame_extended_comfort)
from navsim_ext.common.trajectory import Trajectory
from navsim_ext.pdm.context import build_context
from navsim_ext.pdm.scorer import V1_KEYS, score_simulated
from navsim_ext.pdm.simulator import simulate
from tests._pdm_helpers import expected, reference_dir

TOL = 1e-6
V2_SCALARS = ("no_at_fault_collisions", "drivable_area_compliance", "driving_direction_compliance",
              "traffic_light_compliance", "ego_progress", "time_to_collision_within_bound", "lane_keeping",
              "history_comfort", "multiplicative_metrics_prod", "pdm_score")
# Pairs whose official outcome rests on an exact tie that a last-bit difference of the simulated heading flips:
# the near-miss object centroid lies exactly on the ego's heading ray at t = 3.1 s, so nuPlan's relative angle is
# arccos(dot) with dot within 1 ulp of 1.0 -> 0.0 (ahead, TTC = 0) or NaN (not ahead, TTC = 1). Our simulator's
# heading differs from the official one by 4e-16 rad there. The scorer itself reproduces the pair exactly from the
# official simulated states (test_v2_rows_from_official_simulated_states, test_known_ties_are_simulator_ulps).
KNOWN_SIMULATOR_TIES = {("a9d38905892dc699", 3)}


def _scenes(shared_dir, version):
    return expected(shared_dir, version)["scenes"]


def _load(shared_dir, version, scene):
    return load_metric_cache(os.path.join(reference_dir(shared_dir), version, scene["cache_file"]))


def _assert_v2_row(row, official, where):
    for key in V2_SCALARS:
        assert abs(row[key] - official[key]) <= TOL, f"{where}: {key} {row[key]} != official {official[key]}"
    np.testing.assert_allclose(row["weighted_metrics"], official["weighted_metrics"], atol=TOL, rtol=0, err_msg=where)
    np.testing.assert_array_equal(row["weighted_metrics_array"], official["weighted_metrics_array"])


@pytest.fixture(scope="module")
def v2_batches(shared_dir):
    """Our end-to-end rows (simulator included) of all 340 v2 pairs, scored one batch per scene."""
    out = {}
    for token, scene in _scenes(shared_dir, "v2").items():
        poses = np.array([c["poses"] for c in scene["candidates"]])
        out[token] = pdm_score_batch(_load(shared_dir, "v2", scene), poses)
    return out


def test_v2_rows_from_official_simulated_states(shared_dir):
    """Scorer alone: official simulated reference / prediction / human states in, official row out (all 340)."""
    for token, scene in _scenes(shared_dir, "v2").items():
        cache = _load(shared_dir, "v2", scene)
        debug = np.load(os.path.join(reference_dir(shared_dir), "v2", scene["debug_file"]))
        with_human = "human_sim_states" in debug.files
        assert with_human == (scene["scene_type"] == 0)
        for k, cand in enumerate(scene["candidates"]):
            states = [debug[f"cand{k}_pdm_reference_sim_states"], np.array(cand["simulated_states"])]
            states += [debug["human_sim_states"]] if with_human else []
            row = score_simulated(cache, np.stack(states), with_human)[0]
            _assert_v2_row(row, cand["result"], f"{token}[{k}] {cand['name']}")


def test_v2_end_to_end_all_pairs(shared_dir, v2_batches):
    checked = 0
    for token, scene in _scenes(shared_dir, "v2").items():
        for k, (cand, row) in enumerate(zip(scene["candidates"], v2_batches[token])):
            np.testing.assert_allclose(row["simulated_states"], cand["simulated_states"], atol=1e-6, rtol=0,
                                       err_msg=f"{token}[{k}] simulated states")
            if (token, k) in KNOWN_SIMULATOR_TIES:
                continue
            _assert_v2_row(row, cand["result"], f"{token}[{k}] {cand['name']}")
            checked += 1
    assert checked == 340 - len(KNOWN_SIMULATOR_TIES)


def test_single_call_equals_batch(shared_dir, v2_batches):
    token, scene = list(_scenes(shared_dir, "v2").items())[5]
    cache = _load(shared_dir, "v2", scene)
    for k in (0, 4, 9):
        single = pdm_score(cache, np.array(scene["candidates"][k]["poses"]))
        assert set(single) == set(V2_SCALARS) | {"weighted_metrics", "weighted_metrics_array", "simulated_states"}
        for key in V2_SCALARS:
            assert single[key] == v2_batches[token][k][key]
        assert single["simulated_states"].shape == (41, 11)
        as_object = pdm_score(cache, Trajectory(np.array(scene["candidates"][k]["poses"])))
        assert as_object["pdm_score"] == single["pdm_score"]


def test_two_frame_extended_comfort_and_one_stage_score(shared_dir, v2_batches):
    scenes = _scenes(shared_dir, "v2")
    with_ec = 0
    for token, scene in scenes.items():
        for k, cand in enumerate(scene["candidates"]):
            ec = None
            if cand["two_frame_extended_comfort"] is not None:
                previous = scenes[scene["previous_token"]]["candidates"][k]["simulated_states"]
                ec = two_frame_extended_comfort(np.array(previous), np.array(cand["simulated_states"]))
                assert ec == cand["two_frame_extended_comfort"], f"{token}[{k}] EC"
                ours = two_frame_extended_comfort(v2_batches[scene["previous_token"]][k]["simulated_states"],
                                                  v2_batches[token][k]["simulated_states"])
                assert ours == ec
                with_ec += 1
            assert abs(one_stage_score(cand["result"], ec) - cand["score_one_stage"]) <= 1e-12, f"{token}[{k}]"
    assert with_ec == 100


def test_one_stage_pairing_and_scores_per_candidate(shared_dir, v2_batches):
    scenes = _scenes(shared_dir, "v2")
    frames = [(t, s["log_name"], s["start_time_s"], s["scene_type"]) for t, s in scenes.items()]
    mapping = infer_start_adjacent_mapping(frames)
    assert mapping == {t: s["previous_token"] for t, s in scenes.items() if "previous_token" in s}
    starts = {t: s["start_time_s"] for t, s in scenes.items()}
    for k in range(10):  # candidate k of a frame pairs with candidate k of its previous frame
        rows = {t: v2_batches[t][k] for t in scenes}
        for token, (ec, score) in one_stage_scores(rows, starts, mapping).items():
            cand = scenes[token]["candidates"][k]
            assert ec == cand["two_frame_extended_comfort"]
            if (token, k) not in KNOWN_SIMULATOR_TIES:
                assert abs(score - cand["score_one_stage"]) <= TOL, f"{token}[{k}]"


def test_human_filter_keeps_pre_filter_pdm_score(shared_dir, v2_batches):
    """Official post-2025-09-29 behaviour: product/weighted metrics rebuilt, ``pdm_score`` left stale."""
    stale = 0
    for token, scene in _scenes(shared_dir, "v2").items():
        for k, cand in enumerate(scene["candidates"]):
            row = v2_batches[token][k]
            recomputed = row["multiplicative_metrics_prod"] * float(
                np.dot(row["weighted_metrics"][:4], row["weighted_metrics_array"][:4]) / 14.0)
            if abs(recomputed - row["pdm_score"]) > 1e-9:
                stale += 1
                assert abs(row["pdm_score"] - cand["debug"]["prediction_unfiltered"]["pdm_score"]) <= TOL
    assert stale >= 38  # README: 39 pairs (one of them is the known simulator tie)


def test_v1_all_pairs(shared_dir):
    checked = 0
    v2_scenes = _scenes(shared_dir, "v2")
    for token, scene in _scenes(shared_dir, "v1").items():
        cache = _load(shared_dir, "v1", scene)
        poses = np.load(os.path.join(reference_dir(shared_dir), "v2", "trajectories", f"{token}.npz"))["poses"]
        rows = pdm_score_batch(cache, poses, version="v1")
        for k, (cand, row) in enumerate(zip(scene["candidates"], rows)):
            if (token, k) in KNOWN_SIMULATOR_TIES:
                continue
            for key in V1_KEYS:
                assert abs(row[key] - cand["result_v1"][key]) <= TOL, f"v1 {token}[{k}] {key}"
            np.testing.assert_allclose(row["simulated_states"], v2_scenes[token]["candidates"][k]["simulated_states"],
                                       atol=1e-6, rtol=0)
            checked += 1
    assert checked == 340 - len(KNOWN_SIMULATOR_TIES)


def test_known_ties_are_simulator_ulps(shared_dir):
    """The excluded pairs match exactly when the official simulated states are scored (v2 and v1)."""
    v2, v1 = _scenes(shared_dir, "v2"), _scenes(shared_dir, "v1")
    for token, k in KNOWN_SIMULATOR_TIES:
        scene = v2[token]
        cand = scene["candidates"][k]
        debug = np.load(os.path.join(reference_dir(shared_dir), "v2", scene["debug_file"]))
        official_pred = np.array(cand["simulated_states"])
        states = [debug[f"cand{k}_pdm_reference_sim_states"], official_pred]
        if "human_sim_states" in debug.files:
            states.append(debug["human_sim_states"])
        row = score_simulated(_load(shared_dir, "v2", scene), np.stack(states), len(states) == 3)[0]
        _assert_v2_row(row, cand["result"], f"{token}[{k}] with official states")
        # v1.1 has no debug states; its prediction input equals v2's (same ego state and poses), so the official
        # v2 simulated prediction is the official v1.1 one; the v1.1 reference is simulated by us.
        v1_cache = _load(shared_dir, "v1", v1[token])
        ours_ref = simulate(v1_cache.ego_state, build_context(v1_cache).reference_states[None], 0.1)[0]
        row1 = score_simulated(v1_cache, np.stack([ours_ref, official_pred]), False, version="v1")[0]
        for key in V1_KEYS:
            assert abs(row1[key] - v1[token]["candidates"][k]["result_v1"][key]) <= TOL, key
