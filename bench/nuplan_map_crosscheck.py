"""Cross-check of our vector maps against nuplan-devkit's real ``NuPlanMap`` reading their nuPlan-format export.

Exports the four synthetic towns (``navsim_ext.maps.nuplan_export``), opens the export with nuPlan's own map API
(``get_maps_api``, GeoPackage read through pyogrio / GDAL), and compares, location by location:

- PIE's BEV semantic map target (``pie_agent.bev_semantic.rasterize_map``: the nuPlan branch of
  ``MapGeometryAdapter`` against our ``VectorMapAPI``) at poses along every lane and connector, for every road
  target and two BEV radii: identical rasters or not, and the differing pixels;
- ``get_proximal_map_objects`` around the same poses, layer by layer (the id sets, our ids mapped to fids);
- every object: polygons (area of the symmetric difference), baselines and boundaries (largest vertex distance),
  speed limits, lane index and roadblock, connector entry / exit lanes, roadblock-connector ends, the lanes of each
  roadblock, traffic-light stop lines; the lane graph, with the lane-to-lane links nuPlan cannot hold counted;
- nuPlan's DRIVABLE_AREA (road segments, intersections, generic drivable areas, car parks) against our
  drivable layers (roadblocks, intersections, car parks): the areas' symmetric difference, and random points
  around the poses through ``is_in_layer``;
- ``navsim_ext.common.map_api.resolve_map_api`` on the export: it must hand back nuPlan's map, not ours.

Needs an environment with nuplan-devkit's map dependencies (geopandas, pyogrio, pyproj, rasterio, pandas,
aioboto3, retry): see docs/maps.md "nuPlan-format export". Writes ``bench/results/nuplan_map_crosscheck.json``.

    python bench/nuplan_map_crosscheck.py --nuplan PATH [--poses-per-map 200]

PATH is a nuplan-devkit checkout or a bare git directory (then ``git archive HEAD nuplan`` is used).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import shapely

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

from code_version import code_version, repository_commit, source_folder  # noqa: E402

from navsim_ext.maps.nuplan_export import (  # noqa: E402
    JOINT_BLOCK, JOINT_CONNECTOR, NUPLAN_MAP_VERSION, export_nuplan_map_root,
)
from navsim_ext.maps.queries import VectorMapAPI  # noqa: E402
from navsim_ext.maps.vector_map import CARPARK_AREA, INTERSECTION, LANE, LANE_CONNECTOR, ROADBLOCK  # noqa: E402
from navsim_ext.synthetic.layouts import MAP_NAMES, NUPLAN_LOCATION_OF_TOWN, build_town  # noqa: E402
from pie_agent.bev_semantic import ROAD_TARGETS, rasterize_map  # noqa: E402

OBJECT_LAYERS = ("LANE", "LANE_CONNECTOR", "ROADBLOCK", "ROADBLOCK_CONNECTOR", "INTERSECTION", "CROSSWALK",
                 "WALKWAYS", "CARPARK_AREA", "STOP_LINE")
BEV_FRAME = (128, 256)  # PIEConfig's bev_semantic_height x bev_semantic_width
BEV_RADII = (32.0, 64.0)
PROXIMAL_RADIUS = 30.0


def poses_along_lanes(vmap, limit: int) -> np.ndarray:
    """(P, 3) global poses at the middle of every lane and connector (sorted by id, evenly thinned to ``limit``)."""
    poses = []
    for lane_id in sorted(vmap.lanes):
        line = shapely.LineString(vmap.lanes[lane_id].centerline)
        a, b = line.interpolate(0.5 * line.length - 0.5), line.interpolate(0.5 * line.length + 0.5)
        poses.append((a.x, a.y, np.arctan2(b.y - a.y, b.x - a.x)))
    poses = np.asarray(poses)
    return poses[np.linspace(0, len(poses) - 1, min(limit, len(poses))).round().astype(int)]


def compare_rasters(ours, theirs, poses) -> dict:
    out = {}
    for target in sorted(ROAD_TARGETS):
        for radius in BEV_RADII:
            diffs, t_ours, t_theirs = [], 0.0, 0.0
            for pose in poses:
                t0 = time.perf_counter()
                a = rasterize_map(ours, pose, BEV_FRAME, radius, target)
                t1 = time.perf_counter()
                b = rasterize_map(theirs, pose, BEV_FRAME, radius, target)
                t_ours, t_theirs = t_ours + t1 - t0, t_theirs + time.perf_counter() - t1
                diffs.append(int((a != b).sum()))
            diffs = np.asarray(diffs)
            out[f"{target}_r{radius:g}"] = {
                "poses": len(poses), "identical": int((diffs == 0).sum()), "max_differing_pixels": int(diffs.max()),
                "mean_differing_pixels": float(diffs.mean()), "ms_per_raster_ours": 1e3 * t_ours / len(poses),
                "ms_per_raster_nuplan": 1e3 * t_theirs / len(poses)}
    return out


def compare_proximal(ours, theirs, poses, fids, layer_enum, point_cls) -> dict:
    out = {name: {"poses": 0, "same_ids": 0} for name in OBJECT_LAYERS}
    layers = [layer_enum[n] for n in OBJECT_LAYERS]
    # the export's joint connectors have no counterpart in our map: left out of nuPlan's sets
    joints = {str(f) for key in (JOINT_CONNECTOR, JOINT_BLOCK) for f in fids[key].values()}
    for pose in poses:
        mine = ours.get_proximal_map_objects(pose[:2], PROXIMAL_RADIUS, OBJECT_LAYERS)
        found = theirs.get_proximal_map_objects(point_cls(float(pose[0]), float(pose[1])), PROXIMAL_RADIUS, layers)
        for name, layer in zip(OBJECT_LAYERS, layers):
            expected = {str(fids[name][o.id]) for o in mine[name]}
            out[name]["poses"] += 1
            out[name]["same_ids"] += int(expected == {o.id for o in found[layer]} - joints)
    return out


def _vertex_distance(a, b) -> float:
    a, b = np.asarray(a)[:, :2], np.asarray(b)[:, :2]
    return float(np.abs(a - b).max()) if a.shape == b.shape else float("inf")


def compare_objects(vmap, theirs, fids, layer_enum) -> dict:
    """Largest geometric differences and counts of attribute mismatches over every object of the map."""
    get = theirs.get_map_object
    polygon_diff, line_diff, mismatches = 0.0, 0.0, []
    lit = {c for light in vmap.traffic_lights.values() for c in light.lane_connector_ids}
    joint_out, joint_in = {}, {}  # our lane id -> the joint connectors' fids leaving / entering it
    for key, fid in fids[JOINT_CONNECTOR].items():
        a, b = key.split(">")
        joint_out.setdefault(a, set()).add(str(fid))
        joint_in.setdefault(b, set()).add(str(fid))
        obj, lane = get(str(fid), layer_enum.LANE_CONNECTOR), vmap.lanes[a]
        line_diff = max(line_diff, _vertex_distance(obj.baseline_path.linestring.coords, lane.centerline[-2:]))
        ends = ([e.id for e in obj.incoming_edges], [e.id for e in obj.outgoing_edges])
        parent = obj.parent
        if ends != ([str(fids[LANE][a])], [str(fids[LANE][b])]) or not obj.polygon.within(lane.polygon.buffer(1e-6)) \
                or ([e.id for e in parent.incoming_edges], [e.id for e in parent.outgoing_edges]) != (
                    [str(fids[ROADBLOCK][lane.roadblock_id])], [str(fids[ROADBLOCK][vmap.lanes[b].roadblock_id])]):
            mismatches.append(f"joint {key}: edges {ends}")
    for lane in vmap.lanes.values():
        layer = lane.layer
        obj = get(str(fids[layer][lane.id]), layer_enum[layer])
        polygon_diff = max(polygon_diff, obj.polygon.symmetric_difference(lane.polygon).area)
        # a lane followed by a joint connector hands its last segment to it (its baseline ends a vertex early)
        centerline = lane.centerline[:-1] if lane.id in joint_out else lane.centerline
        line_diff = max(line_diff, _vertex_distance(obj.baseline_path.linestring.coords, centerline),
                        _vertex_distance(obj.left_boundary.linestring.coords, lane.left_boundary),
                        _vertex_distance(obj.right_boundary.linestring.coords, lane.right_boundary))
        if obj.speed_limit_mps != lane.speed_limit_mps:
            mismatches.append(f"{lane.id}: speed limit {obj.speed_limit_mps} != {lane.speed_limit_mps}")
        if obj.get_roadblock_id() != str(fids[vmap.roadblocks[lane.roadblock_id].layer][lane.roadblock_id]):
            mismatches.append(f"{lane.id}: roadblock {obj.get_roadblock_id()}")
        in_ids = {e.id for e in obj.incoming_edges}
        out_ids = {e.id for e in obj.outgoing_edges}
        if layer == LANE:
            block = vmap.roadblocks[lane.roadblock_id]
            if obj.index != block.lane_ids.index(lane.id):
                mismatches.append(f"{lane.id}: lane index {obj.index}")
            want_out = {str(fids[LANE_CONNECTOR][s]) for s in lane.successor_ids if vmap.lanes[s].layer == LANE_CONNECTOR}
            want_in = {str(fids[LANE_CONNECTOR][p]) for p in lane.predecessor_ids
                       if vmap.lanes[p].layer == LANE_CONNECTOR}
            want_out |= joint_out.get(lane.id, set())
            want_in |= joint_in.get(lane.id, set())
        else:
            want_in = {str(fids[LANE][p]) for p in lane.predecessor_ids}
            want_out = {str(fids[LANE][s]) for s in lane.successor_ids}
            if obj.has_traffic_lights() != (lane.id in lit):
                mismatches.append(f"{lane.id}: has_traffic_lights {obj.has_traffic_lights()}")
            if lane.id in lit and [s.id for s in obj.stop_lines] != [str(fids["STOP_LINE"][lane.stop_line_id])]:
                mismatches.append(f"{lane.id}: stop lines {[s.id for s in obj.stop_lines]}")
        if (in_ids, out_ids) != (want_in, want_out):
            mismatches.append(f"{lane.id}: edges {sorted(in_ids)} -> {sorted(out_ids)}")
    for block in vmap.roadblocks.values():
        obj = get(str(fids[block.layer][block.id]), layer_enum[block.layer])
        polygon_diff = max(polygon_diff, obj.polygon.symmetric_difference(block.shape).area)
        interior = {e.id for e in obj.interior_edges}
        lane_layer = LANE if block.layer == ROADBLOCK else LANE_CONNECTOR
        if interior != {str(fids[lane_layer][i]) for i in block.lane_ids}:
            mismatches.append(f"{block.id}: interior lanes {sorted(interior)}")
        if block.layer != ROADBLOCK:
            ends = ([e.id for e in obj.incoming_edges], [e.id for e in obj.outgoing_edges])
            want = ([str(fids[ROADBLOCK][block.predecessor_ids[0]])], [str(fids[ROADBLOCK][block.successor_ids[0]])])
            if ends != want:
                mismatches.append(f"{block.id}: ends {ends}")
    for area in vmap.areas.values():
        obj = get(str(fids[area.layer][area.id]), layer_enum[area.layer])
        polygon_diff = max(polygon_diff, obj.polygon.symmetric_difference(area.shape).area)
    return {"objects": len(vmap.lanes) + len(vmap.roadblocks) + len(vmap.areas),
            "joint_connectors": len(fids[JOINT_CONNECTOR]), "joint_roadblock_connectors": len(fids[JOINT_BLOCK]),
            "max_polygon_symmetric_difference_m2": polygon_diff, "max_line_vertex_distance_m": line_diff,
            "attribute_mismatches": len(mismatches), "mismatch_examples": mismatches[:10]}


def compare_drivable(vmap, theirs, poses, layer_enum, point_cls, points_per_pose: int = 25) -> dict:
    """nuPlan's DRIVABLE_AREA table (the union NuPlanMap builds) against our drivable layers, as areas and at
    points around the poses through the public ``is_in_layer``."""
    ours = shapely.union_all([o.shape for o in vmap.roadblocks.values() if o.layer == ROADBLOCK]
                             + [a.shape for a in vmap.areas.values() if a.layer in (INTERSECTION, CARPARK_AREA)])
    table = theirs._get_vector_map_layer(layer_enum.DRIVABLE_AREA)  # private, but the one place the union lives
    nuplan_union = shapely.union_all(list(table.geometry))
    rng = np.random.default_rng(0)
    offsets = rng.uniform(-16.0, 16.0, size=(len(poses), points_per_pose, 2))
    xy = (poses[:, None, :2] + offsets).reshape(-1, 2)
    mine = shapely.contains_xy(ours, xy[:, 0], xy[:, 1])
    found = np.array([theirs.is_in_layer(point_cls(float(x), float(y)), layer_enum.DRIVABLE_AREA) for x, y in xy])
    return {"area_ours_m2": float(ours.area), "area_nuplan_m2": float(nuplan_union.area),
            "symmetric_difference_m2": float(ours.symmetric_difference(nuplan_union).area),
            "points": int(len(xy)), "inside_ours": int(mine.sum()), "points_differ": int((mine != found).sum())}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--nuplan", type=Path, required=True, help="nuplan-devkit checkout or bare git dir")
    parser.add_argument("--poses-per-map", type=int, default=200, help="BEV / proximity poses per town")
    parser.add_argument("--out", type=Path, default=REPO / "bench" / "results" / "nuplan_map_crosscheck.json")
    args = parser.parse_args()
    started = time.time()
    with tempfile.TemporaryDirectory() as scratch:
        sys.path.insert(0, str(source_folder(args.nuplan, "nuplan", Path(scratch))))
        os.environ.setdefault("NUPLAN_DATA_STORE", "local")
        try:
            import pyogrio
            from nuplan.common.actor_state.state_representation import Point2D
            from nuplan.common.maps.maps_datatypes import SemanticMapLayer
            from nuplan.common.maps.nuplan_map.map_factory import get_maps_api
        except ImportError as err:
            raise SystemExit(f"nuplan-devkit's map API does not import here ({err}); see docs/maps.md") from None
        from navsim_ext.common.map_api import clear_map_cache, resolve_map_api

        root = Path(scratch) / "maps"
        maps = {name: build_town(name) for name in MAP_NAMES}
        reports = export_nuplan_map_root(maps, str(root), NUPLAN_LOCATION_OF_TOWN)
        os.environ["NUPLAN_MAPS_ROOT"] = str(root)
        clear_map_cache()
        result = {"nuplan_source": str(args.nuplan), "nuplan_commit": repository_commit(args.nuplan),
                  "code": code_version(), "gdal": pyogrio.__gdal_version_string__,
                  "python": platform.python_version(), "bev_frame": list(BEV_FRAME), "locations": {}}
        for report in reports:
            if report.source_map is None:
                continue
            vmap, location = maps[report.source_map], report.location
            fids = json.loads((Path(report.path).parent / "navsim_ext_ids.json").read_text())["fids"]
            theirs = get_maps_api(str(root), NUPLAN_MAP_VERSION, location)
            ours = VectorMapAPI(vmap)
            resolved = resolve_map_api(location)
            poses = poses_along_lanes(vmap, args.poses_per_map)
            t0 = time.time()
            entry = {"source_map": report.source_map, "rows": report.rows,
                     "resolve_map_api_type": type(resolved).__module__ + "." + type(resolved).__name__,
                     "bev": compare_rasters(ours, theirs, poses),
                     "proximal": compare_proximal(ours, theirs, poses, fids, SemanticMapLayer, Point2D),
                     "objects": compare_objects(vmap, theirs, fids, SemanticMapLayer),
                     "drivable_area": compare_drivable(vmap, theirs, poses, SemanticMapLayer, Point2D)}
            entry["seconds"] = round(time.time() - t0, 1)
            result["locations"][location] = entry
            bev = entry["bev"]
            print(f"{location:28s} {report.source_map}: BEV identical "
                  f"{sum(v['identical'] for v in bev.values())}/{sum(v['poses'] for v in bev.values())}, "
                  f"proximal same {sum(v['same_ids'] for v in entry['proximal'].values())}/"
                  f"{sum(v['poses'] for v in entry['proximal'].values())}, attribute mismatches "
                  f"{entry['objects']['attribute_mismatches']}, drivable points differ "
                  f"{entry['drivable_area']['points_differ']}"
                  f" ({entry['seconds']} s)", flush=True)
    result["seconds"] = round(time.time() - started, 1)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1, sort_keys=True))
    print(f"wrote {args.out} ({result['seconds']} s)")


if __name__ == "__main__":
    main()
