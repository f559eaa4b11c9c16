"""bench/map_side_rules.py: the self-scoring rule recomposed with its map-side terms dropped or predicted."""
from __future__ import annotations

import json

import numpy as np
import pytest

from tests._bench_helpers import bench_module
from tests.test_collision_veto_bench import _work_folder


def _bench():
    return bench_module("map_side_rules")


def _world_rows(terms):
    """(N, K, 9) world rows in WORLD_KEYS order from {sub-score name: (N, K)}, the score recomposed by hand."""
    from bench.reranker_ceilings import WORLD_KEYS

    rows = np.zeros(terms["no_at_fault_collisions"].shape + (len(WORLD_KEYS),))
    for name, value in terms.items():
        rows[..., WORLD_KEYS.index(name)] = value
    product = terms["no_at_fault_collisions"] * terms["drivable_area_compliance"] * \
        terms["driving_direction_compliance"] * terms["traffic_light_compliance"]
    rows[..., -1] = product * (5 * terms["ego_progress"] + 5 * terms["time_to_collision_within_bound"]
                               + 2 * terms["lane_keeping"] + 2 * terms["history_comfort"]) / 14
    return rows


def _one_scene():
    """Three candidates of one scene: 0 fastest but off the road, 1 on the road but against the traffic's direction,
    2 slower and clean."""
    ones = np.ones((1, 3))
    terms = {name: ones.copy() for name in ("no_at_fault_collisions", "drivable_area_compliance",
                                            "driving_direction_compliance", "traffic_light_compliance",
                                            "time_to_collision_within_bound", "lane_keeping", "history_comfort")}
    terms["ego_progress"] = np.array([[1.0, 0.9, 0.7]])
    terms["drivable_area_compliance"][0, 0] = 0.0
    terms["driving_direction_compliance"][0, 1] = 0.5
    return terms


def test_the_recomposed_score_is_the_scorers():
    bench = _bench()
    terms = _one_scene()
    rows = _world_rows(terms)
    np.testing.assert_allclose(bench.compose_epdms(terms), rows[..., -1])
    np.testing.assert_allclose(bench.rule_scores(rows, rows, {}), rows[..., -1])
    lead = rows.copy()
    lead[..., -1] = 0.0  # the second world's score is recomposed from its terms, not read
    np.testing.assert_allclose(bench.rule_scores(rows, lead, {}), rows[..., -1])
    # a replaced term is the same in both worlds
    np.testing.assert_allclose(bench.rule_scores(rows, rows, {"dac": np.ones((1, 3))})[0, 0], 1.0)


def test_each_variant_changes_the_pick_as_its_term_says():
    bench = _bench()
    rows = _world_rows(_one_scene())
    predicted = {key: np.ones((1, 3)) for key in ("dac", "ddc", "tlc", "lk", "ep")}
    predicted["dac"] = np.array([[0.2, 0.9, 0.9]])  # the head believes the road edge, barely
    off = np.array([[0, 0, 0]])  # the BEV sees no off-road point at all
    picks = {name: int(np.argmax(value)) for name, value in bench.rule_variants(rows, rows, predicted, off).items()}
    assert picks["rule"] == 2                     # knows both failures
    assert picks["drop_dac"] == 0                 # blind to the road edge: the fastest
    assert picks["drop_ddc"] == 1                 # blind to the direction
    assert picks["drop_tlc"] == picks["drop_lk"] == 2
    assert picks["pred_dac"] == 2                 # 0.2 * 1.0 < 0.9 * 0.7
    assert picks["pred_ddc"] == 1                 # the head says every direction is fine
    assert picks["pred_ep"] == 2                  # equal predicted progress: the clean one
    assert picks["pred_map"] == 1 and picks["bev_dac"] == 0


def test_auc_is_the_mann_whitney_probability():
    bench = _bench()
    bad = np.array([True, True, False, False])
    assert bench.auc(np.array([3.0, 2.0, 1.0, 0.0]), bad) == 1.0
    assert bench.auc(np.array([0.0, 1.0, 2.0, 3.0]), bad) == 0.0
    assert bench.auc(np.ones(4), bad) == 0.5
    assert bench.auc(np.array([2.0, 0.0, 1.0, -1.0]), bad) == 0.75
    assert np.isnan(bench.auc(np.ones(3), np.zeros(3, dtype=bool)))


def test_the_bench_end_to_end_on_self_scorings_worlds(tmp_path):
    from pie_agent.candidate_scorer import fit_scorer, save_scorer

    bench = _bench()
    out = tmp_path / "map.json"
    with pytest.raises(SystemExit, match="no scored test set"):
        bench.main(["--work", str(tmp_path), "--out", str(out), "--threads", "1"])
    runs = _work_folder(tmp_path)
    with pytest.raises(SystemExit, match="no stored worlds.*self_scoring"):
        bench.main(["--work", str(tmp_path), "--out", str(out), "--threads", "1"])
    assert bench_module("self_scoring").main(["--work", str(tmp_path), "--out", str(tmp_path / "s.json"),
                                              "--threads", "1"]) == 0
    test = np.load(runs / "candidates_t0" / "test_set.npz")
    plain = fit_scorer(test["features"], test["epdms"], epochs=1).scorer  # no sub-score heads: cannot predict terms
    save_scorer(plain, runs / "candidates_t0_train" / "candidate_scorer_subscores.pt")
    with pytest.raises(SystemExit, match="no sub-score heads"):
        bench.main(["--work", str(tmp_path), "--out", str(out), "--threads", "1"])
    fit = fit_scorer(test["features"], test["epdms"], subscores=test["subscores"], epochs=3)
    save_scorer(fit.scorer, runs / "candidates_t0_train" / "candidate_scorer_subscores.pt")
    assert bench.main(["--work", str(tmp_path), "--out", str(out), "--threads", "1",
                       "--sources", "perceived_own_path,true"]) == 0
    result = json.loads(out.read_text())
    assert result["recomposition_max_error"] == 0.0 and result["scenes"] == 8
    picks, self_scoring = result["picks"], json.loads((tmp_path / "s.json").read_text())
    for source in ("perceived_own_path", "true"):  # the full rule is self_scoring's own pick
        assert picks[f"{source}_rule"]["test_epdms"] == self_scoring["picks"][f"{source}_rule"]["test_epdms"]
        assert picks[f"{source}_rule"]["minus_ensemble"]["scenes"] == 8
    # the lead braking to a stop catches the follower too, in the mean of the two worlds the stopping one wins
    assert picks["true_rule"]["test_epdms"] == 50.0 and picks["true_drop_dac"]["test_epdms"] == 50.0
    assert set(result["dac_predictors"]) == {"candidates_failing_dac", "auc_bev_off_drivable_count",
                                             "auc_subscore_head"}
    assert result["dac_predictors"]["candidates_failing_dac"] == 0.0  # no candidate leaves the road here
    with pytest.raises(SystemExit, match="no worlds of source 'lane'"):
        bench.main(["--work", str(tmp_path), "--out", str(out), "--threads", "1", "--sources", "lane"])
    with pytest.raises(SystemExit, match="--scenes -1"):
        bench.main(["--work", str(tmp_path), "--out", str(out), "--scenes", "-1"])
