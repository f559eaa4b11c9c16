"""bench/collision_veto.py on a hand-built learning-bench folder: the veto's picks and its agreement with the
scorer's verdicts (bench/self_scoring.py's worlds of the same perception)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from tests._bench_helpers import bench_module
from tests.test_self_scoring_bench import _ramming_scene, _relative


def _work_folder(tmp_path, n=8):
    """``n`` copies of the ramming scene (lead 20 m ahead at 8 m/s) with a third candidate that stops; the head
    prefers ramming, then following, then stopping; PIE sees the lead exactly."""
    from navsim_ext.pdm.cache import save_metric_cache
    from pie_agent.candidate_scorer import EGO_HISTORY_NAMES, FEATURE_NAMES, SUBSCORE_NAMES, ScorerEnsemble, \
        fit_scorer, save_scorer
    from pie_agent.collision_veto import travelled

    cache, candidates = _ramming_scene()
    times = 0.5 * np.arange(1, 9)
    stop = np.stack([travelled(np.array([8.0]), times, 4.0)[:, 0], 0 * times, 0 * times], axis=1)
    candidates = np.concatenate([candidates, stop[None]])  # follow, ram, stop
    runs, tokens = tmp_path / "runs", [f"s{i}" for i in range(n)]
    for token in tokens:
        (runs / "metric_cache_v2" / "log" / "unknown" / token).mkdir(parents=True)
        save_metric_cache(cache, runs / "metric_cache_v2" / "log" / "unknown" / token / "metric_cache.pkl")
    features = np.random.default_rng(0).normal(size=(n, 3, len(FEATURE_NAMES + EGO_HISTORY_NAMES))).astype(np.float32)
    epdms = np.tile([0.9, 0.0, 0.5], (n, 1))
    subscores = np.ones((n, 3, len(SUBSCORE_NAMES)))
    subscores[:, 1, SUBSCORE_NAMES.index("no_at_fault_collisions")] = 0.0
    scored = {"tokens": np.asarray(tokens), "candidates": np.repeat(candidates[None], n, axis=0),
              "scores": np.tile([0.5, 0.8, 0.1], (n, 1)), "off_drivable": np.zeros((n, 3)), "features": features,
              "epdms": epdms, "subscores": subscores}
    state, velocity = _relative(cache, 0)
    kept = {"dense_agent_states": np.tile(state, (n, 1, 1)), "dense_agent_labels": np.full((n, 1), 4.0),
            "dense_agent_velocities": np.tile(velocity, (n, 1, 1)), "agent_states": np.zeros((n, 1, 5)),
            "agent_labels": np.full((n, 1), -30.0), "agent_velocities": np.zeros((n, 1, 2))}
    for folder, name in (("candidates_t0", "test_set.npz"), ("candidates_t0_train", "training_set.npz")):
        (runs / folder).mkdir()
        np.savez(runs / folder / name, **scored)
    np.savez(runs / "candidates_t0" / "perception.npz", tokens=np.asarray(tokens), **kept)
    fits = [fit_scorer(features, epdms, epochs=3, seed=seed).scorer for seed in (0, 1)]
    save_scorer(fits[0], runs / "candidates_t0_train" / "candidate_scorer.pt")
    save_scorer(ScorerEnsemble(fits), runs / "candidates_t0_train" / "candidate_scorer_ensemble.pt")
    return runs


def test_the_veto_bench_end_to_end(tmp_path):
    bench = bench_module("collision_veto")
    runs = _work_folder(tmp_path)
    out = tmp_path / "veto.json"
    assert bench.main(["--work", str(tmp_path), "--out", str(out), "--threads", "1"]) == 0
    result = json.loads(out.read_text())
    head = result["picks"]["head"]
    assert head["test_epdms"] == 0.0 and head["nc"] == 0.0  # the head rams the lead
    assert head["cv"]["test_epdms"] == 90.0 and head["cv"]["scenes_changed"] == 8  # the lead at its speed: follow
    # the lead braking to a stop catches the follower too: only the stopping candidate is left
    assert head["cv_lead_brake"]["test_epdms"] == 50.0 and head["cv_lead_brake"]["nc"] == 100.0
    assert head["cv_lead_brake"]["minus_plain"]["mean_difference"] == pytest.approx(50.0)
    share = result["vetoed_share"]
    assert share["cv"] == pytest.approx(1 / 3, abs=1e-4) and share["cv_lead_brake"] == pytest.approx(2 / 3, abs=1e-4)
    assert set(result["picks"]) == {"head", "learned", "learned_fit0", "learned_fit1", "learned_ensemble",
                                    "learned_fit_mean"}
    for ranker in ("learned", "learned_fit0", "learned_fit1", "learned_ensemble"):  # every ranker ends where the veto
        assert result["picks"][ranker]["cv_lead_brake"]["test_epdms"] == 50.0     # leaves one candidate
    assert result["scorer_agreement"]["missing"] is True
    # bench/self_scoring.py's worlds of the same perception: the scorer on the true map agrees candidate by candidate
    assert bench_module("self_scoring").main(["--work", str(tmp_path), "--out", str(tmp_path / "s.json"),
                                              "--threads", "1"]) == 0
    assert bench.main(["--work", str(tmp_path), "--out", str(out), "--threads", "1"]) == 0
    agreement = json.loads(out.read_text())["scorer_agreement"]
    assert agreement["cv"] == {"agree": 1.0, "map_free_only": 0, "scorer_only": 0}
    assert agreement["cv_lead_brake"] == {"agree": 1.0, "map_free_only": 0, "scorer_only": 0}
    assert (runs / "candidates_t0" / "perception.npz").is_file()


def test_bad_options_are_refused(tmp_path):
    bench = bench_module("collision_veto")
    for bad in (["--threshold", "1.5"], ["--lead-brake", "0"], ["--lead-brake", "nan"],
                ["--lidar-velocity-refine", "1"], ["--true-vehicles", "--lidar-velocity-search", "5"]):
        with pytest.raises(SystemExit):
            bench.main(["--work", str(tmp_path), *bad])
    runs = _work_folder(tmp_path, n=2)
    np.savez(runs / "candidates_t0" / "perception.npz", tokens=np.asarray(["s0", "s1"]),
             agent_states=np.zeros((2, 1, 5)), agent_labels=np.zeros((2, 1)), agent_velocities=np.zeros((2, 1, 2)))
    with pytest.raises(SystemExit, match="no dense head"):
        bench.main(["--work", str(tmp_path), "--out", str(tmp_path / "v.json"), "--threads", "1"])


def test_the_learning_bench_rows_of_the_veto(tmp_path):
    learning = bench_module("learning")
    reranked = {"pie_t0_reranked": {"inference_start_timestep": 0, "candidate_scorer_path": "/w/t0_train/cs.pt"},
                "pie_t0_reranked_hc_gate": {"inference_start_timestep": 0, "candidate_scorer_path": "/w/t0_train/cs.pt",
                                            "candidate_scorer_hc_gate": True}}
    rows = learning.veto_rows(reranked)
    assert rows == {
        "pie_t0_reranked_veto": {**reranked["pie_t0_reranked"], "collision_veto": True},
        "pie_t0_reranked_ensemble": {"inference_start_timestep": 0,
                                     "candidate_scorer_path": "/w/t0_train/candidate_scorer_ensemble.pt"},
        "pie_t0_reranked_ensemble_veto": {"inference_start_timestep": 0, "collision_veto": True,
                                          "candidate_scorer_path": "/w/t0_train/candidate_scorer_ensemble.pt"},
        "pie_t0_veto": {"inference_start_timestep": 0, "collision_veto": True}}
    with pytest.raises(ValueError, match="--candidate-oracle"):
        learning.main(["--out", str(tmp_path / "out"), "--collision-veto"])
    assert not (tmp_path / "out" / "world").exists()  # refused before any work


def test_the_true_vehicles_replace_pies_boxes(tmp_path):
    """``--true-vehicles``: PIE misses the lead (no confident box), so its veto changes nothing; the log's true
    vehicles bring the lead back and the veto picks as when PIE saw it exactly."""
    bench = bench_module("collision_veto")
    runs = _work_folder(tmp_path)
    with np.load(runs / "candidates_t0" / "perception.npz") as saved:
        kept = dict(saved)
    kept["dense_agent_labels"] = np.full_like(kept["dense_agent_labels"], -4.0)  # sigmoid 0.018: no box
    np.savez(runs / "candidates_t0" / "perception.npz", **kept)
    blind, true = tmp_path / "blind.json", tmp_path / "true.json"
    assert bench.main(["--work", str(tmp_path), "--out", str(blind), "--threads", "1"]) == 0
    assert bench.main(["--work", str(tmp_path), "--out", str(true), "--threads", "1", "--true-vehicles"]) == 0
    blind, true = json.loads(blind.read_text()), json.loads(true.read_text())
    assert blind["boxes"] == "pie_dense" and true["boxes"].startswith("true_vehicles")
    assert blind["vetoed_share"] == {"cv": 0.0, "cv_lead_brake": 0.0, "cv_lead_brake_no_lateral": 0.0}
    assert blind["picks"]["head"]["cv_lead_brake"]["test_epdms"] == 0.0  # still rams
    assert true["vetoed_share"]["cv"] == pytest.approx(1 / 3, abs=1e-4)
    assert true["picks"]["head"]["cv"]["test_epdms"] == 90.0
    assert true["picks"]["head"]["cv_lead_brake"]["test_epdms"] == 50.0
    assert true["scorer_agreement"] == {"skipped": "--true-vehicles"}


def test_vetoes_that_know_the_failures(tmp_path):
    """``--known-failures``: the real failures as vetoes (privileged) and PIE's BEV off-road verdict, alone and with
    the box veto, scored like the box veto; precision / recall against the real NC and multiplicative failures."""
    bench = bench_module("collision_veto")
    runs = _work_folder(tmp_path)
    with np.load(runs / "candidates_t0" / "test_set.npz") as saved:
        scored = dict(saved)
    scored["subscores"][:, 2, 1] = 0.0  # the stopping candidate leaves the road (DAC) ...
    scored["epdms"][:, 2] = 0.0
    scored["off_drivable"][:, 0] = 1.0  # ... and PIE's BEV calls the following one off-road, wrongly
    np.savez(runs / "candidates_t0" / "test_set.npz", **scored)
    out = tmp_path / "known.json"
    assert bench.main(["--work", str(tmp_path), "--out", str(out), "--threads", "1", "--known-failures"]) == 0
    result = json.loads(out.read_text())
    head = result["picks"]["head"]
    assert head["known_nc"]["test_epdms"] == 90.0 and head["known_dac"]["test_epdms"] == 0.0  # rams: NC not known
    assert head["known_multiplicative"]["test_epdms"] == 90.0
    # the box veto leaves only the stopping candidate, off-road; knowing DAC too vetoes all: the head's pick stays
    assert head["cv_lead_brake"]["test_epdms"] == 0.0 and result["all_vetoed_scenes"]["cv_lead_brake+known_dac"] == 8
    assert head["bev_off_drivable"]["test_epdms"] == 0.0  # the wrong off-road call removes the good candidate
    pr = result["precision_recall"]
    # follow (safe) and ram (NC) vetoed; the stopping candidate's DAC failure is not the boxes' to see
    assert pr["cv_lead_brake"] == {"nc": [0.5, 1.0], "multiplicative": [0.5, 0.5]}
    assert pr["bev_off_drivable"] == {"nc": [0.0, 0.0], "multiplicative": [0.0, 0.0]}
    assert pr["known_multiplicative"] == {"nc": [0.5, 1.0], "multiplicative": [1.0, 1.0]}
    assert bench.main(["--work", str(tmp_path), "--out", str(out), "--threads", "1"]) == 0
    assert "known_nc" not in json.loads(out.read_text())["picks"]["head"]
    del scored["off_drivable"]
    np.savez(runs / "candidates_t0" / "test_set.npz", **scored)
    with pytest.raises(SystemExit, match="off_drivable"):
        bench.main(["--work", str(tmp_path), "--out", str(out), "--threads", "1", "--known-failures"])
