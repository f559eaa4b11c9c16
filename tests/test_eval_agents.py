"""Scores of reference agents on synthetic-world scenes with our own metric caches (issue #5 "Done when").

The human log replay and PDM-Closed must score high, a deliberately bad agent (veers ~24 m off course) low,
failing drivable-area compliance; v2 one-stage EPDMS and v1 PDMS (on v1 caches) alike.
"""
from __future__ import annotations

import os

import pytest

from _eval_helpers import world_fixture
from navsim_ext.evaluation import AgentSource, SceneSplit, run_evaluation
from navsim_ext.pdm.caching import cache_split

AGENTS = {
    "human": {"_target_": "navsim_ext.agents.human_agent.HumanAgent"},
    "pdm_closed": {"_target_": "navsim_ext.agents.pdm_closed_agent.PDMClosedAgent"},
    "off_road": {"_target_": "_eval_helpers.OffRoadAgent"},
}


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    yield from world_fixture(tmp_path_factory)


def _score(world, name, version, cache, out, split=None):
    source = AgentSource(AGENTS[name], split or world["split"])
    return run_evaluation(source, cache, out, version=version, worker="sequential", show_progress=False)


def test_v2_human_and_pdm_closed_high_bad_agent_low(world, tmp_path):
    summaries = {name: _score(world, name, "v2", world["metric_cache"], str(tmp_path / name)).summary for name in AGENTS}
    for name in AGENTS:
        assert summaries[name]["num_failed"] == 0, summaries[name]["failures"]
        assert summaries[name]["num_valid"] == sum(len(t) for t in world["tokens_per_log"].values())
    assert summaries["human"]["score"] > 0.85
    # PDM-Closed plans against a constant-velocity forecast: a lead that brakes hard can still be hit (as in
    # NAVSIM, where its NC is ~94 % on navtest), so "high" is > 0.7 here, with full drivable-area compliance
    assert summaries["pdm_closed"]["score"] > 0.70
    assert summaries["pdm_closed"]["subscores"]["drivable_area_compliance"] == 1.0
    bad = summaries["off_road"]
    assert bad["score"] < 0.3
    assert bad["subscores"]["drivable_area_compliance"] < 0.5  # the failing sub-score
    assert summaries["human"]["subscores"]["drivable_area_compliance"] == 1.0
    # scenes 0.5 s apart in one log are paired for EC, the first scene of each log is not
    assert summaries["human"]["num_two_frame_pairs"] == summaries["human"]["num_tokens"] - len(world["tokens_per_log"])


def test_v1_pdms_on_v1_caches(world, tmp_path):
    cache_v1 = str(tmp_path / "metric_cache_v1")
    one_log = SceneSplit(world["split"].navsim_log_path,
                         dict(world["split"].scene_filter, log_names=[sorted(world["tokens_per_log"])[-1]]))
    summary = cache_split(one_log, cache_v1, worker="sequential", show_progress=False, version="v1")
    assert summary["failed"] == {} and summary["built"] == 15
    pdm = _score(world, "pdm_closed", "v1", cache_v1, str(tmp_path / "pdm"), one_log).summary
    bad = _score(world, "off_road", "v1", cache_v1, str(tmp_path / "bad"), one_log).summary
    assert pdm["metric"] == "PDMS (v1)" and pdm["num_failed"] == 0
    # v1 has no human filter: on this intersection log the LQR-tracked plans of the human and of PDM-Closed cut
    # the kerb by millimetres in late scenes, so PDMS is lower than EPDMS here; the bad agent is still far below
    assert pdm["score"] > bad["score"] + 0.3
    # the failing sub-score is DAC: at most a quarter of the scenes stay on the road, fewer than PDM-Closed's
    assert bad["score"] < 0.1
    assert bad["subscores"]["drivable_area_compliance"] <= 0.25
    assert bad["subscores"]["drivable_area_compliance"] < pdm["subscores"]["drivable_area_compliance"]
    assert set(pdm["subscores"]) == {"no_at_fault_collisions", "drivable_area_compliance", "ego_progress",
                                     "time_to_collision_within_bound", "comfort", "driving_direction_compliance"}
    # a v2 cache is refused by v1 scoring, and says why, instead of giving a wrong number
    wrong = _score(world, "pdm_closed", "v1", world["metric_cache"], str(tmp_path / "wrong"), one_log).summary
    assert wrong["num_valid"] == 0 and "v2 metric cache" in wrong["failures"][0]["reason"]
    assert os.path.exists(os.path.join(str(tmp_path / "pdm"), "summary.json"))
