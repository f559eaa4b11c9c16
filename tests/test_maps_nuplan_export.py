"""The GeoPackage writer and the nuPlan-format map export, read back with sqlite3 (no GDAL needed).

The same export read by nuplan-devkit's own NuPlanMap is bench/nuplan_map_crosscheck.py (docs/maps.md)."""
import json
import sqlite3
import struct

import numpy as np
import pytest
from shapely.geometry import LineString, Polygon

from navsim_ext.cli.export_nuplan_maps import main as export_main
from navsim_ext.maps.gpkg_writer import (
    GPKG_APPLICATION_ID, Layer, geometry_blob, geometry_from_blob, read_gpkg_layer, utm_north, write_gpkg,
)
from navsim_ext.maps.nuplan_export import (
    NUPLAN_LOCATIONS, default_assignment, export_nuplan_map_root, integer_fids,
)
from navsim_ext.maps.vector_map import LANE, LANE_CONNECTOR, ROADBLOCK_CONNECTOR, STOP_LINE, save_vector_map
from navsim_ext.synthetic.layouts import NUPLAN_LOCATION_OF_TOWN, build_town


@pytest.fixture(scope="module")
def town():
    return build_town("synth-town-02")


def test_geometry_blob_header_and_round_trip():
    square = Polygon([(0, 0), (4, 0), (4, 2), (0, 2)])
    blob = geometry_blob(square, 32611)
    assert blob[:2] == b"GP" and blob[2] == 0 and blob[3] == 0b011  # version 0, xy envelope, little endian
    assert struct.unpack("<i", blob[4:8])[0] == 32611
    assert struct.unpack("<4d", blob[8:40]) == (0.0, 4.0, 0.0, 2.0)  # minx, maxx, miny, maxy
    assert geometry_from_blob(blob).equals(square)
    line = LineString([(1.5, 2.25), (3.0, -1.0)])
    assert geometry_from_blob(geometry_blob(line, 4326)).equals(line)
    empty = geometry_blob(Polygon(), 4326)
    assert empty[3] & 0b10000 and geometry_from_blob(empty).is_empty
    with pytest.raises(ValueError, match="magic"):
        geometry_from_blob(b"XX" + blob[2:])


def test_write_gpkg_tables_and_read_back(tmp_path):
    srs = utm_north(17)
    assert '"central_meridian",-81' in srs.wkt and srs.srs_id == 32617
    features = Layer("roads", [("lane_fid", int), ("speed", float), ("tag", str)], geometry_type="POLYGON")
    features.rows = [(7, Polygon([(0, 0), (1, 0), (1, 1)]), 7, 13.4, "a"), (9, Polygon([(5, 5), (6, 5), (6, 7)]),
                                                                            None, None, "")]
    meta = Layer("meta", [("key", str), ("value", str)], rows=[(1, None, "projectedCoordSystem", "EPSG:32617")])
    path = write_gpkg(str(tmp_path / "sub" / "m.gpkg"), [features, meta], srs)
    con = sqlite3.connect(path)
    assert con.execute("PRAGMA application_id").fetchone()[0] == GPKG_APPLICATION_ID
    contents = {r[0]: r[1:] for r in con.execute(
        "SELECT table_name, data_type, min_x, min_y, max_x, max_y, srs_id FROM gpkg_contents")}
    assert contents == {"roads": ("features", 0.0, 0.0, 6.0, 7.0, 32617), "meta": ("attributes", None, None, None,
                                                                                   None, None)}
    assert con.execute("SELECT geometry_type_name, srs_id FROM gpkg_geometry_columns").fetchall() == [("POLYGON", 32617)]
    assert {r[0] for r in con.execute("SELECT srs_id FROM gpkg_spatial_ref_sys")} == {-1, 0, 4326, 32617}
    con.close()
    columns, rows = read_gpkg_layer(path, "roads")
    assert columns == ["fid", "geom", "lane_fid", "speed", "tag"]
    assert [r[0] for r in rows] == [7, 9] and rows[0][2:] == (7, 13.4, "a") and rows[1][2:] == (None, None, "")
    assert rows[1][1].equals(features.rows[1][1])
    assert read_gpkg_layer(path, "meta")[1] == [(1, "projectedCoordSystem", "EPSG:32617")]
    with pytest.raises(KeyError, match="no layer 'lanes'"):
        read_gpkg_layer(path, "lanes")
    with pytest.raises(ValueError, match="row 3 has 1 values for 3 columns"):
        write_gpkg(str(tmp_path / "bad.gpkg"), [Layer("roads", features.columns, [(3, Polygon(), 1)], "POLYGON")], srs)
    with pytest.raises(ValueError, match="only letters"):
        write_gpkg(str(tmp_path / "bad.gpkg"), [Layer("drop table", [])], srs)


def test_integer_fids_take_the_trailing_number_or_enumerate():
    assert integer_fids(["lane_00012", "lane_00003"]) == {"lane_00003": 3, "lane_00012": 12}
    assert integer_fids(["a_1", "b_01"]) == {"a_1": 1, "b_01": 2}  # suffixes collide: 1..n in sorted order
    assert integer_fids(["north", "east"]) == {"east": 1, "north": 2}


def test_export_writes_nuplans_tables_with_the_maps_topology(tmp_path, town):
    reports = export_nuplan_map_root({town.map_name: town}, str(tmp_path), {town.map_name: "us-pa-pittsburgh-hazelwood"})
    assert [r.location for r in reports] == list(NUPLAN_LOCATIONS)
    index = json.loads((tmp_path / "nuplan-maps-v1.0.json").read_text())
    assert sorted(index) == sorted(NUPLAN_LOCATIONS) and {v["version"] for v in index.values()} == {"navsim-ext-synthetic"}
    report = next(r for r in reports if r.source_map == town.map_name)
    ids = json.loads((tmp_path / "us-pa-pittsburgh-hazelwood" / "navsim-ext-synthetic" / "navsim_ext_ids.json").read_text())
    fids = ids["fids"]
    path = report.path
    lanes = [l for l in town.lanes.values() if l.layer == LANE]
    connectors = [l for l in town.lanes.values() if l.layer == LANE_CONNECTOR]

    columns, rows = read_gpkg_layer(path, "lanes_polygons")
    table = {r[0]: dict(zip(columns, r)) for r in rows}
    assert len(table) == len(lanes)
    _, boundaries = read_gpkg_layer(path, "boundaries")
    boundary = {r[0]: r[1] for r in boundaries}
    for lane in lanes:
        row = table[fids[LANE][lane.id]]
        block = town.roadblocks[lane.roadblock_id]
        assert row["lane_fid"] == row["fid"] and row["lane_group_fid"] == fids["ROADBLOCK"][block.id]
        assert row["lane_index"] == block.lane_ids.index(lane.id) and row["speed_limit_mps"] == lane.speed_limit_mps
        assert row["geom"].symmetric_difference(lane.polygon).area < 1e-6
        assert np.allclose(boundary[row["left_boundary_fid"]].coords, lane.left_boundary)
        assert np.allclose(boundary[row["right_boundary_fid"]].coords, lane.right_boundary)

    columns, rows = read_gpkg_layer(path, "lane_connectors")
    table = {r[0]: dict(zip(columns, r)) for r in rows}
    lit = {c for light in town.traffic_lights.values() for c in light.lane_connector_ids}
    joints = [(l, town.lanes[s]) for l in lanes for s in l.successor_ids if town.lanes[s].layer == LANE]
    assert lit and joints and len(table) == len(connectors) + len(joints)
    for c in connectors:
        row = table[fids[LANE_CONNECTOR][c.id]]
        assert row["exit_lane_fid"] == fids[LANE][c.predecessor_ids[0]]  # nuPlan: the lane it leaves
        assert row["entry_lane_fid"] == fids[LANE][c.successor_ids[0]]  # the lane it enters
        assert row["lane_group_connector_fid"] == fids[ROADBLOCK_CONNECTOR][c.roadblock_id]
        expected_stop = str(fids[STOP_LINE][c.stop_line_id]) if c.id in lit else ""
        assert row["traffic_light_stop_line_fids"] == expected_stop
        assert np.allclose(row["geom"].coords, c.centerline)
    columns, rows = read_gpkg_layer(path, "baseline_paths")
    baseline = {("lane", r[2]) if r[2] is not None else ("connector", r[3]): r[1] for r in rows}
    assert len(baseline) == len(rows) == len(lanes) + len(connectors) + len(joints)
    # a joint: the leading lane's last centre-line segment becomes a connector from it into its successor
    _, group_rows = read_gpkg_layer(path, "lane_group_connectors")
    groups = {r[0]: r[2:4] for r in group_rows}
    _, polygon_rows = read_gpkg_layer(path, "gen_lane_connectors_scaled_width_polygons")
    polygon = {r[0]: r[1] for r in polygon_rows}
    for a, b in joints:
        joint = fids["JOINT_CONNECTOR"][f"{a.id}>{b.id}"]
        row = table[joint]
        assert (row["exit_lane_fid"], row["entry_lane_fid"]) == (fids[LANE][a.id], fids[LANE][b.id])
        assert groups[row["lane_group_connector_fid"]] == (fids["ROADBLOCK"][a.roadblock_id],
                                                           fids["ROADBLOCK"][b.roadblock_id])
        assert np.allclose(baseline["connector", joint].coords, a.centerline[-2:])
        assert np.allclose(baseline["lane", fids[LANE][a.id]].coords, a.centerline[:-1])
        assert polygon[joint].within(a.polygon.buffer(1e-6))  # inside the lane, whose polygon stays whole
    assert min(fids["JOINT_CONNECTOR"].values()) > max(f for layer in (LANE, LANE_CONNECTOR, "ROADBLOCK",
                                                                      ROADBLOCK_CONNECTOR) for f in fids[layer].values())
    columns, rows = read_gpkg_layer(path, "stop_polygons")
    types = {r[0]: r[2] for r in rows}
    for area in (a for a in town.areas.values() if a.layer == STOP_LINE):
        assert types[fids[STOP_LINE][area.id]] == (2 if set(area.lane_ids) & lit else 1)
    assert report.joint_connectors == len(joints) and report.dropped_lane_to_lane_links == 0
    assert read_gpkg_layer(path, "meta")[1][0][1:] == ("projectedCoordSystem", "EPSG:32617")
    empty = next(r for r in reports if r.location == "us-ma-boston")
    assert empty.source_map is None and set(empty.rows.values()) == {0}
    assert read_gpkg_layer(empty.path, "lane_connectors")[1] == []  # nuPlan opens this table in every location


def test_assignment_errors_name_the_problem(tmp_path, town):
    assert default_assignment(["b", "a"]) == {"a": NUPLAN_LOCATIONS[0], "b": NUPLAN_LOCATIONS[1]}
    with pytest.raises(ValueError, match="knows only the locations"):
        default_assignment(["a", "b", "c", "d", "e"])
    with pytest.raises(ValueError, match="not a nuPlan location"):
        export_nuplan_map_root({town.map_name: town}, str(tmp_path), {town.map_name: "synth-city"})
    with pytest.raises(ValueError, match="not among"):
        export_nuplan_map_root({town.map_name: town}, str(tmp_path), {"other": "us-ma-boston"})
    with pytest.raises(ValueError, match="two maps on one location"):
        export_nuplan_map_root({"a": town, "b": town}, str(tmp_path), {"a": "us-ma-boston", "b": "us-ma-boston"})


def test_cli_exports_a_maps_folder(tmp_path, town, capsys):
    maps = tmp_path / "maps"
    save_vector_map(town, str(maps), compress=True)
    assert export_main(["--maps", str(maps), "--out", str(tmp_path / "np")]) == 0
    out = capsys.readouterr().out
    location = NUPLAN_LOCATION_OF_TOWN[town.map_name]
    assert location in out and "NUPLAN_MAPS_ROOT=" in out
    _, rows = read_gpkg_layer(str(tmp_path / "np" / location / "navsim-ext-synthetic" / "map.gpkg"), "meta")
    assert rows[1][1:] == ("navsim_ext_source_map", town.map_name)
    with pytest.raises(SystemExit, match="expected NAME=LOCATION"):
        export_main(["--maps", str(maps), "--out", str(tmp_path / "np"), "--assign", "synth-town-02"])
    (tmp_path / "none").mkdir()
    with pytest.raises(SystemExit, match="no vector map files"):
        export_main(["--maps", str(tmp_path / "none"), "--out", str(tmp_path / "np")])
    with pytest.raises(SystemExit, match="not a nuPlan location"):
        export_main(["--maps", str(maps), "--out", str(tmp_path / "np"), "--assign", "synth-town-02=mars"])



def test_cli_relabels_logs_for_a_navsim_install_and_our_loader_reads_them(tmp_path, monkeypatch):
    """--logs/--logs-out: copies with nuPlan location names, the same scenes on our maps saved under those names."""
    import pickle

    from navsim_ext.common.dataclasses import SceneFilter
    from navsim_ext.common.loader import SceneLoader
    from navsim_ext.common.map_api import clear_map_cache
    from navsim_ext.synthetic.generator import GeneratorConfig, generate

    world = tmp_path / "world"
    generate(GeneratorConfig(out_dir=str(world), num_scenes=2, seed=3, cameras=False, lidar=False), workers=1,
             progress=False)
    logs, relabelled, root = world / "navsim_logs" / "synthetic", world / "navsim_logs" / "renamed", tmp_path / "np"
    assert export_main(["--maps", str(world / "maps"), "--out", str(root), "--logs", str(logs),
                        "--logs-out", str(relabelled)]) == 0
    originals = sorted(logs.glob("*.pkl"))
    assert [p.name for p in sorted(relabelled.glob("*.pkl"))] == [p.name for p in originals]
    for path in originals:
        before, after = pickle.loads(path.read_bytes()), pickle.loads((relabelled / path.name).read_bytes())
        assert [NUPLAN_LOCATION_OF_TOWN[f["map_location"]] for f in before] == [f["map_location"] for f in after]
        renamed = ("map_location", "roadblock_ids", "traffic_lights")
        rest = [pickle.dumps({k: v for k, v in f.items() if k not in renamed}) for f in before]
        assert rest == [pickle.dumps({k: v for k, v in f.items() if k not in renamed}) for f in after]
        for a, b in zip(before, after):
            fids = json.loads((root / b["map_location"] / "navsim-ext-synthetic" / "navsim_ext_ids.json").read_text())
            assert b["traffic_lights"] == [(str(fids["fids"][LANE_CONNECTOR][c]), red) for c, red in a["traffic_lights"]]
    scene_filter = SceneFilter(num_history_frames=4, num_future_frames=10, has_route=True)
    scenes = {}
    for folder, maps in ((logs, world / "maps"), (relabelled, root)):
        monkeypatch.setenv("NUPLAN_MAPS_ROOT", str(maps))
        clear_map_cache()
        loader = SceneLoader(data_path=folder, original_sensor_path=None, scene_filter=scene_filter)
        scenes[folder] = {t: loader.get_scene_from_token(t) for t in loader.tokens}
    clear_map_cache()
    assert scenes[logs].keys() == scenes[relabelled].keys()
    from navsim_ext.pdm import pdm_score
    from navsim_ext.pdm.caching import build_metric_cache

    for token, scene in scenes[logs].items():
        other = scenes[relabelled][token]
        assert other.scene_metadata.map_name == NUPLAN_LOCATION_OF_TOWN[scene.scene_metadata.map_name]
        ids = json.loads((root / other.scene_metadata.map_name / "navsim-ext-synthetic" / "navsim_ext_ids.json").read_text())
        assert sorted(other.map_api.vector_map.lanes) == sorted(
            str(f) for layer in (LANE, LANE_CONNECTOR) for f in ids["fids"][layer].values())
        current = scene.frames[scene.scene_metadata.num_history_frames - 1]
        assert other.frames[3].roadblock_ids == [str({**ids["fids"]["ROADBLOCK"], **ids["fids"]["ROADBLOCK_CONNECTOR"]}[i])
                                                 for i in current.roadblock_ids]
        # our scorer sees the same scene on the renumbered map: the human's row is identical
        human = scene.get_future_trajectory(8).poses
        ours, theirs = pdm_score(build_metric_cache(scene), human), pdm_score(build_metric_cache(other), human)
        assert ours.keys() == theirs.keys()
        for key in ours:
            assert np.array_equal(np.asarray(ours[key]), np.asarray(theirs[key])), key
    with pytest.raises(SystemExit, match="must differ from --logs"):
        export_main(["--maps", str(world / "maps"), "--out", str(root), "--logs", str(logs), "--logs-out", str(logs)])
    with pytest.raises(SystemExit, match="go together"):
        export_main(["--maps", str(world / "maps"), "--out", str(root), "--logs", str(logs)])
    used = {f["map_location"] for p in originals for f in pickle.loads(p.read_bytes())}
    only = tmp_path / "only"  # a maps folder without the logs' towns
    save_vector_map(build_town(sorted(set(NUPLAN_LOCATION_OF_TOWN) - used)[0]), str(only))
    with pytest.raises(SystemExit, match="which is not exported"):
        export_main(["--maps", str(only), "--out", str(tmp_path / "np2"), "--logs", str(logs),
                     "--logs-out", str(tmp_path / "r2")])
