"""bench/lead_braking_what_if.py: the hedged oracle by hand, and the whole script on a small world whose candidate
trajectories are scored in the world and in its flipped twin."""
from __future__ import annotations

import json
import os
import pickle

import numpy as np
import pytest

from _bench_helpers import bench_module


def _bench():
    return bench_module("lead_braking_what_if")


def test_the_hedged_oracle_picks_the_best_mean_over_both_futures():
    bench = _bench()
    actual = np.array([[1.0, 0.6, 0.0], [0.5, 1.0, 0.8], [0.3, 0.7, 0.1]])
    twin = np.array([[0.2, 0.9, 1.0], [0.5, 0.0, 0.9], [0.3, 0.7, 0.1]])  # the last scene has no lead: unchanged
    lead, brakes = np.array([True, True, False]), np.array([True, False, False])
    assert list(bench.hedged_choice(actual, twin, lead)) == [1, 2, 1]  # means 0.75 and 0.85 beat the oracle's 0.6, 0.5
    report = bench.what_if_report(actual, twin, lead, brakes, {"head": np.array([2, 0, 0])})
    every = report["all"]
    assert every["scenes"] == 3
    assert every["oracle"]["epdms"] == pytest.approx(100 * 2.7 / 3, abs=0.01)
    assert every["oracle"]["twin_epdms"] == pytest.approx(100 * 0.9 / 3, abs=0.01)  # 0.2, 0.0, 0.7
    assert every["hedged_oracle"]["epdms"] == pytest.approx(100 * 2.1 / 3, abs=0.01)  # 0.6, 0.8, 0.7
    assert every["head"]["epdms"] == pytest.approx(100 * 0.8 / 3, abs=0.01)
    assert every["knowing_the_lead_is_worth"] == pytest.approx(20.0, abs=0.01)
    assert every["knowable_gap"]["head"] == pytest.approx(70.0 - 26.67, abs=0.02)
    assert report["lead_brakes"]["oracle"] == {"epdms": 100.0, "twin_epdms": 20.0, "points_of_all": 33.33}
    assert report["lead_drives_on"]["hedged_oracle"]["epdms"] == pytest.approx(80.0)
    assert report["no_lead"]["knowing_the_lead_is_worth"] == 0.0
    with pytest.raises(ValueError, match="shapes"):
        bench.what_if_report(actual, twin[:2], lead, brakes, {})
    with pytest.raises(ValueError, match="without a lead"):
        bench.what_if_report(actual, twin, lead, np.array([True, False, True]), {})


def test_the_script_scores_the_candidates_in_the_flipped_twin(tmp_path, monkeypatch):
    from navsim_ext.evaluation import SceneSplit
    from navsim_ext.pdm.caching import cache_split
    from navsim_ext.synthetic.generator import GeneratorConfig, generate
    from pie_agent.candidate_selection import CandidateSet, score_candidates
    from pie_agent.pipeline import split_filter

    world = tmp_path / "world"
    rows = generate(GeneratorConfig(out_dir=str(world), num_scenes=10, seed=5, cameras=False, lidar=False,
                                    test_logs=6), workers=1, progress=False)
    test_rows = [r for r in rows if r["split"] == "test"]
    assert any(r["lead_vehicle"] for r in test_rows), "the test split needs a scene with a lead vehicle"
    monkeypatch.setenv("NUPLAN_MAPS_ROOT", str(world / "maps"))
    split = SceneSplit(str(world / "navsim_logs" / "synthetic"), split_filter(world, "test"))
    assert not cache_split(split, str(tmp_path / "cache"), worker="sequential", show_progress=False)["failed"]
    tokens, poses = [], []
    for row in test_rows:  # three candidates: stop, constant speed, 1.5 x the speed, straight ahead
        with open(world / "navsim_logs" / "synthetic" / f"{row['log_name']}.pkl", "rb") as handle:
            speed = float(pickle.load(handle)[3]["ego_dynamic_state"][0])
        times = 0.5 * np.arange(1, 9)
        poses.append(np.stack([np.stack([f * speed * times, 0 * times, 0 * times], axis=-1) for f in (0.0, 1.0, 1.5)]))
        tokens.append(row["token"])
    found = CandidateSet(tokens=tokens, candidates=np.stack(poses), scores=np.tile([0.2, 0.5, 0.3], (len(tokens), 1)),
                         off_drivable=np.zeros((len(tokens), 3), np.int64), features=np.zeros((len(tokens), 3, 1)))
    epdms = score_candidates(found, tmp_path / "scored", str(tmp_path / "cache"), split)
    candidates = tmp_path / "candidates_t0"
    candidates.mkdir()
    np.savez(candidates / "test_set.npz", tokens=np.asarray(tokens), candidates=found.candidates, scores=found.scores,
             off_drivable=found.off_drivable, features=found.features, epdms=epdms)
    np.savez(candidates / "matrix.npz", tokens=np.asarray(tokens), learned=np.zeros(len(tokens), np.int64),
             test_epdms=epdms, scores=found.scores)
    out = tmp_path / "what_if.json"
    assert _bench().main(["--world", str(world), "--candidates", str(candidates), "--workers", "1",
                          "--out", str(out)]) == 0
    result = json.loads(out.read_text())
    leads = sum(bool(r["lead_vehicle"]) for r in test_rows)
    assert result["scenes"] == len(tokens) and result["scenes_with_a_lead"] == leads
    assert result["leads_braking_in_the_test_logs"] == sum(bool(r["lead_brake_planned"]) for r in test_rows)
    assert result["no_lead_scenes_scored_differently"] == 0
    every = result["groups"]["all"]
    assert every["oracle"]["epdms"] == pytest.approx(100 * epdms.max(axis=1).mean(), abs=0.01)
    assert every["learned"]["epdms"] == pytest.approx(100 * epdms[:, 0].mean(), abs=0.01)  # the stop candidate
    assert every["head"]["epdms"] == pytest.approx(100 * epdms[:, 1].mean(), abs=0.01)
    assert every["hedged_oracle"]["epdms"] <= every["oracle"]["epdms"] + 1e-9
    assert result["groups"]["no_lead"]["scenes"] == len(tokens) - leads
    assert (candidates / "what_if" / "world" / "navsim_logs").is_dir()
    with np.load(candidates / "what_if" / "what_if_scenes.npz") as scenes:
        assert np.array_equal(scenes["epdms"], epdms) and scenes["twin_epdms"].shape == epdms.shape
        assert int(scenes["lead"].sum()) == leads and np.array_equal(scenes["learned"], np.zeros(len(tokens)))
    with pytest.raises(FileNotFoundError, match="test_set.npz"):
        _bench().main(["--world", str(world), "--candidates", str(tmp_path), "--out", str(out)])
    assert os.environ["NUPLAN_MAPS_ROOT"]  # the script points it at the twin's maps (monkeypatch restores it)
