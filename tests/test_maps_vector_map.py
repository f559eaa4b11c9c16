"""navsim_ext.maps: file format round trip, validation errors, missing files, hand-built graph queries."""
from __future__ import annotations

import gzip
import json

import numpy as np
import pytest

from navsim_ext.maps import (
    LANE, LANE_CONNECTOR, RED, ROADBLOCK, ROADBLOCK_CONNECTOR, Lane, Roadblock, TrafficLight, VectorMap,
    VectorMapAPI, load_vector_map, read_vector_map, route_centerline, route_search, save_vector_map,
)


def _straight_lane(lane_id, rb_id, x0, x1, y, layer=LANE, width=3.5):
    xs = np.linspace(x0, x1, 11)
    c = np.stack([xs, np.full_like(xs, y)], axis=1)
    return Lane(lane_id, layer, rb_id, c, c + [0, width / 2], c - [0, width / 2], 10.0)


def tiny_map() -> VectorMap:
    """Roadblocks A -> B -> D (long way: A -> C -> D is shorter); C's lane connects A to D directly."""
    lanes = {
        "a": _straight_lane("a", "A", 0, 50, 0), "b": _straight_lane("b", "B", 50, 160, 0),
        "c": _straight_lane("c", "C", 50, 60, 0, layer=LANE_CONNECTOR), "d": _straight_lane("d", "D", 160, 200, 0),
    }
    # B bends away (longer than the straight connector C)
    bend = np.array([[50.0, 0.0], [105.0, 30.0], [160.0, 0.0]])
    lanes["b"].centerline, lanes["b"].left_boundary, lanes["b"].right_boundary = bend, bend + [0, 1.75], bend - [0, 1.75]
    lanes["a"].successor_ids = ["b", "c"]
    lanes["b"].successor_ids = ["d"]
    lanes["c"].successor_ids = ["d"]
    for lid, lane in lanes.items():
        for s in lane.successor_ids:
            lanes[s].predecessor_ids.append(lid)
    lanes["c"].centerline = np.array([[50.0, 0.0], [160.0, 0.0]])
    lanes["c"].left_boundary = lanes["c"].centerline + [0, 1.75]
    lanes["c"].right_boundary = lanes["c"].centerline - [0, 1.75]

    def rb(rid, ids, layer=ROADBLOCK):
        pts = np.concatenate([lanes[i].left_boundary for i in ids] + [lanes[i].right_boundary[::-1] for i in ids[::-1]])
        return Roadblock(rid, layer, ids, pts)
    rbs = {"A": rb("A", ["a"]), "B": rb("B", ["b"]), "C": rb("C", ["c"], ROADBLOCK_CONNECTOR), "D": rb("D", ["d"])}
    rbs["A"].successor_ids = ["B", "C"]
    rbs["B"].successor_ids = ["D"]
    rbs["C"].successor_ids = ["D"]
    lights = {"tl": TrafficLight("tl", ["c"], cycle_s=40.0, green_s=14.0, yellow_s=3.0, offset_s=5.0)}
    return VectorMap("tiny", lanes, rbs, {}, lights)


def test_json_round_trip_preserves_objects(tmp_path):
    vmap = tiny_map()
    path = save_vector_map(vmap, str(tmp_path))
    back = read_vector_map(str(tmp_path), "tiny")
    assert path.endswith("tiny.json")
    assert sorted(back.lanes) == sorted(vmap.lanes)
    for lane_id, lane in vmap.lanes.items():
        np.testing.assert_allclose(back.lanes[lane_id].centerline, lane.centerline, atol=1e-4)
        assert back.lanes[lane_id].successor_ids == lane.successor_ids
    assert back.traffic_lights["tl"].lane_connector_ids == ["c"]


def test_gzip_variant_and_bytes_are_deterministic(tmp_path):
    p1 = save_vector_map(tiny_map(), str(tmp_path / "a"), compress=True)
    p2 = save_vector_map(tiny_map(), str(tmp_path / "b"), compress=True)
    assert open(p1, "rb").read() == open(p2, "rb").read()
    assert json.loads(gzip.open(p1).read())["map_name"] == "tiny"
    assert sorted(load_vector_map(str(tmp_path / "a"), "tiny").vector_map.lanes) == ["a", "b", "c", "d"]


def test_missing_map_names_the_path(tmp_path):
    with pytest.raises(FileNotFoundError, match="nowhere.json"):
        load_vector_map(str(tmp_path), "nowhere")


def test_dangling_reference_is_rejected(tmp_path):
    data = tiny_map().to_json_dict()
    data["lanes"][0]["successor_ids"].append("ghost")
    with pytest.raises(ValueError, match="ghost"):
        VectorMap.from_json_dict(data, source="test.json")
    data = tiny_map().to_json_dict()
    data["format"] = "something-else"
    with pytest.raises(ValueError, match="not a"):
        VectorMap.from_json_dict(data, source="test.json")


def test_route_search_takes_the_shorter_branch():
    api = VectorMapAPI(tiny_map())
    assert route_search(api, "A", "D") == ["A", "C", "D"]
    assert route_search(api, "B", "D") == ["B", "D"]
    with pytest.raises(ValueError, match="no route"):
        route_search(api, "D", "A")


def test_route_centerline_is_continuous_and_follows_lanes():
    api = VectorMapAPI(tiny_map())
    line = route_centerline(api, ["A", "B", "D"], start_xy=(1.0, 0.3))
    steps = np.linalg.norm(np.diff(line[:, :2], axis=0), axis=1)
    assert steps.max() < 63.0 and steps.min() > 0
    assert line[0, 0] == pytest.approx(0.0) and line[-1, 0] == pytest.approx(200.0)
    assert np.max(line[:, 1]) == pytest.approx(30.0)  # went through B's bend
    np.testing.assert_allclose(line[:10, 2], 0.0, atol=1e-9)


def test_containment_and_proximity_queries():
    api = VectorMapAPI(tiny_map())
    assert [l.id for l in api.lanes_containing((25.0, 1.0), include_connectors=False)] == ["a"]
    assert {r.id for r in api.roadblocks_containing((100.0, 27.0))} == {"B"}
    assert api.lanes_containing((25.0, 5.0)) == []
    near = api.get_proximal_map_objects((0.0, 0.0), 10.0, [LANE, ROADBLOCK])
    assert [l.id for l in near[LANE]] == ["a"] and [r.id for r in near[ROADBLOCK]] == ["A"]
    lane, cost = api.nearest_lane((180.0, 0.5, 0.0), include_connectors=False)
    assert lane.id == "d" and cost == pytest.approx(0.5)
    with pytest.raises(ValueError, match="unknown map layer"):
        api.get_proximal_map_objects((0, 0), 5.0, ["LANES"])


def test_traffic_light_phases():
    api = VectorMapAPI(tiny_map())
    tl = api.traffic_light_of("c")
    assert tl.status(5.0) == 0 and tl.status(5.0 + 15.0) == 1 and tl.status(5.0 + 30.0) == RED
    assert api.traffic_light_status(int(35.0 * 1e6)) == [("c", True)]
    assert api.traffic_light_status(int(6.0 * 1e6)) == [("c", False)]
    assert api.traffic_light_of("a") is None
