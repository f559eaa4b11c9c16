"""PDM-Closed (navsim_ext.pdm.pdm_closed): PDMPath / PDMObservation / PDMGenerator semantics, and the official
planner's plans reproduced on the reference caches."""
from __future__ import annotations

import os
from dataclasses import fields

import numpy as np
import pytest
import shapely

from navsim_ext.pdm.observation_builder import forecast_tracks, pdm_forecast_velocity, pdm_nearest_tracks
from navsim_ext.pdm.pdm_closed import PDMClosedConfig, PlannerWorld, ProposalPath, _leading_agents, parallel_path
from navsim_ext.pdm.states import STATE_SIZE
from navsim_ext.pdm.vehicle import PACIFICA

from _pdm_helpers import expected, reference_dir


def test_path_interpolates_its_own_headings_and_skips_repeated_points():
    # a straight line whose stored headings turn (as a lane's baseline may): headings come from them, not from x, y
    poses = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.2], [1.0, 0.0, 0.2], [2.0, 0.0, 0.4]])  # a lane joint repeats
    path = ProposalPath(poses)
    out = path.interpolate(np.array([0.5, 1.0, 1.5, 9.0, -1.0]))
    assert np.isfinite(out).all()
    np.testing.assert_allclose(out[:, 0], [0.5, 1.0, 1.5, 2.0, 1e-5])
    np.testing.assert_allclose(out[:, 2], [0.1, 0.2, 0.3, 0.4, 2e-6], atol=1e-12)
    # PDMPath.substring keeps the path's own points inside the range (the repeated one twice) ...
    assert path.substring(0.4, 2.0).coords[:] == [(1.0, 0.0), (1.0, 0.0), (2.0, 0.0)]
    # ... and cuts the line exactly when fewer than two lie inside
    assert path.substring(0.2, 0.7).coords[:] == [(0.2, 0.0), (0.7, 0.0)]


def test_path_heading_unwraps_across_pi():
    path = ProposalPath(np.array([[0.0, 0.0, np.pi - 0.1], [1.0, 0.0, -np.pi + 0.1]]))
    assert abs(abs(path.interpolate(np.array([0.5]))[0, 2]) - np.pi) < 1e-12  # through pi, not through 0


def test_parallel_path_shifts_along_the_stored_heading():
    poses = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, np.pi / 2]])
    shifted = parallel_path(poses, 1.0)
    np.testing.assert_allclose(shifted, [[0.0, 1.0, 0.0], [0.0, 0.0, np.pi / 2]], atol=1e-12)


def _track(type_id, x, y, heading, vx, vy, length=4.0, width=2.0):
    return {"type": type_id, "length": length, "width": width, "first_us": 0,
            "samples": np.array([[0.0, x, y, heading, vx, vy]])}


def test_forecast_moves_agents_along_their_heading_at_5_hz():
    tracks = {"car": _track(0, 0.0, 0.0, 0.0, 3.0, 4.0),      # velocity 53 deg off the heading: 5 m/s along it
              "back": _track(0, 0.0, 10.0, 0.0, -2.0, 0.0),   # reversing: along the reversed heading
              "cone": _track(3, 5.0, 5.0, 0.3, 1.0, 1.0)}     # static class: held whatever its velocity
    np.testing.assert_allclose(pdm_forecast_velocity(tracks["car"]), [5.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(pdm_forecast_velocity(tracks["back"]), [-2.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(pdm_forecast_velocity(tracks["cone"]), [0.0, 0.0])
    corners = forecast_tracks(tracks, num_frames=6)["object_corners"]
    centers = corners.mean(axis=2)  # (T, K, 2)
    np.testing.assert_allclose(centers[:, 0, 0], [0.0, 0.0, 1.0, 1.0, 2.0, 2.0], atol=1e-12)  # 0.2 s steps, held
    np.testing.assert_allclose(centers[:, 1, 0], [0.0, 0.0, -0.4, -0.4, -0.8, -0.8], atol=1e-12)
    np.testing.assert_allclose(centers[:, 2], np.broadcast_to([5.0, 5.0], (6, 2)), atol=1e-12)


def test_nearest_tracks_keeps_statics_first_and_per_class_limits():
    tracks = {f"ped{i}": _track(1, 100.0 - i, 0.0, 0.0, 0.0, 0.0) for i in range(30)}
    tracks["car"] = _track(0, 3.0, 0.0, 0.0, 1.0, 0.0)
    tracks["cone"] = _track(3, 50.0, 0.0, 0.0, 0.0, 0.0)
    tracks["later"] = {**_track(0, 1.0, 0.0, 0.0, 0.0, 0.0), "samples": np.array([[0.5, 1.0, 0.0, 0.0, 0.0, 0.0]])}
    kept = list(pdm_nearest_tracks(tracks, np.array([0.0, 0.0])))
    assert kept[0] == "cone" and kept[1] == "car" and "later" not in kept  # not present at t0
    peds = kept[2:]
    assert len(peds) == 25 and peds[0] == "ped29" and "ped0" not in peds  # the 25 nearest, nearest first


def _world(polygons, velocity, heading, red):
    k = len(polygons)
    return PlannerWorld(obstacle_polygons=np.array([polygons] * 6, dtype=object), obstacle_tokens=[str(i) for i in range(k)],
                        obstacle_velocity=np.asarray(velocity, dtype=float).reshape(k, 2),
                        obstacle_heading=np.asarray(heading, dtype=float), ignored=np.zeros(k, dtype=bool),
                        is_red_light=np.asarray(red, dtype=bool))


def test_leading_agent_row_is_shared_across_a_paths_proposals():
    path = ProposalPath(np.array([[x, 0.0, 0.0] for x in np.arange(0.0, 101.0, 1.0)]))
    corridor = path.line.buffer(PACIFICA.width / 2, cap_style="square")
    car = shapely.box(20.0, -1.0, 24.0, 1.0)
    world = _world([car], [[4.0, 0.0]], [0.0], [False])
    previous = np.zeros((3, STATE_SIZE))
    previous[:, 0] = [0.0, 30.0, 5.0]  # proposal 1 has passed the car, 0 and 2 have not
    lead = _leading_agents(2, previous[:, 0].copy(), previous, path, corridor, world)
    assert lead[0, 1] == pytest.approx(4.0) and lead[0, 2] == 0.0
    # nothing ahead of proposal 1: path end and rear length written, the car's speed stays from proposal 0
    np.testing.assert_allclose(lead[1], [100.0, 4.0, PACIFICA.length / 2])
    # proposal 2 is behind the car again: its progress and speed are rewritten, the rear length is not
    assert lead[2, 1] == pytest.approx(4.0) and lead[2, 2] == pytest.approx(PACIFICA.length / 2)
    # a red light writes no speed of its own: the row keeps the last speed written
    red = _world([car, shapely.box(10.0, -1.0, 11.0, 1.0)], [[4.0, 0.0], [0.0, 0.0]], [0.0, 0.0], [False, True])
    previous[:, 0] = [12.0, 0.0, 0.0]  # proposal 0: the car ahead (light passed); 1 and 2: the light is nearer
    lead = _leading_agents(2, previous[:, 0].copy(), previous, path, corridor, red)
    assert lead[0, 1] == pytest.approx(4.0) and lead[1, 1] == pytest.approx(4.0)


# Speed limits of the ego lane in these official reference scenes: the caches do not record them (they live in the
# map), so bench/pdm_closed_crosscheck.py searched them; one scalar reproducing 51 poses to 1e-8 m is the check.
REFERENCE_LIMITS = {
    "0bb1d561f9989a1aa": 8.94,  # curve, the +1 m path chosen
    "11cf4447ae2190be": 16.77,  # curve
    "14079f1548d17558b": 8.94,  # carpark
    "b338ba46bf650acf": 8.046,  # intersection: crossing pedestrians lead, the shared leading-agent row matters
    "d43d14c92fa02b52": 13.41,  # intersection: needs the 5 Hz heading-direction forecast to choose proposal 13
}


@pytest.mark.parametrize("token", sorted(REFERENCE_LIMITS))
def test_official_pdm_closed_plans_are_reproduced(shared_dir, token):
    from navsim_ext.pdm.cache import load_metric_cache
    from navsim_ext.pdm.caching import run_pdm_closed
    from navsim_ext.pdm.official_convert import current_tracks
    from navsim_ext.pdm.official_reader import load_official_metric_cache

    path = os.path.join(reference_dir(shared_dir), "v2", expected(shared_dir, "v2")["scenes"][token]["cache_file"])
    cache, raw = load_metric_cache(path), load_official_metric_cache(path)
    inputs = {f.name: getattr(cache, f.name) for f in fields(cache) if f.init}
    plan = run_pdm_closed(inputs, current_tracks(raw, path), REFERENCE_LIMITS[token], PDMClosedConfig())
    np.testing.assert_allclose(plan["trajectory"][:, :2], cache.reference_poses[:, :2], rtol=0, atol=1e-6)
    heading = np.angle(np.exp(1j * (plan["trajectory"][:, 2] - cache.reference_poses[:, 2])))
    assert np.abs(heading).max() < 1e-6


def test_starting_lane_is_the_route_lane_under_the_rear_axle_with_the_best_heading():
    from types import SimpleNamespace

    from navsim_ext.pdm.caching import starting_lane

    def lane(name, centerline, width=3.5, limit=10.0):
        line = shapely.LineString(centerline)
        return SimpleNamespace(id=name, centerline=np.asarray(centerline, dtype=float), speed_limit_mps=limit,
                               polygon=line.buffer(width / 2, cap_style="flat"))

    lanes = {"straight": lane("straight", [[-20, 0], [20, 0]]), "turn": lane("turn", [[-20, 1], [0, 1], [0, 21]]),
             "crossing": lane("crossing", [[0, -20], [0, 20]]), "far": lane("far", [[-20, 30], [20, 30]]),
             "farther": lane("farther", [[-20, 60], [20, 60]])}
    api = SimpleNamespace(get_lane=lambda name: lanes[name])

    def ego(x, y, heading):
        box = np.array([[x - 1, y - 1], [x + 4, y - 1], [x + 4, y + 1], [x - 1, y + 1]], dtype=float)
        return np.array([x, y, heading], dtype=float), box

    state, box = ego(-5.0, 0.5, 0.0)  # on both "straight" and "turn": the heading decides
    assert starting_lane(api, state, box, ["turn", "straight"]).id == "straight"
    state, box = ego(-0.2, 5.0, np.pi / 2)  # on "crossing" and the turn's northbound leg: a tie, route order wins
    assert starting_lane(api, state, box, ["crossing", "turn"]).id == "crossing"
    assert starting_lane(api, state, box, ["turn", "crossing"]).id == "turn"
    assert starting_lane(api, state, box, ["straight", "turn"]).id == "turn"  # "crossing" is not on the route
    state, box = ego(-3.5, 28.0, 0.0)  # rear axle off every lane, box centre on "far"
    assert starting_lane(api, state, box, ["straight", "far"]).id == "far"
    state, box = ego(-3.0, 45.0, 0.0)  # on nothing: the route lane nearest the footprint
    assert starting_lane(api, state, box, ["straight", "farther"]).id == "farther"
    assert starting_lane(api, state, box, []) is None
