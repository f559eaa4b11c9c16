"""Learned re-ranker of PIE's candidates (pie_agent.candidate_scorer): features by hand, the fit learns a rule."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from pie_agent.bev_semantic import ROAD
from pie_agent.agent_clearance import EGO_RADIUS
from pie_agent.candidate_scorer import (FEATURE_NAMES, candidate_features, choose, cross_validated_pick_epdms,
                                        fit_scorer, listwise_loss)


def _prediction(agent_xy=(30.0, 0.0), agent_logit=5.0, agent_velocity=(0.0, 0.0)):
    """Two candidates of 8 poses: 0 drives 5 m/s straight on, 1 stands still. One road-only BEV."""
    t = torch.arange(1, 9, dtype=torch.float32) * 0.5
    moving = torch.stack([5.0 * t, torch.zeros(8), torch.zeros(8)], dim=-1)
    still = torch.zeros(8, 3)
    bev = torch.full((1, 7, 16, 32), -10.0)
    bev[0, ROAD] = 10.0
    states = torch.tensor([[[*agent_xy, 0.0, 4.0, 2.0]]])
    return {"trajectory_candidates": torch.stack([moving, still])[None], "trajectory_scores": torch.tensor([[2.0, 0.5]]),
            "bev_semantic_map": bev, "agent_states": states, "agent_labels": torch.tensor([[agent_logit]]),
            "agent_velocities": torch.tensor([[agent_velocity]])}


def _lidar(*cells):
    """(1, 1, 64, 64) histogram over [-32, 32] m (1 m cells), returns in the given (row, column) cells only."""
    lidar = torch.zeros(1, 1, 64, 64)
    for row, column in cells:
        lidar[0, 0, row, column] = 0.2
    return lidar


def _status(speed):
    return torch.tensor([[0.0, 1.0, 0.0, 0.0, speed, 0.0, 0.0, 0.0]])


def test_candidate_features_by_hand():
    # one return at x = 12.5 m, y = 0.5 m (row 44, column 32): on the moving candidate's path, 2.5 m past its x = 10
    features = candidate_features(_prediction(), _status(5.0), _lidar((44, 32)), bev_radius=32.0)
    assert features.shape == (1, 2, len(FEATURE_NAMES))
    f = {name: features[0, :, i] for i, name in enumerate(FEATURE_NAMES)}
    assert f["score_minus_best"].tolist() == [0.0, -1.5]
    assert f["off_drivable"].tolist() == [0.0, 0.0]  # all road
    assert f["progress"].tolist() == pytest.approx([20.0 / 40.0, 0.0])
    assert f["progress_vs_best"].tolist() == pytest.approx([1.0, 0.0])
    assert f["speed_jump"].tolist() == pytest.approx([0.0, -1.0])  # 5 m/s -> 5 m/s; -> 0 m/s (/ 5)
    assert f["max_accel"].tolist() == pytest.approx([0.0, 10.0 / 5.0])  # standing still from 5 m/s in 0.5 s
    assert f["max_yaw_rate"].tolist() == [0.0, 0.0]
    # the agent stands 30 m ahead: the moving candidate ends at x = 20 m, 10 m short of its centre
    radius = 0.5 * float(np.hypot(4.0, 2.0))
    assert f["min_clearance"][0].item() == pytest.approx((10.0 - radius - EGO_RADIUS) / 10.0, abs=1e-4)
    assert f["overlap_steps"].tolist() == [0.0, 0.0]
    # candidate 0 is the best-scoring one; the still one is on average 11.25 m from it (mean of 2.5 ... 20 m)
    assert f["distance_to_best"].tolist() == pytest.approx([0.0, 1.125])
    assert f["drivable_3"].tolist() == pytest.approx([1.0, 1.0])  # road under the pose; at the origin: not judged
    assert f["x_7"].tolist() == pytest.approx([0.5, 0.0]) and f["vx"].tolist() == pytest.approx([0.5, 0.5])
    assert f["command_straight"].tolist() == [1.0, 1.0]
    # pose 3 (x = 10 m) covers x 8.87-14.05 m: the return is under the car; its nearest footprint-grid point is
    # (10 + 1.461 + 1.294, 0) = (12.76, 0), 0.56 m from the cell centre (the map is sampled bilinearly: roughly)
    assert f["lidar_3"][0].item() * 10.0 == pytest.approx(float(np.hypot(12.76 - 12.5, 0.5)), abs=0.3)
    assert f["lidar_3"][1].item() * 10.0 > 7.0  # standing still at the origin: its front is 8.5 m short of it
    assert f["lidar_blocked_steps"][0].item() > 0 and f["lidar_blocked_steps"][1].item() == 0
    assert f["lidar_min_clearance"][0].item() < f["lidar_min_clearance"][1].item()
    assert f["edge_min_margin"].tolist() == pytest.approx([1.0, 1.0])  # all road: at the 5 m cap
    free = candidate_features(_prediction(), _status(5.0), _lidar(), bev_radius=32.0)  # no return at all
    assert free[0, :, FEATURE_NAMES.index("lidar_min_clearance")].tolist() == pytest.approx([1.0, 1.0])
    with pytest.raises(ValueError, match="poses"):
        candidate_features({**_prediction(), "trajectory_candidates": torch.zeros(1, 2, 6, 3)}, _status(5.0),
                           _lidar(), 32.0)


def test_agent_clearance_uses_predicted_velocity_and_confidence():
    oncoming = candidate_features(_prediction(agent_xy=(40.0, 0.0), agent_velocity=(-5.0, 0.0)), _status(5.0),
                                  _lidar(), 32.0)
    index = FEATURE_NAMES.index("overlap_steps")
    assert oncoming[0, 0, index] > 0  # meets the moving candidate head-on
    ignored = candidate_features(_prediction(agent_xy=(40.0, 0.0), agent_logit=-5.0, agent_velocity=(-5.0, 0.0)),
                                 _status(5.0), _lidar(), 32.0)
    assert ignored[0, 0, index] == 0 and ignored[0, 0, FEATURE_NAMES.index("min_clearance")] == pytest.approx(2.0)


def test_listwise_loss_prefers_ranking_the_best_first():
    epdms = torch.tensor([[1.0, 0.0, 0.5]])
    good, bad = torch.tensor([[3.0, -3.0, 0.0]]), torch.tensor([[-3.0, 3.0, 0.0]])
    assert listwise_loss(good, epdms, 0.1) < listwise_loss(bad, epdms, 0.1)


def test_fit_scorer_learns_a_rule_hidden_in_one_feature():
    rng = np.random.default_rng(0)
    features = rng.normal(size=(300, 6, 3)).astype(np.float32)
    epdms = (features[..., 1] > 0.5).astype(np.float32)  # only feature 1 matters
    fit = fit_scorer(features, epdms, epochs=150, seed=0)
    picked = epdms[np.arange(300), choose(fit.scorer, features)]
    assert picked.mean() > 0.9 and fit.history["val_pick_epdms"][-1] > 80
    assert fit.history["train_loss"][-1] < fit.history["train_loss"][0]
    with pytest.raises(ValueError, match="must be"):
        fit_scorer(features[..., 0], epdms)
    with pytest.raises(ValueError, match="NaN"):
        fit_scorer(np.full_like(features, np.nan), epdms)


def test_epoch_selection_keeps_the_epoch_it_names():
    rng = np.random.default_rng(1)
    features = rng.normal(size=(200, 6, 3)).astype(np.float32)
    epdms = (features[..., 1] > 0.5).astype(np.float32)
    by_loss = fit_scorer(features, epdms, epochs=60, seed=0, epoch_selection="loss")
    history = by_loss.history
    assert len(history["val_loss"]) == len(history["val_pick_epdms"]) == 60
    best = int(np.argmin(history["val_loss"]))
    # the returned weights are those of the lowest held-out loss: recomputing it on the held-out tenth gives it back
    held_x, held_y = torch.from_numpy(features[180:]), torch.from_numpy(epdms[180:])
    with torch.no_grad():
        again = float(listwise_loss(by_loss.scorer.outputs(held_x)[0], held_y, 0.5))
    assert again == pytest.approx(history["val_loss"][best], abs=1e-4)
    # "last" holds nothing out and returns the final epoch: the same as a fit of that many epochs on every scene
    last = fit_scorer(features, epdms, epochs=60, seed=0, epoch_selection="last")
    assert last.history["val_loss"] == [] and len(last.history["train_loss"]) == 60
    x = torch.from_numpy(features)
    with torch.no_grad():
        full = float(listwise_loss(last.scorer.outputs(x)[0], torch.from_numpy(epdms), 0.5))
    assert full < last.history["train_loss"][0]
    with pytest.raises(ValueError, match="epoch_selection"):
        fit_scorer(features, epdms, epoch_selection="best")


def test_cross_validation_scores_each_scene_once_by_a_fit_that_left_it_out():
    rng = np.random.default_rng(2)
    epdms = rng.uniform(size=(23, 4))
    seen = []

    def fit_and_choose(fit_rows, held_rows):
        assert not set(fit_rows) & set(held_rows) and len(fit_rows) + len(held_rows) == 23
        seen.extend(held_rows.tolist())
        return held_rows % 4  # a "pick" that depends on the scene only, to check the bookkeeping

    value = cross_validated_pick_epdms(epdms, fit_and_choose, folds=5, seed=3)
    assert sorted(seen) == list(range(23))
    assert value == pytest.approx(100 * epdms[np.arange(23), np.arange(23) % 4].mean(), abs=0.005)
    for folds in (1, 24):
        with pytest.raises(ValueError, match="folds"):
            cross_validated_pick_epdms(epdms, fit_and_choose, folds=folds)


def test_composed_epdms_follows_the_v2_formula():
    from pie_agent.candidate_scorer import SUBSCORE_NAMES, composed_epdms

    perfect = torch.ones(len(SUBSCORE_NAMES))
    assert composed_epdms(perfect).item() == pytest.approx(1.0)
    values = dict(zip(SUBSCORE_NAMES, perfect.tolist()))
    values.update(driving_direction_compliance=0.5, ego_progress=0.6, history_comfort=0.0)
    by_hand = 0.5 * (5 * 0.6 + 5 * 1.0 + 2 * 1.0 + 2 * 0.0 + 2 * 1.0) / 16  # EC taken as 1
    assert composed_epdms(torch.tensor([values[n] for n in SUBSCORE_NAMES])).item() == pytest.approx(by_hand)
    values["no_at_fault_collisions"] = 0.0
    assert composed_epdms(torch.tensor([values[n] for n in SUBSCORE_NAMES])).item() == 0.0


def test_subscore_heads_learn_which_candidate_collides():
    """EPDMS here is zeroed by a collision that only feature 2 reveals; the sub-score heads must learn NC from it."""
    from pie_agent.candidate_scorer import SUBSCORE_NAMES, subscore_loss

    rng = np.random.default_rng(1)
    features = rng.normal(size=(300, 6, 4)).astype(np.float32)
    subscores = np.ones((300, 6, len(SUBSCORE_NAMES)), dtype=np.float32)
    collides = features[..., 2] > 0.3
    subscores[..., SUBSCORE_NAMES.index("no_at_fault_collisions")] = np.where(collides, 0.0, 1.0)
    subscores[..., SUBSCORE_NAMES.index("lane_keeping")] = np.nan  # does not apply: must not break the loss
    epdms = np.where(collides, 0.0, 1.0).astype(np.float32)
    for selection in ("subscores", "sum"):
        fit = fit_scorer(features, epdms, subscores=subscores, selection=selection, epochs=150, seed=0)
        assert fit.scorer.selection == selection
        assert epdms[np.arange(300), choose(fit.scorer, features)].mean() > 0.9
        _, logits = fit.scorer.outputs(torch.from_numpy(features))
        nc = logits[..., SUBSCORE_NAMES.index("no_at_fault_collisions")].sigmoid().detach().numpy()
        assert ((nc < 0.5) == collides).mean() > 0.9  # the NC head itself is right, not only the ranking
    assert torch.isfinite(subscore_loss(torch.zeros(2, 3), torch.full((2, 3), float("nan"))))
    with pytest.raises(ValueError, match="subscores"):
        fit_scorer(features, epdms, subscores=subscores[..., :3])
    with pytest.raises(ValueError, match="selection"):
        fit_scorer(features, epdms, selection="subscores")  # nothing to compose without the heads


def test_scorer_file_round_trip_and_refusals(tmp_path):
    from pie_agent.candidate_scorer import CandidateScorer, load_scorer, save_scorer

    torch.manual_seed(0)
    scorer = CandidateScorer(len(FEATURE_NAMES), hidden=16)
    path = save_scorer(scorer, tmp_path / "s.pt", inference="t0")
    loaded = load_scorer(path)
    x = torch.randn(2, 5, len(FEATURE_NAMES))
    assert torch.equal(loaded(x), scorer.eval()(x))
    with_heads = CandidateScorer(len(FEATURE_NAMES), hidden=16, num_subscores=8, selection="sum")
    loaded = load_scorer(save_scorer(with_heads, tmp_path / "h.pt"))
    assert loaded.selection == "sum" and torch.equal(loaded(x), with_heads.eval()(x))
    saved = torch.load(path, weights_only=False)
    saved["feature_names"] = saved["feature_names"][:-1]
    torch.save(saved, tmp_path / "old.pt")
    with pytest.raises(ValueError, match="old.pt was trained on"):
        load_scorer(tmp_path / "old.pt")
    torch.save({"weights": 1}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not written by"):
        load_scorer(tmp_path / "other.pt")
    with pytest.raises(FileNotFoundError, match="nowhere.pt"):
        load_scorer(tmp_path / "nowhere.pt")
    (tmp_path / "text.pt").write_text("not a torch file")
    with pytest.raises(ValueError, match="text.pt: cannot be read"):
        load_scorer(tmp_path / "text.pt")


def test_pie_model_reranks_with_a_scorer_file_at_inference_only(tmp_path):
    from pie_agent.candidate_scorer import CandidateScorer, save_scorer
    from pie_agent.config import PIEConfig
    from pie_agent.model.pie import PIEModel

    torch.manual_seed(0)
    path = save_scorer(CandidateScorer(len(FEATURE_NAMES), hidden=8), tmp_path / "s.pt")
    with pytest.raises(ValueError, match="candidate_scorer_path"):
        PIEConfig.tiny(candidate_scorer_path=path, drivable_check=True)
    plain = PIEModel(PIEConfig.tiny())
    model = PIEModel(PIEConfig.tiny(candidate_scorer_path=path))
    assert set(model.state_dict()) == set(plain.state_dict())  # checkpoints load with or without the re-ranker
    model.load_state_dict(plain.state_dict())
    features = {"camera_feature": torch.rand(2, 3, 64, 256), "lidar_feature": torch.rand(2, 1, 64, 64),
                "status_feature": torch.cat([torch.eye(4)[:2], torch.rand(2, 4)], dim=1)}
    model.eval()
    with torch.no_grad():
        torch.manual_seed(1)
        pred = model(features)
    expected = model._candidate_scorer(candidate_features(
        {k: v for k, v in pred.items()}, features["status_feature"], features["lidar_feature"],
        model.config.bev_radius)).argmax(dim=-1)
    assert torch.equal(pred["trajectory_mode"], expected) and "trajectory_mode_unchecked" in pred
    assert torch.equal(pred["trajectory"], pred["trajectory_candidates"][torch.arange(2), expected])
    model.train()
    assert "trajectory_mode_unchecked" not in model(features)


def test_an_ensemble_ranks_by_its_members_mean_log_softmax_and_round_trips(tmp_path):
    from pie_agent.candidate_scorer import CandidateScorer, ScorerEnsemble, fit_ensemble, load_scorer, save_scorer

    rng = np.random.default_rng(0)
    features = rng.normal(size=(200, 5, len(FEATURE_NAMES))).astype(np.float32)  # the layout a file must have
    epdms = (features[..., 2] > 0.3).astype(np.float32)
    fit = fit_ensemble(features, epdms, members=3, epochs=100, seed=4)
    members = list(fit.scorer.members)
    assert len(members) == 3 and len(fit.history["members"]) == 3 and len(fit.history["val_pick_epdms"]) == 3
    # the members are fits with seeds 4, 5, 6: member 1 is what fit_scorer(seed=5) gives
    alone = fit_scorer(features, epdms, epochs=100, seed=5).scorer
    x = torch.as_tensor(features[:7])
    assert torch.equal(members[1](x), alone(x))
    expected = torch.stack([m(x).log_softmax(-1) for m in members]).mean(0)
    assert torch.allclose(fit.scorer(x), expected)
    assert epdms[np.arange(200), choose(fit.scorer, features)].mean() > 0.9
    loaded = load_scorer(save_scorer(fit.scorer, tmp_path / "e.pt", scenes=200))
    assert isinstance(loaded, ScorerEnsemble) and torch.equal(loaded(x), fit.scorer(x))
    with pytest.raises(ValueError, match="no members"):
        ScorerEnsemble([])
    with pytest.raises(ValueError, match="members differ"):
        ScorerEnsemble([CandidateScorer(3, hidden=8), CandidateScorer(3, hidden=16)])
    with pytest.raises(ValueError, match="members 0"):
        fit_ensemble(features, epdms, members=0)


def test_pie_model_reranks_with_an_ensemble_file(tmp_path):
    from pie_agent.candidate_scorer import CandidateScorer, ScorerEnsemble, save_scorer
    from pie_agent.config import PIEConfig
    from pie_agent.model.pie import PIEModel

    torch.manual_seed(0)
    ensemble = ScorerEnsemble([CandidateScorer(len(FEATURE_NAMES), hidden=8) for _ in range(2)])
    model = PIEModel(PIEConfig.tiny(candidate_scorer_path=save_scorer(ensemble, tmp_path / "e.pt"))).eval()
    features = {"camera_feature": torch.rand(2, 3, 64, 256), "lidar_feature": torch.rand(2, 1, 64, 64),
                "status_feature": torch.cat([torch.eye(4)[:2], torch.rand(2, 4)], dim=1)}
    with torch.no_grad():
        pred = model(features)
    expected = ensemble.eval()(candidate_features(pred, features["status_feature"], features["lidar_feature"],
                                                  model.config.bev_radius)).argmax(dim=-1)
    assert torch.equal(pred["trajectory_mode"], expected)


def test_fit_seed_report_scores_each_member_alone():
    from pie_agent.candidate_scorer import CandidateScorer, ScorerEnsemble
    from pie_agent.pipeline_selection import fit_seed_report

    torch.manual_seed(0)
    members = [CandidateScorer(4, hidden=8) for _ in range(3)]
    rng = np.random.default_rng(1)
    features = rng.normal(size=(50, 6, 4)).astype(np.float32)
    epdms = rng.uniform(size=(50, 6))
    report = fit_seed_report(ScorerEnsemble(members), features, epdms, first_seed=7)
    by_hand = [100 * epdms[np.arange(50), choose(m, features)].mean() for m in members]
    assert report["seeds"] == [7, 8, 9]
    assert report["epdms"] == [round(v, 2) for v in by_hand]
    assert report["mean"] == pytest.approx(np.mean(by_hand), abs=0.01)
    assert report["range"] == pytest.approx(max(by_hand) - min(by_hand), abs=0.01) and report["range"] > 0
    with pytest.raises(ValueError, match="share"):
        fit_seed_report(ScorerEnsemble(members), features[:, :5], epdms, first_seed=0)
