"""Hand-built cases per sub-score whose answer follows from the metric definitions (no reference data)."""
from __future__ import annotations

import numpy as np
import pytest

from navsim_ext.pdm import PDMScorerConfig, pdm_score, score_proposals, two_frame_extended_comfort
from navsim_ext.pdm.metrics.comfort import comfort_v1, history_comfort
from navsim_ext.pdm.metrics.ego_progress import normalized_progress_v1, normalized_progress_v2
from navsim_ext.pdm.metrics.human_filter import apply_human_filter
from navsim_ext.pdm.states import StateIndex
from navsim_ext.pdm.vehicle import PACIFICA
from tests._pdm_helpers import make_scene, rectangle, straight_states

CFG = PDMScorerConfig()
FRONT = PACIFICA.front_length  # rear axle -> front bumper


def _score(scene, *states):
    return score_proposals(scene, np.stack(states), None, "v2", CFG)


def test_nc_stopped_vehicle_straight_ahead_is_at_fault():
    states = straight_states(10.0)
    scene = make_scene([{"x": 20.0, "length": 4.5, "speed": 0.0}])
    sub = _score(scene, states)
    first_contact = np.flatnonzero(states[:, 0] + FRONT >= 20.0 - 2.25)[0]
    assert sub["nc"][0] == 0.0 and sub["collision_time_idx"][0] == first_contact


def test_nc_static_object_costs_half_and_clear_road_costs_nothing():
    states = straight_states(10.0)
    assert _score(make_scene([{"x": 20.0, "type": 3, "length": 0.5, "width": 0.5}]), states)["nc"][0] == 0.5
    assert _score(make_scene([{"x": 20.0, "y": 7.0}]), states)["nc"][0] == 1.0


def test_nc_rear_ended_ego_is_not_at_fault():
    t = np.arange(41) * 0.1
    chaser = {"xs": -12.0 + 15.0 * t, "speed": 15.0}  # faster car closing in from behind
    sub = _score(make_scene([chaser]), straight_states(10.0))
    assert sub["nc"][0] == 1.0


def test_nc_stopped_ego_is_never_at_fault():
    t = np.arange(41) * 0.1
    oncoming = {"xs": 20.0 - 8.0 * t, "heading": np.pi, "speed": 8.0}
    sub = _score(make_scene([oncoming], ego_speed=0.0), straight_states(0.0))
    assert sub["nc"][0] == 1.0


def _braking_projection_peak():
    states = straight_states(10.0, accel=-3.0)
    speed = states[:32, StateIndex.VELOCITY_X]
    projected = states[:32, 0] + FRONT + speed * 0.9  # front bumper shifted by the longest TTC projection
    return states, projected.max(), (states[:, 0] + FRONT).max()


def test_ttc_box_ahead_reached_only_by_projection():
    states, peak, final_front = _braking_projection_peak()
    rear_of_box = peak - 0.4
    assert final_front < rear_of_box  # no real contact
    sub = _score(make_scene([{"x": rear_of_box + 2.25}]), states)
    assert sub["ttc"][0] == 0.0 and sub["nc"][0] == 1.0
    far = _score(make_scene([{"x": peak + 1.0 + 2.25}]), states)
    assert far["ttc"][0] == 1.0


def test_ttc_ignores_a_stopped_ego():
    sub = _score(make_scene([{"x": 6.0}], ego_speed=0.0), straight_states(0.0))
    assert sub["ttc"][0] == 1.0  # also touching it: speed below the stopped threshold skips the step


def test_dac_leaving_the_road():
    drift = np.linspace(0.0, -3.0, 41)  # road spans y in [-1.75, 5.25]
    assert _score(make_scene(), straight_states(10.0, y_profile=drift))["dac"][0] == 0.0
    assert _score(make_scene(), straight_states(10.0))["dac"][0] == 1.0


@pytest.mark.parametrize("speed,expected", [(1.5, 1.0), (4.0, 0.5), (7.0, 0.0)])
def test_ddc_wrong_way_distance_within_one_second(speed, expected):
    # the left lane is not on the route: every metre driven there counts; 1 s window = speed metres
    states = straight_states(speed, y=3.5)
    assert _score(make_scene(), states)["ddc"][0] == expected


def test_ddc_ignores_intersections():
    inter = ("inter", 1, rectangle(-60.0, 200.0, 1.75, 5.25))
    assert _score(make_scene(extra_map=[inter]), straight_states(7.0, y=3.5))["ddc"][0] == 1.0


def test_tlc_red_light_crossed_and_light_red_only_before_arrival():
    red = rectangle(30.0, 40.0, -1.75, 1.75)
    states = straight_states(10.0)
    assert _score(make_scene(red_light={"polygon": red}), states)["tlc"][0] == 0.0
    arrival = np.flatnonzero(states[:, 0] + FRONT >= 30.0)[0]
    early = make_scene(red_light={"polygon": red, "frames": range(arrival)})
    assert _score(early, states)["tlc"][0] == 1.0
    assert _score(early, states)["nc"][0] == 1.0  # red lights are no collision obstacles


@pytest.mark.parametrize("steps,expected", [(41, 0.0), (20, 0.0), (19, 1.0)])
def test_lk_lateral_offset_held(steps, expected):
    y = np.zeros(41)
    y[5:5 + steps] = 0.6  # > 0.5 m from the centerline y = 0
    assert _score(make_scene(), straight_states(10.0, y_profile=y))["lk"][0] == expected


def test_lk_intersection_steps_do_not_reset_the_counter():
    states = straight_states(10.0, y_profile=np.full(41, 0.6))
    x = states[:, 0] + PACIFICA.rear_axle_to_center
    # 10 offset steps, then 5 inside an intersection, then 10 offset steps again: 20 counted in a row
    inter = ("inter", 1, rectangle(x[10] - 0.05, x[14] + 0.05, -1.75, 5.25))
    y = np.zeros(41)
    y[:25] = 0.6
    sub = _score(make_scene(extra_map=[inter]), straight_states(10.0, y_profile=y))
    assert sub["lk"][0] == 0.0
    y[:24] = 0.6
    y[24:] = 0.0
    assert _score(make_scene(extra_map=[inter]), straight_states(10.0, y_profile=y))["lk"][0] == 1.0


def test_ep_progress_and_normalisation():
    sub = _score(make_scene(), straight_states(10.0), straight_states(5.0))
    np.testing.assert_allclose(sub["progress_raw"], [40.0, 20.0], atol=1e-9)
    np.testing.assert_allclose(normalized_progress_v2(sub["progress_raw"], np.ones(2)), [1.0, 0.5])
    np.testing.assert_allclose(normalized_progress_v2(np.array([40.0, 20.0]), np.array([0.0, 1.0])), [1.0, 1.0])
    np.testing.assert_allclose(normalized_progress_v2(np.array([4.0, 2.0]), np.ones(2)), [1.0, 1.0])
    np.testing.assert_allclose(normalized_progress_v1(np.array([40.0, 20.0]), np.array([0.0, 1.0])), [0.0, 1.0])
    np.testing.assert_allclose(normalized_progress_v1(np.array([4.0, 2.0]), np.array([1.0, 0.0])), [1.0, 0.0])


def test_hc_and_c_harsh_brake_fails_gentle_passes():
    history = straight_states(10.0, num=14)
    harsh, gentle, steady = straight_states(10.0, -7.5), straight_states(10.0, -2.0), straight_states(10.0)
    assert list(history_comfort(np.stack([harsh, gentle, steady]), history)) == [0.0, 1.0, 1.0]
    assert list(comfort_v1(np.stack([harsh, gentle, steady]))) == [0.0, 1.0, 1.0]
    assert list(history_comfort(np.stack([harsh]), None)) == [1.0]  # no past: HC is 1 (human-filter pass)


def test_two_frame_extended_comfort():
    steady = straight_states(10.0)
    assert two_frame_extended_comfort(steady, steady) == 1.0
    assert two_frame_extended_comfort(steady, straight_states(10.0, -6.0)) == 0.0
    assert list(two_frame_extended_comfort(np.stack([steady] * 2), np.stack([steady, steady]))) == [1.0, 1.0]


def test_human_filter_sets_human_failures_to_one_and_keeps_pdm_score():
    row = dict(no_at_fault_collisions=0.0, drivable_area_compliance=1.0, driving_direction_compliance=1.0,
               traffic_light_compliance=0.0, ego_progress=0.5, time_to_collision_within_bound=0.0, lane_keeping=1.0,
               history_comfort=1.0, multiplicative_metrics_prod=0.0,
               weighted_metrics=np.array([0.5, 0.0, 1.0, 1.0, 0.0]), pdm_score=0.0)
    human = dict(row, no_at_fault_collisions=0.5, traffic_light_compliance=0.0, time_to_collision_within_bound=0.0)
    out = apply_human_filter(row, human)
    assert out["traffic_light_compliance"] == 1.0 and out["time_to_collision_within_bound"] == 1.0
    assert out["no_at_fault_collisions"] == 0.0  # 0.5 does not filter
    assert out["multiplicative_metrics_prod"] == 0.0 and out["pdm_score"] == 0.0
    np.testing.assert_array_equal(out["weighted_metrics"], [0.5, 1.0, 1.0, 1.0, 0.0])
    clean = apply_human_filter(dict(row, no_at_fault_collisions=1.0), human)
    assert clean["multiplicative_metrics_prod"] == 1.0 and clean["pdm_score"] == 0.0


def test_pdm_score_rejects_bad_input():
    scene = make_scene()
    with pytest.raises(ValueError, match="poses"):
        pdm_score(scene, np.zeros((8, 2)))
    with pytest.raises(ValueError, match="non-finite"):
        pdm_score(scene, np.full((8, 3), np.nan))
    with pytest.raises(ValueError, match="v2 metric cache"):
        pdm_score(scene, np.zeros((8, 3)), version="v1")


def test_pdm_score_end_to_end_on_hand_built_scene():
    poses = np.stack([np.arange(1, 9) * 5.0, np.zeros(8), np.zeros(8)], axis=1)  # 10 m/s straight ahead
    row = pdm_score(make_scene(), poses)
    assert row["simulated_states"].shape == (41, 11)
    assert row["no_at_fault_collisions"] == row["drivable_area_compliance"] == row["lane_keeping"] == 1.0
    blocked = pdm_score(make_scene([{"x": 25.0}]), poses)
    assert blocked["no_at_fault_collisions"] == 0.0 and blocked["pdm_score"] == 0.0
