"""bench/self_scoring.py and forecast_worlds.perceived_cache: worlds built from perceived boxes, on hand-built scenes."""
from __future__ import annotations

import copy

import numpy as np
import pytest

from tests._bench_helpers import bench_module
from tests._pdm_helpers import make_scene


def _bench():
    return bench_module("self_scoring")


def _relative(cache, k: int):
    """Object ``k``'s frame-0 box and velocity (from its first 0.1 s) in the ego frame: what a perfect head says."""
    x0, y0, h0 = cache.ego_state[:3]
    back = np.array([[np.cos(h0), np.sin(h0)], [-np.sin(h0), np.cos(h0)]])
    box0, box1 = cache.object_corners[0, k], cache.object_corners[1, k]
    front = (box0[0] + box0[3] - box0[1] - box0[2]) / 2.0
    state = np.r_[back @ (box0.mean(axis=0) - [x0, y0]), np.arctan2(front[1], front[0]) - h0,
                  np.linalg.norm(box0[0] - box0[1]), np.linalg.norm(box0[0] - box0[3])]
    return state, back @ ((box1.mean(axis=0) - box0.mean(axis=0)) / 0.1)


def _rotated_scene(objects):
    """make_scene's lanes and objects seen from an ego at (5, 2) heading 0.3 rad (the scorer only reads the
    cache's ego_state for the frame, so the rotation is exercised without moving the map)."""
    cache = make_scene(objects)
    cache = copy.copy(cache)
    cache.ego_state = cache.ego_state.copy()
    cache.ego_state[:3] = (5.0, 2.0, 0.3)
    return cache


def test_perfect_perception_rebuilds_the_current_objects_and_their_constant_velocity_world():
    from bench.forecast_worlds import frozen_world, perceived_cache

    t = np.arange(41) * 0.1
    lead = {"xs": 20.0 + 8.0 * t, "ys": 6.0 * t, "heading": np.arctan2(6.0, 8.0), "speed": 10.0}
    cache = _rotated_scene([lead, {"x": 40.0, "y": -3.0, "heading": 2.0, "length": 5.0, "width": 2.2}])
    states, velocities = zip(*(_relative(cache, k) for k in range(2)))
    perceived = perceived_cache(cache, np.array(states), np.array(velocities))
    np.testing.assert_allclose(perceived.object_corners[:2], cache.object_corners[:2], atol=1e-9)
    assert perceived.object_present[:2].all() and not perceived.object_present[2:].any()
    assert perceived.object_tokens == ["perceived_0", "perceived_1"] and perceived.object_types.tolist() == [0, 0]
    np.testing.assert_allclose(perceived.object_first_speed, [10.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(frozen_world(perceived, None).object_corners, frozen_world(cache, None).object_corners,
                               atol=1e-9)
    assert cache.object_tokens == ["obj0", "obj1"]  # the original is untouched
    empty = perceived_cache(cache, np.zeros((0, 5)), np.zeros((0, 2)))
    assert empty.object_corners.shape == (41, 0, 4, 2) and frozen_world(empty, 3.0).object_present.shape == (41, 0)
    with pytest.raises(ValueError, match="2 boxes but 1 velocities"):
        perceived_cache(cache, np.array(states), np.array(velocities[:1]))


def _ramming_scene():
    """A lead 20 m ahead at 8 m/s and a parked cone-free road; candidates: keep 8 m/s (safe), 15 m/s (hits it)."""
    t = np.arange(41) * 0.1
    cache = make_scene([{"xs": 20.0 + 8.0 * t, "ys": np.zeros(41), "speed": 8.0}], ego_speed=8.0)
    times = 0.5 * np.arange(1, 9)
    follow = np.stack([8.0 * times, 0 * times, 0 * times], axis=1)
    ram = np.stack([15.0 * times, 0 * times, 0 * times], axis=1)
    return cache, np.stack([follow, ram])


def test_scene_worlds_see_what_is_perceived_and_nothing_else():
    bench = _bench()
    cache, candidates = _ramming_scene()
    state, velocity = _relative(cache, 0)
    seen = bench.scene_worlds(cache, candidates, 0, state[None], velocity[None])
    assert set(seen) == {f"{objects}_{world}" for objects in bench.SOURCES for world in ("cv", "lead_brake")}
    for name in set(bench.SOURCES) - {"true"}:  # one vehicle, seen exactly
        for world in ("cv", "lead_brake"):
            np.testing.assert_allclose(seen[f"{name}_{world}"], seen[f"true_{world}"], atol=1e-9)
    nc = bench.NC
    assert seen["true_cv"][:, nc].tolist() == [1.0, 0.0]  # the fast candidate runs into the lead
    assert seen["true_lead_brake"][0, nc] == 0.0  # a lead that stops catches even the follower
    blind = bench.scene_worlds(cache, candidates, 0, np.zeros((0, 5)), np.zeros((0, 2)))
    assert blind["perceived_cv"][:, nc].tolist() == [1.0, 1.0]  # missed: nothing to hit
    assert blind["found_true_cv"][:, nc].tolist() == [1.0, 1.0]  # nothing found, nothing of the truth kept
    np.testing.assert_allclose(blind["true_cv"], seen["true_cv"])
    # found 1.5 m off and believed standing: the found truth is the true lead, at PIE's velocity it stands
    off = bench.scene_worlds(cache, candidates, 0, (state + [1.5, 0, 0, 0, 0])[None], np.zeros((1, 2)))
    np.testing.assert_allclose(off["found_true_cv"], seen["true_cv"], atol=1e-9)
    assert off["found_true_pie_velocity_cv"][:, nc].tolist() == [0.0, 0.0]  # both run into a standing lead
    far = bench.scene_worlds(cache, candidates, 0, (state + [2.5, 0, 0, 0, 0])[None], velocity[None])
    assert far["found_true_cv"][:, nc].tolist() == [1.0, 1.0]  # beyond the 2 m match radius: a miss


def test_own_path_leads_follow_the_ego_plan_even_when_it_stands_still():
    bench = _bench()
    from bench.forecast_worlds import route_leads

    cache = make_scene([{"x": 30.0, "y": 0.2}, {"x": 30.0, "y": 6.0}, {"x": 55.0, "y": 0.0}], ego_speed=0.0)
    still = np.zeros((8, 3))
    line = bench.own_path_line(cache, still)
    np.testing.assert_allclose(line[[0, -1], :2], [[0.0, 0.0], [bench.OWN_PATH_REACH, 0.0]], atol=1e-9)
    assert route_leads(cache, line=line).tolist() == [True, False, True]
    times = 0.5 * np.arange(1, 9)  # a plan swerving 5 m left: the car in the left lane is now its lead
    left = np.stack([6.0 * times, 5.0 * np.minimum(times / 2.0, 1.0), 0 * times], axis=1)
    assert route_leads(cache, line=bench.own_path_line(cache, left)).tolist()[:2] == [False, True]


def test_picks_rank_by_the_mean_world_and_gate_on_collisions_in_either():
    bench = _bench()
    k, rows = 3, len(bench.WORLD_KEYS)
    cv, lead = np.ones((1, k, rows)), np.ones((1, k, rows))
    cv[0, :, bench.EPDMS], lead[0, :, bench.EPDMS] = [0.9, 0.8, 0.2], [0.1, 0.6, 0.9]
    lead[0, 0, bench.NC] = 0.0  # the first collides only when the lead brakes
    worlds = {f"{name}_{world}": value for name in bench.SOURCES for world, value in (("cv", cv), ("lead_brake", lead))}
    scores, learned = np.array([[0.5, 0.2, 0.3]]), np.array([[3.0, 1.0, 2.0]])
    chosen = bench.picks(worlds, scores, learned)
    assert chosen["perceived_rule"].tolist() == [1]  # mean 0.5 / 0.7 / 0.55
    assert chosen["learned_nc_gate_true"].tolist() == [2] and chosen["head_nc_gate_true"].tolist() == [2]
    cv[0, :, bench.NC] = 0.0  # nothing is safe: the gate passes every candidate
    chosen = bench.picks(worlds, scores, learned)
    assert chosen["learned_nc_gate_perceived"].tolist() == [0] and chosen["head_nc_gate_perceived"].tolist() == [0]


def test_detections_keep_the_confident_boxes_and_perception_refuses_another_token_list(tmp_path):
    bench = _bench()
    kept = {"dense_agent_states": np.arange(20.0).reshape(1, 4, 5), "dense_agent_labels": np.array([[2.0, -2.0, 0.1,
                                                                                                     -30.0]]),
            "dense_agent_velocities": np.ones((1, 4, 2))}
    states, velocities = bench.detections(kept, 0, "dense_", 0.5)
    np.testing.assert_array_equal(states, kept["dense_agent_states"][0, [0, 2]])
    assert velocities.shape == (2, 2)
    folder = tmp_path / "runs" / "candidates_t0"
    folder.mkdir(parents=True)
    np.savez(folder / "perception.npz", tokens=np.asarray(["a", "b"]), **kept)
    test = {"tokens": np.asarray(["a", "b"]), "candidates": np.zeros((2, 1, 8, 3))}
    assert set(bench.perception(tmp_path, "t0", "unused.ckpt", "small", test)) == set(kept)
    with pytest.raises(SystemExit, match="perception.npz: its tokens are not those"):
        bench.perception(tmp_path, "t0", "unused.ckpt", "small", {**test, "tokens": np.asarray(["a", "c"])})


def _must_not_score(*args, **kwargs):
    raise AssertionError("scored again although the worlds were kept")


def test_by_scene_kind_splits_the_picks_by_site_and_manoeuvre(tmp_path):
    analysis = bench_module("self_scoring_analysis")
    (tmp_path / "world" / "metadata").mkdir(parents=True)
    (tmp_path / "world" / "metadata" / "scenes.csv").write_text(
        "token,site,ego_maneuver\na,curve,\nb,curve,nudge\nc,straight,\n")
    picked = {"oracle": np.array([1.0, 1.0, 0.8]), "learned": np.array([0.0, 1.0, 0.8])}
    ones = {"drivable_area_compliance": 1.0, "no_at_fault_collisions": 1.0, "ego_progress": 1.0}
    subscores = {"oracle": [ones] * 3, "learned": [{**ones, "drivable_area_compliance": 0.0}, ones, ones]}
    out = analysis.by_scene_kind(tmp_path, ["a", "b", "c"], picked, subscores, names=("oracle", "learned", "absent"))
    assert out["site=curve"]["scenes"] == 2 and out["site=curve"]["score"] == {"oracle": 100.0, "learned": 50.0}
    assert out["site=curve"]["drivable_area_compliance"]["learned"] == 50.0
    assert out["site=curve"]["gap_points"]["learned"] == pytest.approx(100.0 / 3, abs=0.01)  # of all 3 scenes
    assert out["site=straight"]["gap_points"]["learned"] == 0.0 and out["ego_maneuver=nudge"]["scenes"] == 1


def test_drivable_agreement_counts_what_the_bev_sees_of_the_true_maps_failures():
    from pie_agent.candidate_scorer import LAYOUTS

    analysis = bench_module("self_scoring_analysis")
    layout = next(names for names in LAYOUTS if "tracked_off_steps" in names)
    features = np.zeros((2, 3, len(layout)), np.float32)
    features[0, :2, layout.index("tracked_off_steps")] = [0.2, 0.1]  # scene 0: the BEV sees candidates 0, 1 off
    features[1, 2, layout.index("tracked_off_steps")] = 0.5  # scene 1: candidate 2
    true_dac = np.array([[0.0, 1.0, 0.0], [1.0, np.nan, 0.0]])  # NaN: undefined, not a failure
    groups = {"all": np.array([True, True]), "second": np.array([False, True])}
    out = analysis.drivable_agreement(features, true_dac, groups, {"learned": np.array([2, 2])})
    assert {k: out["all"][k] for k in ("candidates", "true_off", "bev_off", "both")} == {
        "candidates": 6, "true_off": 3, "bev_off": 3, "both": 2}
    assert out["all"]["recall"] == pytest.approx(2 / 3, abs=1e-3) and out["second"]["precision"] == 1.0
    assert out["all"]["learned_pick"]["true_off"] == 2 and out["all"]["learned_pick"]["both"] == 1
    with pytest.raises(ValueError, match="tracked_off_steps"):
        analysis.drivable_agreement(np.zeros((1, 1, len(LAYOUTS[0]))), np.ones((1, 1)), groups)


def test_the_bench_end_to_end_on_a_hand_built_work_folder(tmp_path):
    """Ten copies of the ramming scene as a learning-bench folder: scored sets, a re-ranker, metric caches and a
    perception file that sees the lead exactly; the head prefers the candidate that rams it."""
    import json

    from navsim_ext.pdm.cache import save_metric_cache
    from pie_agent.candidate_scorer import EGO_HISTORY_NAMES, FEATURE_NAMES, SUBSCORE_NAMES, fit_scorer, save_scorer

    bench = _bench()
    cache, candidates = _ramming_scene()
    n, runs = 10, tmp_path / "runs"
    tokens = [f"s{i}" for i in range(n)]
    for root in ("metric_cache_v2", "metric_cache_scorer_train_v2"):
        for token in tokens:
            (runs / root / "log" / "unknown" / token).mkdir(parents=True)
            save_metric_cache(cache, runs / root / "log" / "unknown" / token / "metric_cache.pkl")
    features = np.random.default_rng(0).normal(size=(n, 2, len(FEATURE_NAMES + EGO_HISTORY_NAMES))).astype(np.float32)
    epdms = np.tile([0.9, 0.0], (n, 1))
    subscores = np.ones((n, 2, len(SUBSCORE_NAMES)))
    subscores[:, 1, SUBSCORE_NAMES.index("no_at_fault_collisions")] = 0.0
    scored = {"tokens": np.asarray(tokens), "candidates": np.repeat(candidates[None], n, axis=0),
              "scores": np.tile([0.2, 0.8], (n, 1)), "off_drivable": np.zeros((n, 2)), "features": features,
              "epdms": epdms, "subscores": subscores}
    state, velocity = _relative(cache, 0)
    kept = {"dense_agent_states": np.tile(np.stack([state, state + 9.0]), (n, 1, 1)),
            "dense_agent_labels": np.tile([4.0, -30.0], (n, 1)),  # the second box is not believed
            "dense_agent_velocities": np.tile(np.stack([velocity, velocity]), (n, 1, 1)),
            "agent_states": np.zeros((n, 1, 5)), "agent_labels": np.full((n, 1), -30.0),
            "agent_velocities": np.zeros((n, 1, 2))}
    for folder, name in (("candidates_t0", "test_set.npz"), ("candidates_t0_train", "training_set.npz")):
        (runs / folder).mkdir()
        np.savez(runs / folder / name, **scored)
        np.savez(runs / folder / "perception.npz", tokens=np.asarray(tokens), **kept)
    save_scorer(fit_scorer(features, epdms, epochs=5).scorer, runs / "candidates_t0_train" / "candidate_scorer.pt")
    out = tmp_path / "self_scoring.json"
    assert bench.main(["--work", str(tmp_path), "--out", str(out), "--fit-seeds", "1", "--threads", "1"]) == 0
    result = json.loads(out.read_text())
    assert result["perception"] == {"detected_per_scene": 1.0, "true_vehicles_per_scene": 1.0,
                                    "scenes_with_route_lead": n, "route_lead_found": n, "route_lead_invented": 0}
    picks = result["picks"]
    assert picks["head"]["test_epdms"] == 0.0 and picks["oracle"]["test_epdms"] == 90.0
    for source in bench.SOURCES:  # the lead is seen exactly: every world sees the ramming
        assert picks[f"{source}_rule"]["test_epdms"] == 90.0 and picks[f"{source}_rule"]["nc"] == 100.0
        assert picks[f"{source}_rule"]["minus_head"]["mean_difference"] == pytest.approx(90.0)
    assert picks["head"]["by_route_lead"] == {"lead": 0.0}
    assert picks["head"]["by_route_lead_subscores"]["lead"]["no_at_fault_collisions"] == 0.0
    assert picks["oracle"]["by_route_lead_subscores"]["lead"]["no_at_fault_collisions"] == 100.0
    variants = result["fits"]["variants"]
    assert set(variants) == set(bench_module("self_scoring_analysis").VARIANTS)
    assert variants["+perceived_worlds_all"]["columns_added"] == 2 * len(bench.WORLD_KEYS)
    assert variants["+perceived_worlds_dac"]["columns"] == ["perceived_cv/drivable_area_compliance",
                                                            "perceived_lead_brake/drivable_area_compliance"]
    assert result["by_scene_kind"] == {}  # no world/metadata/scenes.csv in this folder
    for truth in ("scored", "true_map"):  # every candidate stays on the road: nothing for the BEV to find
        agreement = result["drivable_agreement"][truth]["all"]
        assert agreement["candidates"] == 2 * n and agreement["true_off"] == 0 and agreement["recall"] is None
    # the scored worlds were kept: a rerun reads them instead of scoring again
    saved = sorted(p.name for p in (runs / "candidates_t0" / "self_scoring").iterdir())
    assert saved == ["worlds_metric_cache_v2_dense_0.5_10.npz"]
    assert (runs / "candidates_t0_train" / "self_scoring" / "worlds_metric_cache_scorer_train_v2_dense_0.5_10.npz"
            ).is_file()
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(bench, "all_scene_worlds", _must_not_score)
        assert bench.main(["--work", str(tmp_path), "--out", str(out), "--fit-seeds", "1", "--threads", "1"]) == 0
    assert json.loads(out.read_text())["picks"] == result["picks"]
    # the agent head's boxes are all unbelieved: that perception sees no lead
    assert bench.main(["--work", str(tmp_path), "--out", str(out), "--boxes", "query", "--threads", "1"]) == 0
    blind = json.loads(out.read_text())
    assert blind["perception"]["route_lead_found"] == 0 and blind["fits"] == {}
    assert blind["picks"]["true_rule"]["test_epdms"] == 90.0
    # another dense decode reads (and keys its worlds by) its own perception file: here one that believes no box
    np.savez(runs / "candidates_t0" / "perception_r2.5.npz", tokens=np.asarray(tokens[::-1]), **kept)
    with pytest.raises(SystemExit, match="perception_r2.5.npz: its tokens"):  # the file exists, other scenes
        bench.main(["--work", str(tmp_path), "--out", str(out), "--dense-decode-radius", "2.5", "--threads", "1"])
    np.savez(runs / "candidates_t0" / "perception_r2.5.npz", tokens=np.asarray(tokens),
             **{**kept, "dense_agent_labels": np.full((n, 2), -30.0)})
    assert bench.main(["--work", str(tmp_path), "--out", str(out), "--dense-decode-radius", "2.5",
                       "--threads", "1"]) == 0
    decoded = json.loads(out.read_text())
    assert decoded["dense_decode_radius_m"] == 2.5 and decoded["perception"]["route_lead_found"] == 0
    assert (runs / "candidates_t0" / "self_scoring" / "worlds_metric_cache_v2_dense_0.5_10_r2.5.npz").is_file()
    # bench/costly_misses.py on the same folder: with the exact lead nothing is missed; in the world where the lead's
    # box is not believed, the found-only rule rams it and the true-vehicles rule does not, in all ten scenes
    costly = bench_module("costly_misses")
    assert costly.main(["--work", str(tmp_path), "--out", str(tmp_path / "c.json")]) == 0
    assert json.loads((tmp_path / "c.json").read_text())["summary"]["scenes"] == 0
    assert costly.main(["--work", str(tmp_path), "--dense-decode-radius", "2.5", "--out", str(tmp_path / "c.json")]) == 0
    missed = json.loads((tmp_path / "c.json").read_text())
    assert missed["found_true_rule_collides"] == n and missed["true_vehicles_rule_collides"] == 0
    assert missed["summary"]["seen_not_believed"] == n and missed["summary"]["in_ego_lane_ahead"] == n
    assert all(row["box_m"] == pytest.approx(0.0, abs=1e-6) for row in missed["scenes"])
    assert result["dense_decode_radius_m"] is None  # the first run: the checkpoint's own decode
    for bad in ("-1", "inf", "nan"):
        with pytest.raises(SystemExit, match="--dense-decode-radius"):
            bench.main(["--work", str(tmp_path), "--out", str(out), "--dense-decode-radius", bad])
    # LiDAR-measured velocities: their own perception file and worlds, the same boxes
    with pytest.MonkeyPatch.context() as patch:  # no such file and no checkpoint: a seeded pass would be needed
        files = bench_module("bench.perception_files")  # the module self_scoring's perception() lives in
        patch.setattr(files, "_seeded_pass", lambda *a, **k: (_ for _ in ()).throw(RuntimeError("seeded pass")))
        patch.setattr(files, "_agent", lambda *a, **k: None)
        with pytest.raises(RuntimeError, match="seeded pass"):
            bench.main(["--work", str(tmp_path), "--out", str(out), "--lidar-velocity-search", "5", "--threads", "1"])
    np.savez(runs / "candidates_t0" / "perception_lv5.npz", tokens=np.asarray(tokens), **kept)
    assert bench.main(["--work", str(tmp_path), "--out", str(out), "--lidar-velocity-search", "5",
                       "--threads", "1"]) == 0
    measured = json.loads(out.read_text())
    assert measured["dense_velocity_lidar_search_m"] == 5.0 and measured["dense_decode_radius_m"] is None
    assert measured["picks"] == result["picks"]  # the same velocities as the checkpoint's own: the same picks
    assert (runs / "candidates_t0" / "self_scoring" / "worlds_metric_cache_v2_dense_0.5_10_lv5.npz").is_file()
    # bench/velocity_error.py: the exact velocity against one 2 m/s off, for the one matched lead per scene
    np.savez(runs / "candidates_t0" / "perception_lv5.npz", tokens=np.asarray(tokens),
             **{**kept, "dense_agent_velocities": kept["dense_agent_velocities"] + np.array([2.0, 0.0])})
    errors = bench_module("velocity_error")
    assert errors.main(["--work", str(tmp_path), "--lidar-velocity-search", "5", "--out", str(tmp_path / "v.json")]) == 0
    groups = json.loads((tmp_path / "v.json").read_text())["groups"]
    assert groups["all"]["vehicles"] == n and groups["route_leads"]["vehicles"] == n
    assert groups["all"]["network"]["mean_error"] == pytest.approx(0.0, abs=1e-3)
    assert groups["all"]["lidar"]["mean_error"] == pytest.approx(2.0, abs=1e-3)
    for bad in ("0", "-2", "inf"):
        with pytest.raises(SystemExit, match="--lidar-velocity-search"):
            bench.main(["--work", str(tmp_path), "--out", str(out), "--lidar-velocity-search", bad])


def test_a_dense_decode_radius_reaches_the_agent_config(tmp_path, monkeypatch):
    """The option changes the agent's decode only: the stored config otherwise, the anchors and start kept."""
    import pie_agent.agent as agent_module

    bench = bench_module("bench.perception_files")  # where the agent for the perception pass is built
    built = []

    class _Recorder:
        def __init__(self, config, checkpoint_path):
            built.append((config, checkpoint_path))

        def initialize(self):
            pass

    monkeypatch.setattr(agent_module, "PIEAgent", _Recorder)
    monkeypatch.setattr(agent_module, "stored_config", lambda path: {"preset": "small", "dense_agent_head": True})
    bench._agent(tmp_path, "t0", "x.ckpt", "small", 2.5)
    bench._agent(tmp_path, "t3", "x.ckpt", "small")
    bench._agent(tmp_path, "t0", "x.ckpt", "small", lidar_search=5.0)
    assert built[0][0]["dense_decode_radius_m"] == 2.5 and built[0][0]["dense_agent_head"] is True
    assert "dense_decode_radius_m" not in built[1][0] and built[1][0]["inference_start_timestep"] == 3
    assert "dense_velocity_lidar_search_m" not in built[0][0] and "dense_velocity_lidar_search_m" not in built[1][0]
    assert built[2][0]["dense_velocity_lidar_search_m"] == 5.0 and "dense_decode_radius_m" not in built[2][0]
    assert bench.decode_tag(None) == "" and bench.decode_tag(2.5) == "_r2.5" and bench.decode_tag(0.0) == "_r0"
    assert bench.decode_tag(None, 5.0) == "_lv5" and bench.decode_tag(2.5, 3.0) == "_r2.5_lv3"
