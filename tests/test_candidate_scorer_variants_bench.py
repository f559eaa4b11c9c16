"""bench/candidate_scorer_variants.py on a fabricated work folder: the scorer world's scenes join the fit after the
training scenes, and ``world_fraction`` variants keep only their share of them."""
from __future__ import annotations

import json

import numpy as np
import pytest

from _bench_helpers import bench_module


def _bench():
    return bench_module("candidate_scorer_variants")


def _scored_set(rng, scenes: int, k: int = 4, prefix: str = "s", names=None, good: int = 0):
    """Scenes where the candidate with the largest feature ``good`` is the only good one; the head scores at random."""
    from pie_agent.candidate_scorer import FEATURE_NAMES, SUBSCORE_NAMES

    features = rng.normal(size=(scenes, k, len(names or FEATURE_NAMES))).astype(np.float32)
    epdms = (features[..., good] == features[..., good].max(axis=1, keepdims=True)).astype(np.float64)
    return {"tokens": np.array([f"{prefix}{i:03d}" for i in range(scenes)]),
            "candidates": np.zeros((scenes, k, 8, 3)), "scores": rng.random((scenes, k)).astype(np.float32),
            "off_drivable": np.zeros((scenes, k), dtype=np.int64), "features": features, "epdms": epdms,
            "subscores": np.repeat(epdms[..., None], len(SUBSCORE_NAMES), axis=-1)}


def test_variant_rows_keep_the_training_scenes_and_a_leading_share_of_the_world():
    bench = _bench()
    rows = np.arange(10)  # 4 training scenes, then 6 of the world
    assert np.array_equal(bench.variant_rows({}, rows, 4, 10), rows)
    assert np.array_equal(bench.variant_rows({"world_fraction": 0.0}, rows, 4, 10), np.arange(4))
    assert np.array_equal(bench.variant_rows({"world_fraction": 1 / 3}, rows, 4, 10), np.arange(6))
    assert np.array_equal(bench.variant_rows({"world_fraction": 0.5}, np.array([1, 5, 7, 9]), 4, 10),
                          np.array([1, 5]))  # a CV fold's rest: filtered, not re-indexed


def test_bench_fits_on_training_plus_world_scenes(tmp_path):
    bench = _bench()
    rng = np.random.default_rng(0)
    runs = tmp_path / "runs"
    for folder, file, scenes, prefix in (("candidates_t0_train", "training_set.npz", 40, "a"),
                                         ("candidates_t0_scorer_world", "scorer_world_set.npz", 30, "w"),
                                         ("candidates_t0", "test_set.npz", 20, "t")):
        (runs / folder).mkdir(parents=True)
        np.savez(runs / folder / file, **_scored_set(rng, scenes, prefix=prefix))
    out = tmp_path / "variants.json"
    assert bench.main(["--work", str(tmp_path), "--seeds", "1", "--folds", "2", "--threads", "1",
                       "--variants", "listwise_t0.5_world_0", "--out", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["train_scenes"] == 40 and result["scorer_world_scenes"] == 30 and result["test_scenes"] == 20
    assert set(result["variants"]) == {"listwise_t0.5", "listwise_t0.5_world_0"}  # the default always runs
    # the one good candidate is readable from feature 0: a fit finds it far more often than the random head
    assert result["variants"]["listwise_t0.5"]["test_epdms_mean"] > result["test_head_epdms"] + 30
    with pytest.raises(SystemExit, match="not among"):
        bench.main(["--work", str(tmp_path), "--variants", "no_such_variant", "--out", str(out)])
    np.savez(runs / "candidates_t0_scorer_world" / "scorer_world_set.npz",
             **{**_scored_set(rng, 3), "features": np.zeros((3, 4, 5), dtype=np.float32)})
    with pytest.raises(ValueError, match="holds 5 features"):
        bench.load_sets(tmp_path, "t0", "unused.ckpt", "small")


def test_motion_sets_add_the_fits_without_the_motion_columns(tmp_path):
    from pie_agent.candidate_scorer import FEATURE_NAMES, MOTION_FEATURE_NAMES

    bench = _bench()
    assert len(bench.columns({}, len(MOTION_FEATURE_NAMES))) == len(MOTION_FEATURE_NAMES)
    kept = bench.columns(bench.MOTION_VARIANTS["listwise_t0.5_no_motion"], len(MOTION_FEATURE_NAMES))
    assert np.array_equal(kept, np.arange(len(FEATURE_NAMES)))  # the old layout is the prefix
    with pytest.raises(ValueError, match="7 features"):
        bench.columns({}, 7)
    rng = np.random.default_rng(1)
    good = MOTION_FEATURE_NAMES.index("static_min_clearance")  # only a motion column tells the good candidate
    runs = tmp_path / "runs"
    for folder, file, scenes, prefix in (("candidates_t0_train", "training_set.npz", 300, "a"),
                                         ("candidates_t0", "test_set.npz", 60, "t")):
        (runs / folder).mkdir(parents=True)
        np.savez(runs / folder / file, **_scored_set(rng, scenes, prefix=prefix, names=MOTION_FEATURE_NAMES,
                                                     good=good))
    out = tmp_path / "variants.json"
    assert bench.main(["--work", str(tmp_path), "--seeds", "1", "--folds", "2", "--threads", "1",
                       "--variants", "listwise_t0.5_no_motion", "--out", str(out)]) == 0
    variants = json.loads(out.read_text())["variants"]
    assert set(variants) == {"listwise_t0.5", "listwise_t0.5_no_motion"}
    # without the motion columns the good candidate is a guess (1 in 4); with them the fit finds it far more often
    assert variants["listwise_t0.5_no_motion"]["test_epdms_mean"] < 45
    assert variants["listwise_t0.5"]["test_epdms_mean"] > variants["listwise_t0.5_no_motion"]["test_epdms_mean"] + 15


def test_comfort_sets_add_the_hc_gate_which_skips_uncomfortable_candidates(tmp_path):
    from pie_agent.candidate_comfort import COMFORT_FEATURE_NAMES
    from pie_agent.candidate_scorer import EGO_HISTORY_NAMES, FEATURE_NAMES

    bench = _bench()
    names = FEATURE_NAMES + EGO_HISTORY_NAMES
    hc = len(names) - len(COMFORT_FEATURE_NAMES)  # the hc_pass column
    rng = np.random.default_rng(2)
    train, test = _scored_set(rng, 200, prefix="a", names=names), _scored_set(rng, 80, prefix="t", names=names)
    for data in (train, test):  # the tracked-path columns carry nothing here: zero, not 14 more noise inputs
        data["features"][..., len(FEATURE_NAMES):hc] = 0.0
    train["features"][..., hc] = 1.0  # the fit learns "feature 0 ranks" only: every training candidate passes HC
    # on the test scenes some candidates fail HC and score 0; the good one is the best feature 0 among the rest
    passes = rng.random(test["epdms"].shape) < 0.6
    passes[:, 0] = True
    test["features"][..., hc] = passes
    signal = np.where(passes, test["features"][..., 0], -np.inf)
    test["epdms"] = (signal == signal.max(axis=1, keepdims=True)).astype(np.float64)
    runs = tmp_path / "runs"
    for folder, file, data in (("candidates_t0_train", "training_set.npz", train),
                               ("candidates_t0", "test_set.npz", test)):
        (runs / folder).mkdir(parents=True)
        np.savez(runs / folder / file, **data)
    out = tmp_path / "variants.json"
    assert bench.main(["--work", str(tmp_path), "--seeds", "1", "--folds", "2", "--threads", "1",
                       "--variants", "listwise_t0.5_hc_gate,listwise_t0.5_no_profiles_hc_gate", "--out", str(out)]) == 0
    variants = json.loads(out.read_text())["variants"]
    assert set(variants) == {"listwise_t0.5", "listwise_t0.5_hc_gate", "listwise_t0.5_no_profiles_hc_gate"}
    # fewer columns, the same gate: it reads the verdict from the full features
    assert variants["listwise_t0.5_no_profiles_hc_gate"]["test_epdms_mean"] > \
        variants["listwise_t0.5"]["test_epdms_mean"] + 15
    ungated = 100 * float((test["features"][..., 0].argmax(axis=1) == signal.argmax(axis=1)).mean())
    assert variants["listwise_t0.5"]["test_epdms_mean"] < ungated + 10  # the plain fit walks into HC failures
    assert variants["listwise_t0.5_hc_gate"]["test_epdms_mean"] > variants["listwise_t0.5"]["test_epdms_mean"] + 15


def test_no_profiles_keeps_the_summaries_the_status_and_the_ego_history_columns():
    from pie_agent.candidate_scorer import EGO_HISTORY_NAMES, FEATURE_NAMES, STATUS_NAMES, SUMMARY_NAMES, \
        feature_layout

    bench = _bench()
    width = len(FEATURE_NAMES) + len(EGO_HISTORY_NAMES)
    kept = [feature_layout(width)[i] for i in bench.columns(bench.VARIANTS["listwise_t0.5_no_profiles"], width)]
    assert tuple(kept) == SUMMARY_NAMES + STATUS_NAMES + EGO_HISTORY_NAMES
    no_tracked = bench.columns(bench.TRACKED_VARIANTS["listwise_t0.5_no_tracked"], width)
    assert [feature_layout(width)[i] for i in no_tracked] == \
        [name for name in feature_layout(width) if not name.startswith("tracked_")]


def test_pool_with_puts_a_second_networks_candidates_beside_the_first(tmp_path):
    bench = _bench()
    rng = np.random.default_rng(3)
    works = [tmp_path / "net_a", tmp_path / "net_b"]
    for split, folder, file, scenes in (("train", "candidates_t0_train", "training_set.npz", 200),
                                        ("test", "candidates_t0", "test_set.npz", 60)):
        a, b = _scored_set(rng, scenes, prefix=split), _scored_set(rng, scenes, prefix=split)
        # in half the scenes the good candidate is network b's: a's candidates all score 0 there, and vice versa
        theirs = np.arange(scenes) % 2 == 1
        for data in (a, b):  # only feature 0 carries anything: 101 noise inputs would blur a fit over 8 candidates
            data["features"][..., 1:] = 0.0
        a["epdms"][theirs], b["epdms"][~theirs] = 0.0, 0.0
        a["features"][theirs, :, 0] -= 10.0  # what tells them apart: feature 0 ranks across the pooled candidates
        b["features"][~theirs, :, 0] -= 10.0
        a["scores"][:] = a["epdms"]  # network a's head is perfect on its own scenes
        for work, data in zip(works, (a, b)):
            (work / "runs" / folder).mkdir(parents=True, exist_ok=True)
            np.savez(work / "runs" / folder / file, **data)
    out = tmp_path / "pooled.json"
    assert bench.main(["--work", str(works[0]), "--pool-with", str(works[1]), "--seeds", "1", "--folds", "2",
                       "--threads", "1", "--variants", "listwise_t0.5", "--out", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["candidates"] == 8 and result["pooled_with"] == [str(works[1])]
    assert result["test_oracle_epdms"] == 100.0  # every scene's good candidate is in the pool
    assert result["test_head_epdms"] == 50.0  # a's head over a's own 4 candidates: right where a has the good one
    assert result["variants"]["listwise_t0.5"]["test_epdms_mean"] > 80  # the fit finds b's candidates too
    np.savez(works[1] / "runs" / "candidates_t0" / "test_set.npz", **{**b, "tokens": np.array(
        [f"x{i:03d}" for i in range(len(b["tokens"]))])})
    with pytest.raises(ValueError, match="test scenes are not those"):
        bench.main(["--work", str(works[0]), "--pool-with", str(works[1]), "--seeds", "1", "--folds", "2",
                    "--out", str(out)])
