"""bench/reranker_ceilings.py: the privileged worlds it scores candidates in, on hand-built scenes."""
from __future__ import annotations


import numpy as np
import pytest

from tests._bench_helpers import bench_module
from tests._pdm_helpers import make_scene


def _bench():
    return bench_module("reranker_ceilings")


def _scene():
    t = np.arange(41) * 0.1
    lead = {"xs": 20.0 + 8.0 * t, "ys": np.zeros(41), "heading": 0.0, "length": 4.0, "width": 2.0, "speed": 8.0}
    late = {"xs": np.full(41, 60.0), "ys": np.zeros(41), "heading": 0.0, "length": 4.0, "width": 2.0,
            "frames": range(10, 41)}  # appears after 1 s: no perception of now can know it
    return make_scene([lead, late])


def test_frozen_worlds_keep_the_current_objects_and_move_them_by_each_hypothesis():
    bench = _bench()
    cache = _scene()
    centre = lambda world, frame: world.object_corners[frame, 0].mean(axis=0)  # noqa: E731
    cv, brake, static = (bench.frozen_world(cache, bench.WORLDS[name]) for name in ("cv", "brake", "static"))
    for world in (cv, brake, static):
        assert world.object_present[:, 0].all() and not world.object_present[:, 1].any()  # the late one is gone
        assert np.isnan(world.object_corners[:, 1]).all() and world.scene_type == 1
        assert world.red_light_active.shape == cache.red_light_active.shape
    np.testing.assert_allclose(centre(cv, 40) - centre(cv, 0), [32.0, 0.0], atol=1e-6)  # 8 m/s for 4 s
    # 8 m/s braking at 3 m/s^2: stops after 8 / 3 s, 8^2 / (2 * 3) m on
    np.testing.assert_allclose(centre(brake, 40) - centre(brake, 0), [64.0 / 6.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(centre(brake, 10) - centre(brake, 0), [8.0 - 1.5, 0.0], atol=1e-6)
    np.testing.assert_allclose(centre(static, 40), centre(static, 0))
    assert cache.object_present[:, 1].any()  # the original is untouched


def test_scene_columns_judge_the_true_map_on_poses_and_on_the_tracked_path():
    bench = _bench()
    cache = _scene()
    t = 0.5 * np.arange(1, 9)
    on_lane = np.stack([10.0 * t, 0 * t, 0 * t], axis=1)
    off_road = np.stack([10.0 * t, 1.5 * t ** 2, np.arctan(3.0 * t / 10.0)], axis=1)  # 24 m left after 4 s
    columns = bench.scene_columns(cache, np.stack([on_lane, off_road]), bev_radius=32.0)
    without_map = {name for name, (how, _, _) in bench.FORECASTS.items() if how != "lane"}
    assert set(columns) == set(bench.WORLDS) | without_map | {"dac"}
    # the lead drives straight at its current speed: its own track is the constant-velocity line, and being the
    # only object, on the route ahead, it is what the lead-only braking worlds brake
    np.testing.assert_array_equal(columns["path_cv"], columns["cv"])
    for name in ("path_brake", "path_lead_brake", "lead_brake"):
        np.testing.assert_array_equal(columns[name], columns["brake"])
    assert columns["cv"].shape == (2, len(bench.WORLD_KEYS))
    np.testing.assert_array_equal(columns["dac"][0], [1.0, 1.0, 1.0])
    assert columns["dac"][1, 0] == 0.0 and columns["dac"][1, 1] == 0.0
    # the world rows are the scorer's: DAC of the tracked path equals its drivable-area compliance
    np.testing.assert_array_equal(columns["cv"][:, 1], columns["dac"][:, 1])


def test_path_worlds_move_each_object_along_its_own_track_at_its_current_speed():
    bench = _bench()
    t = np.arange(41) * 0.1
    d = 5.0 * t  # 5 m/s: 10 m along x, then turning onto y
    turn = {"xs": 20.0 + np.minimum(d, 10.0), "ys": np.maximum(d - 10.0, 0.0), "heading": 0.0, "speed": 5.0}
    short = {"xs": 40.0 + 8.0 * t, "ys": np.full(41, 6.0), "heading": 0.0, "frames": range(0, 11)}  # seen 1 s
    cache = make_scene([turn, short])
    centre = lambda world, frame, k: world.object_corners[frame, k].mean(axis=0)  # noqa: E731
    cv, brake = bench.path_world(cache, None), bench.path_world(cache, bench.BRAKE)
    np.testing.assert_allclose(centre(cv, 30, 0), [30.0, 5.0], atol=1e-6)  # 15 m along the L: round the corner
    np.testing.assert_allclose(centre(cv, 40, 1), [72.0, 6.0], atol=1e-6)  # straight on past the track's end
    assert cv.object_present[:, 1].all()  # kept to the horizon like every frame-0 object of the frozen worlds
    np.testing.assert_allclose(centre(brake, 40, 0), [20.0 + 25.0 / 6.0, 0.0], atol=1e-6)  # 5^2 / (2 * 3) m
    # the box keeps its frame-0 shape: its corners about the centre are the original ones (heading 0 throughout)
    np.testing.assert_allclose(cv.object_corners[30, 0] - centre(cv, 30, 0),
                               cache.object_corners[0, 0] - cache.object_corners[0, 0].mean(axis=0), atol=1e-6)
    assert np.isnan(cache.object_corners[20, 1]).all()  # the original is untouched


def _fork_map():
    """Lane ``a`` along +x to x = 30, then a fork: ``straight`` on to x = 60, ``left`` a quarter circle of radius
    10 m to (40, 10)."""
    from navsim_ext.maps.queries import VectorMapAPI
    from navsim_ext.maps.vector_map import Lane, VectorMap

    def lane(name, centre, successors=(), layer="LANE"):
        d = np.gradient(centre, axis=0)
        normal = np.stack([-d[:, 1], d[:, 0]], axis=1) / np.linalg.norm(d, axis=1, keepdims=True)
        return Lane(name, layer, "rb", centre, centre + 1.75 * normal, centre - 1.75 * normal, 10.0,
                    successor_ids=list(successors))

    x = np.linspace(0.0, 30.0, 31)
    angle = np.linspace(0.0, np.pi / 2, 40)
    lanes = [lane("a", np.stack([x, 0 * x], axis=1), ("straight", "left")),
             lane("straight", np.stack([30.0 + x, 0 * x], axis=1), layer="LANE_CONNECTOR"),
             lane("left", np.stack([30.0 + 10.0 * np.sin(angle), 10.0 - 10.0 * np.cos(angle)], axis=1),
                  layer="LANE_CONNECTOR")]
    return VectorMapAPI(VectorMap("fork", {item.id: item for item in lanes}, {}, {}, {}))


def test_lane_world_drives_a_vehicle_down_every_branch_of_its_lane_and_leaves_pedestrians_straight():
    bench = _bench()
    t = np.arange(41) * 0.1
    car = {"xs": 20.0 + 5.0 * t, "ys": np.zeros(41), "heading": 0.0, "speed": 5.0}
    walker = {"xs": np.full(41, 25.0), "ys": 6.0 + 1.0 * t, "heading": np.pi / 2, "type": 1, "speed": 1.0,
              "length": 0.5, "width": 0.5}
    cache = make_scene([car, walker])
    world = bench.lane_world(cache, _fork_map(), None)
    assert world.object_tokens == ["obj0", "obj1", "obj0#1"]  # one extra copy of the car for the second branch
    centre = world.object_corners.mean(axis=2)  # (T, K, 2)
    np.testing.assert_allclose(centre[40, 0], [40.0, 0.0], atol=0.05)  # 20 m straight on
    # 10 m to the fork, then 10 m of the quarter circle: 1 rad round it
    np.testing.assert_allclose(centre[40, 2], [30.0 + 10.0 * np.sin(1.0), 10.0 - 10.0 * np.cos(1.0)], atol=0.1)
    np.testing.assert_allclose(centre[40, 1], [25.0, 10.0], atol=1e-6)  # the pedestrian: straight at 1 m/s
    np.testing.assert_array_equal(world.object_corners[0], np.concatenate([cache.object_corners[0],
                                                                           cache.object_corners[0, :1]]))
    assert world.object_present.shape == (41, 3) and world.object_present.all()
    assert world.object_types.tolist() == [0, 1, 0]
    braking = bench.lane_world(cache, _fork_map(), bench.BRAKE)
    np.testing.assert_allclose(braking.object_corners[40, 0].mean(axis=0), [20.0 + 25.0 / 6.0, 0.0], atol=0.05)


def test_route_leads_are_the_vehicles_ahead_on_the_route_going_its_way():
    bench = _bench()
    ahead = {"x": 25.0, "y": 0.3, "heading": 0.05}
    objects = [ahead, {"x": 25.0, "y": 3.5}, {"x": -15.0, "y": 0.0}, {"x": 40.0, "y": 0.0, "heading": np.pi},
               {"x": 30.0, "y": 0.0, "type": 1, "length": 0.5, "width": 0.5}, {"x": 50.0, "y": -0.5, "type": 2}]
    leads = bench.route_leads(make_scene(objects))
    # the car ahead and the cyclist; not the left lane's car, the follower, the oncoming car or the pedestrian
    assert leads.tolist() == [True, False, False, False, False, True]
    world = bench.forecast_world(make_scene([dict(ahead, xs=25.0 + 9.0 * np.arange(41) * 0.1, ys=np.full(41, 0.3),
                                                  speed=9.0), {"xs": 10.0 + 9.0 * np.arange(41) * 0.1,
                                                               "ys": np.full(41, 3.5), "speed": 9.0}]),
                                 "lead_brake")
    moved = world.object_corners[40].mean(axis=1) - world.object_corners[0].mean(axis=1)
    np.testing.assert_allclose(moved[:, 0], [81.0 / 6.0, 36.0], atol=1e-2)  # the lead brakes, the other drives on


def test_a_late_partial_brake_holds_speed_then_slows_to_its_floor():
    bench = _bench()
    from bench.forecast_worlds import _travelled

    times = np.array([0.5, 1.0, 2.0, 4.0])
    got = _travelled(np.array([10.0, 0.0]), times, bench.Brake(3.0, delay=1.0, floor=0.2))
    # 10 m/s for 1 s, then 3 m/s^2 for 8/3 s down to 2 m/s, then 2 m/s
    np.testing.assert_allclose(got[:, 0], [5.0, 10.0, 10.0 + 10.0 - 1.5, 10.0 + 80.0 / 3 - 1.5 * 64.0 / 9 + 2.0 / 3])
    np.testing.assert_allclose(got[:, 1], 0.0)
    np.testing.assert_allclose(_travelled(np.array([8.0]), times, 3.0)[:, 0], _travelled(
        np.array([8.0]), times, bench.Brake(3.0))[:, 0])  # a float is a brake from now to a stop


def test_what_if_groups_align_the_twin_scores_and_the_lead_groups_to_the_test_tokens(tmp_path):
    bench = _bench()
    path = tmp_path / "what_if_scenes.npz"
    twin = np.arange(6, dtype=np.float64).reshape(3, 2)
    np.savez(path, tokens=np.array(["a", "b", "c"]), twin_epdms=twin, lead=np.array([True, True, False]),
             brakes=np.array([True, False, False]))
    groups = bench.what_if_groups(str(path), ["c", "a", "b"])
    np.testing.assert_array_equal(groups["twin_epdms"], twin[[2, 0, 1]])
    assert groups["masks"]["lead_brakes"].tolist() == [False, True, False]
    assert groups["masks"]["lead_drives_on"].tolist() == [False, False, True]
    assert groups["masks"]["no_lead"].tolist() == [True, False, False]
    with pytest.raises(SystemExit, match="zz"):  # a test token without a what-if row is refused, named
        bench.what_if_groups(str(path), ["a", "zz"])
