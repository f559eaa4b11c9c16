"""Map queries on the generated towns: graph integrity, routes through intersections, driving command."""
from __future__ import annotations

import numpy as np
import pytest
from shapely.geometry import Point

from navsim_ext.maps import INTERSECTION, LANE_CONNECTOR, VectorMapAPI, driving_command, route_centerline, route_search
from navsim_ext.synthetic.layouts import build_town


@pytest.fixture(scope="module")
def api():
    return VectorMapAPI(build_town("synth-town-01"))


def test_lane_graph_is_consistent(api):
    for lane in api.vector_map.lanes.values():
        for s in lane.successor_ids:
            assert lane.id in api.get_lane(s).predecessor_ids
            # successors start where the lane ends
            assert np.linalg.norm(api.get_lane(s).centerline[0] - lane.centerline[-1]) < 0.05
        if lane.left_neighbor_id:
            assert api.get_lane(lane.left_neighbor_id).right_neighbor_id == lane.id
        assert api.get_roadblock(lane.roadblock_id).lane_ids.count(lane.id) == 1


def test_every_connector_is_signalised_and_inside_its_intersection(api):
    inter = api.objects(INTERSECTION)
    assert len(inter) == 2  # one 4-way, one T junction per town
    for lc in api.objects(LANE_CONNECTOR):
        assert api.traffic_light_of(lc.id) is not None
        assert lc.turn_type in ("left", "straight", "right")
        mid = lc.centerline[len(lc.centerline) // 2]
        assert any(i.shape.buffer(0.5).contains(Point(mid)) for i in inter)


def test_lane_midpoints_are_found_by_containment(api):
    for lane in list(api.vector_map.lanes.values())[::7]:
        mid = lane.centerline[len(lane.centerline) // 2]
        assert lane.id in [l.id for l in api.lanes_containing(mid)]
        assert lane.roadblock_id in [r.id for r in api.roadblocks_containing(mid)]


def test_route_through_junction_and_command(api):
    site = [s for s in api.vector_map.metadata["sites"] if s["kind"] == "intersection4"][0]
    start = api.get_lane(site["entry_lane_ids"][0])
    # walk to the stop line, then take the left connector and look for the exit roadblock
    lane = start
    while api.get_lane(lane.successor_ids[0]).layer != LANE_CONNECTOR:
        lane = api.get_lane(lane.successor_ids[0])
    left = [api.get_lane(i) for i in lane.successor_ids if api.get_lane(i).turn_type == "left"][0]
    goal = api.get_lane(left.successor_ids[0]).roadblock_id
    route = route_search(api, start.roadblock_id, goal)
    assert route[0] == start.roadblock_id and route[-1] == goal
    for a, b in zip(route[:-1], route[1:]):
        assert b in api.get_roadblock(a).successor_ids
    line = route_centerline(api, route, start_xy=start.centerline[0])
    assert np.linalg.norm(np.diff(line[:, :2], axis=0), axis=1).max() < 2.5
    heading_change = np.unwrap(line[:, 2])[-1] - line[0, 2]
    assert heading_change == pytest.approx(np.pi / 2, abs=0.15)  # a left turn
    near_stop = lane.centerline[-1] - 3.0 * (lane.centerline[-1] - lane.centerline[-2]) / np.linalg.norm(
        lane.centerline[-1] - lane.centerline[-2])
    assert driving_command(line, near_stop).tolist() == [1, 0, 0, 0]
    assert driving_command(line, start.centerline[0]).tolist() == [0, 1, 0, 0]


def test_driving_command_on_simple_paths():
    s = np.linspace(0, 60, 61)
    straight = np.stack([s, np.zeros_like(s)], axis=1)
    radius = 20.0
    t = s / radius
    left = np.stack([radius * np.sin(t), radius * (1 - np.cos(t))], axis=1)
    right = left * [1, -1]
    assert driving_command(straight, (0.0, 0.0)).tolist() == [0, 1, 0, 0]
    assert driving_command(left, (0.0, 0.0)).tolist() == [1, 0, 0, 0]
    assert driving_command(right, (0.0, 0.0)).tolist() == [0, 0, 1, 0]
    assert driving_command(np.zeros((1, 2)), (0.0, 0.0)).tolist() == [0, 0, 0, 1]
    # beyond the route end the command extrapolates straight
    assert driving_command(straight, (59.0, 0.0)).tolist() == [0, 1, 0, 0]
