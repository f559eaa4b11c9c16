"""pie_agent.collision_veto: candidates that hit PIE's own boxes, by NAVSIM's at-fault rules without the map, checked
against the scorer on hand-built scenes; and the veto in PIEModel."""
import numpy as np
import pytest
import torch

from pie_agent.collision_veto import (colliding_batch, colliding_candidates, contact_times, forecast_corners,
                                      own_path_leads, travelled, veto_scores)
from pie_agent.config import PIEConfig

TIMES = 0.5 * np.arange(1, 9)


def _straight(speed, y=0.0):
    """(8, 3) poses at constant ``speed`` along x (``y`` to the left)."""
    return np.stack([speed * TIMES, np.full(8, y), np.zeros(8)], axis=1)


def _stopping(speed):
    """(8, 3) poses slowing from ``speed`` to a stop at 4 m/s^2."""
    return np.stack([travelled(np.array([speed]), TIMES, 4.0)[:, 0], np.zeros(8), np.zeros(8)], axis=1)


def _history(speed):
    return np.array([[0.0, 0.0, 0.0, speed, 0.0, 0.0, 0.0]])


def _box(x, y=0.0, heading=0.0, length=4.5, width=2.0):
    return np.array([[x, y, heading, length, width]])


def test_travelled_and_forecast_by_hand():
    distance = travelled(np.array([6.0, 0.0]), np.array([0.0, 1.0, 2.0, 3.0]), 3.0)
    np.testing.assert_allclose(distance[:, 0], [0.0, 4.5, 6.0, 6.0])  # stops after 2 s, 6 m
    np.testing.assert_allclose(distance[:, 1], 0.0)
    np.testing.assert_allclose(travelled(np.array([6.0]), np.array([2.0]), 0.0), [[12.0]])
    corners = forecast_corners(_box(10.0, heading=0.5), np.array([[0.0, 2.0]]), times=np.array([0.0, 1.5]))
    np.testing.assert_allclose(corners[1] - corners[0], np.tile([0.0, 3.0], (1, 4, 1)))  # along the velocity
    braked = forecast_corners(_box(10.0), np.array([[6.0, 0.0]]), np.array([True]), 3.0, np.array([3.0]))
    np.testing.assert_allclose(braked[0].mean(axis=1), [[16.0, 0.0]])


def test_a_braking_lead_vetoes_the_follower_that_constant_velocity_lets_through():
    candidates = np.stack([_straight(10.0), _stopping(10.0)])
    lead, velocity = _box(25.0), np.array([[10.0, 0.0]])
    cv_only = colliding_candidates(candidates, _history(10.0), lead, velocity, lead_brake=0.0)
    assert cv_only.tolist() == [False, False]  # same speed, 25 m apart: nothing happens
    assert colliding_candidates(candidates, _history(10.0), lead, velocity).tolist() == [True, False]
    # the lead is a lead only along the path: the same box 4 m to the side, or facing the ego, is not braked
    for other in (_box(25.0, y=4.0), _box(25.0, heading=np.pi)):
        assert own_path_leads(other, candidates[0]).tolist() == [False]
    assert own_path_leads(_box(-10.0), candidates[0]).tolist() == [False]  # behind
    assert own_path_leads(_box(70.0, y=1.0), candidates[0]).tolist() == [True]  # past the 4 s, on the extension


def test_contact_times_are_the_first_at_fault_contact_and_the_veto_reads_them():
    from navsim_ext.pdm.ego_comfort import simulate_candidates
    from navsim_ext.pdm.geometry import ego_corners

    candidates = np.stack([_straight(10.0), _stopping(10.0), _straight(10.0, y=6.0)])
    lead, velocity = _box(25.0), np.array([[10.0, 0.0]])
    times = contact_times(candidates, _history(10.0), lead, velocity, brakes=(0.0, 1.5, 3.0, 5.0, 8.0))
    assert times.shape == (5, 3) and np.isinf(times[0]).all()  # at the same speed nothing happens
    assert np.isinf(times[1, 0])  # 1.5 m/s^2: the gap closes to ~7 m in the 4 s, no contact
    assert np.isinf(times[:, 1:]).all()  # the stopping candidate and the one in the next lane never touch it
    # the first contact by hand: the lead's rear edge against the ego's front edge, from the simulated path
    simulated = simulate_candidates(candidates[:1], _history(10.0))
    front = ego_corners(simulated)[0, :, :4, 0].max(axis=1)  # (41,) the ego's front x
    for row, brake in ((2, 3.0), (3, 5.0), (4, 8.0)):
        rear = 25.0 - 2.25 + travelled(np.array([10.0]), np.arange(41) * 0.1, brake)[:, 0]
        assert times[row, 0] == pytest.approx(0.1 * np.argmax(front >= rear))
    assert times[4, 0] < times[3, 0] < times[2, 0] < 4.0  # a harder brake: an earlier contact
    vetoed = colliding_candidates(candidates, _history(10.0), lead, velocity, lead_brake=3.0)
    np.testing.assert_array_equal(vetoed, np.isfinite(times[[0, 2]]).any(axis=0))
    none = contact_times(candidates, _history(10.0), np.zeros((0, 5)), np.zeros((0, 2)))
    assert none.shape == (2, 3) and np.isinf(none).all()
    with pytest.raises(ValueError, match="brake"):
        contact_times(candidates, _history(10.0), lead, velocity, brakes=(0.0, np.nan))


def test_who_is_at_fault_follows_navsim():
    fast = np.stack([_straight(10.0)])
    # hit from behind by a faster car: not the ego's fault
    assert colliding_candidates(fast, _history(10.0), _box(-12.0), np.array([[20.0, 0.0]])).tolist() == [False]
    # a stopped car ahead: the ego's fault
    assert colliding_candidates(fast, _history(10.0), _box(20.0), np.zeros((1, 2))).tolist() == [True]
    # an ego that stands still is never at fault, even when a car drives into its front
    still = np.zeros((1, 8, 3))
    assert colliding_candidates(still, _history(0.0), _box(20.0, heading=np.pi), np.array([[-8.0, 0.0]])).tolist() \
        == [False]
    # a car drifting into the ego's side: at fault only when side contacts count (the map would tell)
    side, drift = _box(1.5, y=3.2, length=3.0), np.array([[10.0, -1.0]])
    assert colliding_candidates(fast, _history(10.0), side, drift, lateral_at_fault=True).tolist() == [True]
    assert colliding_candidates(fast, _history(10.0), side, drift, lateral_at_fault=False).tolist() == [False]
    # a box on the ego now (a false detection of itself) is dropped, as the scorer drops such tracks
    assert colliding_candidates(fast, _history(10.0), _box(1.5), np.zeros((1, 2))).tolist() == [False]
    assert colliding_candidates(fast, _history(10.0), np.zeros((0, 5)), np.zeros((0, 2))).tolist() == [False]


def test_verdicts_equal_the_scorers_on_the_true_map_for_an_ego_in_its_lane():
    """Random boxes around an ego that keeps to its lane (so the map's lateral rule says not at fault): the veto
    without side contacts gives the scorer's NC verdict in the constant-velocity world of the same boxes."""
    from bench.forecast_worlds import frozen_world, perceived_cache
    from bench.reranker_ceilings import WORLD_KEYS, _scored
    from tests._pdm_helpers import make_scene

    rng = np.random.default_rng(3)
    cache = make_scene([], ego_speed=8.0)
    candidates = np.stack([_straight(s) for s in (4.0, 8.0, 12.0)] + [_stopping(8.0)])
    nc = WORLD_KEYS.index("no_at_fault_collisions")
    checked = 0
    for _ in range(6):
        m = 6
        states = np.column_stack([rng.uniform(-15, 50, m), rng.uniform(-3, 3, m), rng.uniform(-np.pi, np.pi, m),
                                  np.full(m, 4.5), np.full(m, 2.0)])
        velocities = rng.uniform(-8, 8, (m, 2)) * (rng.uniform(size=(m, 1)) > 0.3)
        scorer = _scored(frozen_world(perceived_cache(cache, states, velocities), None), candidates)[0][:, nc] < 1.0
        history = np.r_[np.zeros(3), cache.ego_state[3:7]][None]
        veto = colliding_candidates(candidates, history, states, velocities, lead_brake=0.0, lateral_at_fault=False)
        cautious = colliding_candidates(candidates, history, states, velocities, lead_brake=0.0)
        assert veto.tolist() == scorer.tolist()
        assert np.all(cautious >= scorer)  # counting side contacts only adds vetoes
        checked += int(scorer.sum())
    assert checked > 0  # some collisions were there to agree on


def test_veto_scores_put_vetoed_last_and_never_empty_the_choice():
    scores = np.array([[3.0, 1.0, 2.0, 0.5], [1.0, 2.0, 3.0, 4.0]])
    vetoed = np.array([[True, False, False, False], [True, True, True, True]])
    gated = veto_scores(scores, vetoed)
    assert gated[0].argsort()[::-1].tolist() == [2, 1, 3, 0]  # the order of the others is kept
    np.testing.assert_array_equal(gated[1], scores[1])  # all vetoed: unchanged
    as_torch = veto_scores(torch.tensor(scores, dtype=torch.float32), torch.tensor(vetoed))
    np.testing.assert_allclose(as_torch.numpy(), gated, rtol=1e-6)


def test_bad_inputs_are_named():
    with pytest.raises(ValueError, match=r"contact_times: candidates \(8, 3\)"):
        colliding_candidates(np.zeros((8, 3)), _history(1.0), np.zeros((0, 5)), np.zeros((0, 2)))
    with pytest.raises(ValueError, match="velocities"):
        colliding_candidates(np.zeros((1, 8, 3)), _history(1.0), _box(5.0), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="lead_brake"):
        colliding_candidates(np.zeros((1, 8, 3)), _history(1.0), _box(5.0), np.zeros((1, 2)), lead_brake=-1.0)
    for bad in (dict(collision_veto=True),  # no dense head
                dict(collision_veto=True, dense_agent_head=True, drivable_check=True),
                dict(dense_agent_head=True, collision_veto_threshold=1.0),
                dict(dense_agent_head=True, collision_veto_lead_brake=float("inf"))):
        with pytest.raises(ValueError, match="collision_veto"):
            PIEConfig.tiny(**bad)


def _features(config, batch=2):
    from pie_agent.candidate_comfort import EGO_HISTORY_KEY

    r = config.lidar_resolution
    history = torch.zeros(batch, 4, 7, dtype=torch.float64)
    history[:, :, 3] = 6.0  # driving at 6 m/s
    history[:, :, 0] = torch.tensor([-9.0, -6.0, -3.0, 0.0])
    return {"camera_feature": torch.rand(batch, 3, config.camera_height, config.camera_width),
            "lidar_feature": torch.rand(batch, 1, r, r), "status_feature": torch.cat(
                [torch.eye(4)[:batch], torch.rand(batch, 4)], dim=1), EGO_HISTORY_KEY: history}


def test_the_model_vetoes_at_inference_with_the_heads_pick_as_the_leads_path():
    from pie_agent.candidate_comfort import EGO_HISTORY_KEY
    from pie_agent.model.pie import PIEModel

    torch.manual_seed(0)
    config = PIEConfig.tiny(dense_agent_head=True, collision_veto=True, collision_veto_threshold=0.3)
    model = PIEModel(config).eval()
    features = _features(config)
    with torch.no_grad():
        torch.manual_seed(1)
        blind = model(features)  # random weights: no box is believed, nothing is vetoed
    assert not blind["trajectory_vetoed"].any()
    assert torch.equal(blind["trajectory_mode"], blind["trajectory_scores"].argmax(dim=-1))
    # a stopped car where the head's pick is in 3 s (the dense head is a side branch: the candidates stay)
    head = blind["trajectory_mode"]
    in_the_way = blind["trajectory_candidates"][torch.arange(2), head, 5]  # (2, 3)

    def parked_car(module, inputs, out):
        states, labels = out["dense_agent_states"].clone(), out["dense_agent_labels"].clone()
        states[:, 0] = torch.cat([in_the_way, torch.tensor([[4.5, 2.0]]).expand(2, 2)], dim=1)
        labels[:, 0] = 10.0
        velocities = out["dense_agent_velocities"].clone()
        velocities[:, 0] = 0.0
        return {**out, "dense_agent_states": states, "dense_agent_labels": labels, "dense_agent_velocities": velocities}

    model.dense_agent_head.register_forward_hook(parked_car)
    with torch.no_grad():
        torch.manual_seed(1)
        pred = model(features)
    assert torch.equal(pred["trajectory_candidates"], blind["trajectory_candidates"])
    assert torch.equal(pred["trajectory_mode_unchecked"], head)
    vetoed = pred["trajectory_vetoed"]
    assert vetoed[torch.arange(2), head].all() and not vetoed.all(dim=-1).any()
    assert torch.equal(vetoed, colliding_batch({**pred, "trajectory_mode": head}, features[EGO_HISTORY_KEY], 0.3))
    chosen = pred["trajectory_mode"]
    assert not torch.equal(chosen, head) and not vetoed[torch.arange(2), chosen].any()
    assert torch.equal(chosen, veto_scores(pred["trajectory_scores"], vetoed).argmax(dim=-1))
    assert torch.equal(pred["trajectory"], pred["trajectory_candidates"][torch.arange(2), chosen])
    del features[EGO_HISTORY_KEY]
    with pytest.raises(KeyError, match=EGO_HISTORY_KEY):
        model(features)
    model.train()
    assert "trajectory_vetoed" not in model(_features(config))  # training never vetoes


def test_the_veto_gates_the_rerankers_pick_after_the_comfort_gate(tmp_path, monkeypatch):
    from pie_agent import collision_veto
    from pie_agent.candidate_scorer import EGO_HISTORY_NAMES, FEATURE_NAMES, CandidateScorer, candidate_features, \
        save_scorer
    from pie_agent.candidate_comfort import EGO_HISTORY_KEY
    from pie_agent.model.pie import PIEModel

    torch.manual_seed(0)
    path = save_scorer(CandidateScorer(len(FEATURE_NAMES + EGO_HISTORY_NAMES), hidden=8), tmp_path / "s.pt")
    config = PIEConfig.tiny(dense_agent_head=True, collision_veto=True, candidate_scorer_path=path)
    model = PIEModel(config).eval()
    features = _features(config)
    # veto the re-ranker's own first choice: the model must take the re-ranker's second
    monkeypatch.setattr(collision_veto, "colliding_batch", lambda p, *a, **k: torch.zeros(2, 20, dtype=torch.bool))
    with torch.no_grad():
        torch.manual_seed(1)
        plain = model(features)
        scores = model._candidate_scorer(candidate_features(plain, features["status_feature"],
                                                            features["lidar_feature"], config.bev_radius,
                                                            ego_history=features[EGO_HISTORY_KEY]))
    assert torch.equal(plain["trajectory_mode"], scores.argmax(dim=-1))
    first = scores.argmax(dim=-1)
    monkeypatch.setattr(collision_veto, "colliding_batch",
                        lambda p, *a, **k: torch.nn.functional.one_hot(first, 20).bool())
    with torch.no_grad():
        torch.manual_seed(1)
        vetoed = model(features)
    assert torch.equal(vetoed["trajectory_mode"], scores.argsort(dim=-1, descending=True)[:, 1])
