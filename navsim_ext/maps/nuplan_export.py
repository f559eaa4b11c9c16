"""Export vector maps as a nuPlan map root (``nuplan-maps-v1.0.json`` + one GeoPackage per location).

nuPlan's ``GPKGMapsDB`` reads ``<root>/<version json>`` and ``<root>/<location>/<version>/map.gpkg`` for each of its
four locations (it opens all four when it starts), and ``NuPlanMap`` builds its objects from these tables (columns
as nuplan-devkit's ``nuplan_map`` package reads them):

| nuPlan table | from | columns besides fid and geometry |
|---|---|---|
| ``lanes_polygons`` | LANE polygons | lane_fid, lane_group_fid, lane_index (0 = left-most), left/right_boundary_fid, speed_limit_mps |
| ``lane_connectors`` | LANE_CONNECTOR baselines, and the joints (below) | exit_lane_fid (from), entry_lane_fid (into), lane_group_connector_fid, speed_limit_mps, traffic_light_stop_line_fids |
| ``gen_lane_connectors_scaled_width_polygons`` | LANE_CONNECTOR polygons | lane_connector_fid, left/right_boundary_fid |
| ``baseline_paths`` / ``boundaries`` | centre lines / each lane's two edges | lane_fid or lane_connector_fid / - |
| ``lane_groups_polygons``, ``road_segments`` | ROADBLOCK polygons | - |
| ``lane_group_connectors`` | ROADBLOCK_CONNECTOR polygons, and the joints' groups | from_lane_group_fid, to_lane_group_fid, intersection_fid |
| ``intersections``, ``crosswalks``, ``walkways``, ``carpark_areas`` | the areas | - |
| ``stop_polygons`` | STOP_LINE | stop_polygon_type_fid (2 traffic light, 1 stop sign) |
| ``generic_drivable_areas`` | (none: empty) | - |
| ``meta`` (attributes) | | key, value: ``projectedCoordSystem`` |

nuPlan's lane graph has a connector between any two lanes; our generator cuts a road into consecutive roadblocks
that touch, a LANE followed directly by a LANE. Each such joint becomes a **joint connector** over the leading
lane's last centre-line segment (that lane's baseline ends one vertex earlier; its polygon stays whole, so every
polygon layer is unchanged), grouped per pair of roadblocks into a joint roadblock connector, so nuPlan's route
following (PDM-Closed's centre line) runs on; a joint that cannot be cut so (fewer than 3 centre-line points,
boundaries of another length) is dropped and counted in the :class:`ExportReport`. Ids become integer fids: the
number at the end of our ids where those are unique within a table (``lane_00002`` -> 2), else 1..n in sorted order;
joints get fids above every other; ``<location>/<version>/navsim_ext_ids.json`` records every pair.
"""
from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass, field, replace
from typing import Dict, Iterable, List, Mapping, Optional

from shapely.geometry import LineString, Polygon
from shapely.ops import unary_union

from navsim_ext.maps.gpkg_writer import Layer, SpatialReference, utm_north, write_gpkg
from navsim_ext.maps.vector_map import (
    CARPARK_AREA, CROSSWALK, INTERSECTION, LANE, LANE_CONNECTOR, ROADBLOCK, ROADBLOCK_CONNECTOR, STOP_LINE, WALKWAYS,
    VectorMap,
)

NUPLAN_LOCATIONS = ("sg-one-north", "us-ma-boston", "us-nv-las-vegas-strip", "us-pa-pittsburgh-hazelwood")
# the UTM zone (north) each nuPlan city lies in: the projected system of its GeoPackage
NUPLAN_UTM_ZONES = {"sg-one-north": 48, "us-ma-boston": 19, "us-nv-las-vegas-strip": 11,
                    "us-pa-pittsburgh-hazelwood": 17}
NUPLAN_MAP_VERSION = "nuplan-maps-v1.0"  # the version NAVSIM asks GPKGMapsDB for
STOP_TRAFFIC_LIGHT, STOP_SIGN = 2, 1  # nuPlan StopLineType values
IDS_FILE = "navsim_ext_ids.json"
JOINT_CONNECTOR, JOINT_BLOCK = "JOINT_CONNECTOR", "JOINT_ROADBLOCK_CONNECTOR"  # fid-map keys: "<lane>><lane>", "<rb>><rb>"
_AREA_TABLES = ((INTERSECTION, "intersections"), (CROSSWALK, "crosswalks"), (WALKWAYS, "walkways"),
                (CARPARK_AREA, "carpark_areas"))


@dataclass
class ExportReport:
    """What one location's export wrote and what it had to drop."""

    location: str
    source_map: Optional[str]
    path: str
    rows: Dict[str, int] = field(default_factory=dict)
    dropped_lane_to_lane_links: int = 0
    joint_connectors: int = 0
    fids: Dict[str, Dict[str, int]] = field(default_factory=dict)  # {layer: {our id: nuPlan fid}}


def integer_fids(ids: Iterable[str]) -> Dict[str, int]:
    """Our string ids of one table -> nuPlan integer fids (the trailing number if unique, else 1..n sorted)."""
    ids = sorted(set(ids))
    numbers = [re.search(r"(\d+)$", i) for i in ids]
    if all(numbers) and len({int(m.group(1)) for m in numbers}) == len(ids):
        return {i: int(m.group(1)) for i, m in zip(ids, numbers)}
    return {i: k + 1 for k, i in enumerate(ids)}


def _polygon(geometry, what: str):
    if geometry.is_empty or geometry.geom_type not in ("Polygon", "MultiPolygon"):
        raise ValueError(f"{what}: polygon is empty or not areal ({geometry.geom_type})")
    return geometry


def _joints(vmap: Optional[VectorMap], lanes, fids: Dict[str, Dict[str, int]]):
    """The lane-to-lane links that become joint connectors ``[(lane, successor)]``, their fids and those of one joint
    roadblock connector per pair of roadblocks (all above every fid in use), and how many links had to be dropped."""
    used = max([f for table in fids.values() for f in table.values()], default=0)
    joints, dropped = [], 0
    for lane in sorted(lanes, key=lambda l: fids[LANE][l.id]):
        for successor in (vmap.lanes[i] for i in lane.successor_ids):
            if successor.layer != LANE:
                continue
            if len(lane.centerline) >= 3 and len(lane.left_boundary) == len(lane.centerline) == len(lane.right_boundary):
                joints.append((lane, successor))
            else:
                dropped += 1
    joint_fids = {f"{a.id}>{b.id}": used + 1 + k for k, (a, b) in enumerate(joints)}
    used += len(joints)
    pairs = sorted({(a.roadblock_id, b.roadblock_id) for a, b in joints})
    block_fids = {f"{ra}>{rb}": used + 1 + k for k, (ra, rb) in enumerate(pairs)}
    return joints, joint_fids, block_fids, dropped


def _add_joint_rows(vmap, joints, fids, boundaries, baselines, connector_table, connector_polygons) -> dict:
    """Append each joint connector's boundaries, baseline, connector row and polygon (the leading lane's last
    segment); returns ``{(roadblock, next roadblock): [polygons]}`` for the joint roadblock connectors."""
    shapes: Dict[tuple, list] = {}
    for a, b in joints:
        own, group = fids[JOINT_CONNECTOR][f"{a.id}>{b.id}"], fids[JOINT_BLOCK][f"{a.roadblock_id}>{b.roadblock_id}"]
        sides = []
        for line in (a.left_boundary[-2:], a.right_boundary[-2:]):
            boundaries.rows.append((len(boundaries.rows) + 1, LineString(line)))
            sides.append(len(boundaries.rows))
        baselines.rows.append((len(baselines.rows) + 1, LineString(a.centerline[-2:]), None, own))
        connector_table.rows.append((own, LineString(a.centerline[-2:]), fids[LANE][a.id], fids[LANE][b.id], group,
                                     a.speed_limit_mps, ""))
        shape = Polygon(list(a.left_boundary[-2:]) + list(a.right_boundary[-2:][::-1])).buffer(0)
        connector_polygons.rows.append((own, _polygon(shape, f"{vmap.map_name}: joint {a.id} -> {b.id}"), own, *sides))
        shapes.setdefault((a.roadblock_id, b.roadblock_id), []).append(shape)
    return shapes


def _tables_for(vmap: Optional[VectorMap]):
    """The nuPlan tables of ``vmap`` (all empty for None), the fid maps, the dropped-link and the joint count."""
    lanes = [l for l in (vmap.lanes.values() if vmap else []) if l.layer == LANE]
    connectors = [l for l in (vmap.lanes.values() if vmap else []) if l.layer == LANE_CONNECTOR]
    blocks = [r for r in (vmap.roadblocks.values() if vmap else []) if r.layer == ROADBLOCK]
    block_connectors = [r for r in (vmap.roadblocks.values() if vmap else []) if r.layer == ROADBLOCK_CONNECTOR]
    areas = list(vmap.areas.values()) if vmap else []
    fids = {LANE: integer_fids(l.id for l in lanes), LANE_CONNECTOR: integer_fids(l.id for l in connectors),
            ROADBLOCK: integer_fids(r.id for r in blocks),
            ROADBLOCK_CONNECTOR: integer_fids(r.id for r in block_connectors)}
    for layer in (INTERSECTION, CROSSWALK, WALKWAYS, CARPARK_AREA, STOP_LINE):
        fids[layer] = integer_fids(a.id for a in areas if a.layer == layer)
    lit = {c for light in (vmap.traffic_lights.values() if vmap else []) for c in light.lane_connector_ids}
    joints, fids[JOINT_CONNECTOR], fids[JOINT_BLOCK], dropped = _joints(vmap, lanes, fids)
    cut = {a.id for a, _ in joints}  # lanes whose baseline ends a vertex early: their last segment is a joint's

    boundaries = Layer("boundaries", [], geometry_type="LINESTRING")
    baselines = Layer("baseline_paths", [("lane_fid", int), ("lane_connector_fid", int)], geometry_type="LINESTRING")
    boundary_of: Dict[tuple, int] = {}
    for lane in sorted(lanes, key=lambda l: fids[LANE][l.id]) + sorted(connectors, key=lambda l: fids[LANE_CONNECTOR][l.id]):
        for side, line in (("left", lane.left_boundary), ("right", lane.right_boundary)):
            boundary_of[lane.id, side] = len(boundaries.rows) + 1
            boundaries.rows.append((len(boundaries.rows) + 1, LineString(line)))
        is_lane = lane.layer == LANE
        own = fids[lane.layer][lane.id]
        path = LineString(lane.centerline[:-1]) if lane.id in cut else lane.baseline_path
        baselines.rows.append((len(baselines.rows) + 1, path, own if is_lane else None, None if is_lane else own))

    lane_columns = [("lane_fid", int), ("lane_group_fid", int), ("lane_index", int), ("left_boundary_fid", int),
                    ("right_boundary_fid", int), ("speed_limit_mps", float)]
    lane_table = Layer("lanes_polygons", lane_columns, geometry_type="GEOMETRY")
    for lane in lanes:
        block = vmap.roadblocks[lane.roadblock_id]
        if block.layer != ROADBLOCK:
            raise ValueError(f"{vmap.map_name}: lane {lane.id} sits in {block.id}, which is no ROADBLOCK")
        lane_table.rows.append((fids[LANE][lane.id], _polygon(lane.polygon, f"{vmap.map_name}: lane {lane.id}"),
                                fids[LANE][lane.id], fids[ROADBLOCK][block.id], block.lane_ids.index(lane.id),
                                boundary_of[lane.id, "left"], boundary_of[lane.id, "right"], lane.speed_limit_mps))

    connector_table = Layer("lane_connectors", [
        ("exit_lane_fid", int), ("entry_lane_fid", int), ("lane_group_connector_fid", int),
        ("speed_limit_mps", float), ("traffic_light_stop_line_fids", str)], geometry_type="LINESTRING")
    connector_polygons = Layer("gen_lane_connectors_scaled_width_polygons", [
        ("lane_connector_fid", int), ("left_boundary_fid", int), ("right_boundary_fid", int)], geometry_type="GEOMETRY")
    for c in connectors:
        ends = [vmap.lanes[i] for i in c.predecessor_ids + c.successor_ids]
        if len(c.predecessor_ids) != 1 or len(c.successor_ids) != 1 or any(e.layer != LANE for e in ends):
            raise ValueError(f"{vmap.map_name}: lane connector {c.id} must join exactly one LANE to one LANE "
                             f"(nuPlan's exit/entry lane), has {c.predecessor_ids} -> {c.successor_ids}")
        stop = str(fids[STOP_LINE][c.stop_line_id]) if c.id in lit and c.stop_line_id in fids[STOP_LINE] else ""
        own = fids[LANE_CONNECTOR][c.id]
        connector_table.rows.append((own, c.baseline_path, fids[LANE][c.predecessor_ids[0]],
                                     fids[LANE][c.successor_ids[0]], fids[ROADBLOCK_CONNECTOR][c.roadblock_id],
                                     c.speed_limit_mps, stop))
        connector_polygons.rows.append((own, _polygon(c.polygon, f"{vmap.map_name}: lane connector {c.id}"), own,
                                        boundary_of[c.id, "left"], boundary_of[c.id, "right"]))
    joint_shapes = _add_joint_rows(vmap, joints, fids, boundaries, baselines, connector_table, connector_polygons)

    groups = Layer("lane_groups_polygons", [], geometry_type="GEOMETRY")
    segments = Layer("road_segments", [], geometry_type="GEOMETRY")
    for block in blocks:
        shape = _polygon(block.shape, f"{vmap.map_name}: roadblock {block.id}")
        groups.rows.append((fids[ROADBLOCK][block.id], shape))
        segments.rows.append((fids[ROADBLOCK][block.id], shape))
    group_connectors = Layer("lane_group_connectors", [("from_lane_group_fid", int), ("to_lane_group_fid", int),
                                                       ("intersection_fid", int)], geometry_type="GEOMETRY")
    for block in block_connectors:
        if len(block.predecessor_ids) != 1 or len(block.successor_ids) != 1:
            raise ValueError(f"{vmap.map_name}: roadblock connector {block.id} must join one roadblock to one, "
                             f"has {block.predecessor_ids} -> {block.successor_ids}")
        crossing = fids[INTERSECTION].get(block.intersection_id) if block.intersection_id else None
        group_connectors.rows.append((fids[ROADBLOCK_CONNECTOR][block.id],
                                      _polygon(block.shape, f"{vmap.map_name}: roadblock connector {block.id}"),
                                      fids[ROADBLOCK][block.predecessor_ids[0]],
                                      fids[ROADBLOCK][block.successor_ids[0]], crossing))
    for (ra, rb), shapes in sorted(joint_shapes.items()):
        group_connectors.rows.append((fids[JOINT_BLOCK][f"{ra}>{rb}"], unary_union(shapes), fids[ROADBLOCK][ra],
                                      fids[ROADBLOCK][rb], None))

    area_tables = []
    for layer, table in _AREA_TABLES:
        out = Layer(table, [], geometry_type="GEOMETRY")
        out.rows = [(fids[layer][a.id], _polygon(a.shape, f"{vmap.map_name}: {layer} {a.id}"))
                    for a in areas if a.layer == layer]
        area_tables.append(out)
    stops = Layer("stop_polygons", [("stop_polygon_type_fid", int)], geometry_type="GEOMETRY")
    stops.rows = [(fids[STOP_LINE][a.id], _polygon(a.shape, f"{vmap.map_name}: STOP_LINE {a.id}"),
                   STOP_TRAFFIC_LIGHT if set(a.lane_ids) & lit else STOP_SIGN) for a in areas if a.layer == STOP_LINE]
    generic = Layer("generic_drivable_areas", [], geometry_type="GEOMETRY")
    tables = [lane_table, connector_table, connector_polygons, baselines, boundaries, groups, segments,
              group_connectors, *area_tables, stops, generic]
    return tables, fids, dropped, len(joints)


def export_location(vmap: Optional[VectorMap], root: str, location: str, version: str,
                    srs: SpatialReference) -> ExportReport:
    """Write ``<root>/<location>/<version>/map.gpkg`` (empty tables for ``vmap=None``) and its id file."""
    tables, fids, dropped, joint_count = _tables_for(vmap)
    meta = Layer("meta", [("key", str), ("value", str)])
    meta.rows = [(1, None, "projectedCoordSystem", f"{srs.organization}:{srs.code}"),
                 (2, None, "navsim_ext_source_map", vmap.map_name if vmap else "")]
    folder = os.path.join(root, location, version)
    path = write_gpkg(os.path.join(folder, "map.gpkg"), tables + [meta], srs)
    with open(os.path.join(folder, IDS_FILE), "w", encoding="utf-8") as f:
        json.dump({"source_map": vmap.map_name if vmap else None, "fids": fids}, f, indent=1, sort_keys=True)
    return ExportReport(location, vmap.map_name if vmap else None, path,
                        {t.name: len(t.rows) for t in tables}, dropped, joint_count, fids)


def renumbered(vmap: VectorMap, map_name: str, fids: Mapping[str, Mapping[str, int]]) -> VectorMap:
    """``vmap`` named ``map_name`` with every lane, roadblock and area id replaced by its fid (as a string), so our
    tools read logs relabelled for nuPlan (ids as nuPlan's map API gives them). Drops ``metadata.sites`` (the
    generator's own ids); ValueError if two objects of one of our tables would share a fid."""
    tables = {"lanes": {**fids[LANE], **fids[LANE_CONNECTOR]},
              "roadblocks": {**fids[ROADBLOCK], **fids[ROADBLOCK_CONNECTOR]},
              "areas": {k: v for layer in (INTERSECTION, CROSSWALK, WALKWAYS, CARPARK_AREA, STOP_LINE)
                        for k, v in fids[layer].items()}}
    for table, ids in tables.items():
        if len(set(ids.values())) != len(ids):
            raise ValueError(f"{vmap.map_name}: two {table} of different layers share a fid; give them unique "
                             "numeric suffixes to renumber the map")

    def new(table: str, old: Optional[str]) -> Optional[str]:
        return None if old is None else str(tables[table][old])

    lanes = {new("lanes", l.id): replace(
        l, id=new("lanes", l.id), roadblock_id=new("roadblocks", l.roadblock_id),
        successor_ids=[new("lanes", i) for i in l.successor_ids], predecessor_ids=[new("lanes", i) for i in l.predecessor_ids],
        left_neighbor_id=new("lanes", l.left_neighbor_id), right_neighbor_id=new("lanes", l.right_neighbor_id),
        stop_line_id=new("areas", l.stop_line_id)) for l in vmap.lanes.values()}
    blocks = {new("roadblocks", r.id): replace(
        r, id=new("roadblocks", r.id), lane_ids=[new("lanes", i) for i in r.lane_ids],
        successor_ids=[new("roadblocks", i) for i in r.successor_ids],
        predecessor_ids=[new("roadblocks", i) for i in r.predecessor_ids],
        intersection_id=new("areas", r.intersection_id)) for r in vmap.roadblocks.values()}
    areas = {new("areas", a.id): replace(a, id=new("areas", a.id), lane_ids=[new("lanes", i) for i in a.lane_ids])
             for a in vmap.areas.values()}
    lights = {t.id: replace(t, lane_connector_ids=[new("lanes", i) for i in t.lane_connector_ids])
              for t in vmap.traffic_lights.values()}
    metadata = {k: v for k, v in vmap.metadata.items() if k != "sites"}
    metadata["renumbered_from"] = vmap.map_name
    out = VectorMap(map_name, lanes, blocks, areas, lights, metadata)
    out.validate(f"{vmap.map_name} renumbered as {map_name}")
    return out


def default_assignment(map_names: Iterable[str]) -> Dict[str, str]:
    """Sorted map names -> nuPlan's locations in sorted order; ValueError if there are more than four."""
    names = sorted(map_names)
    if len(names) > len(NUPLAN_LOCATIONS):
        raise ValueError(f"{len(names)} maps {names}: nuPlan (and NAVSIM, which asserts the name) knows only the "
                         f"locations {list(NUPLAN_LOCATIONS)}; export at most four, or pass an explicit assignment")
    return dict(zip(names, NUPLAN_LOCATIONS))


def export_nuplan_map_root(maps: Mapping[str, VectorMap], root: str, assignment: Optional[Mapping[str, str]] = None,
                           version: str = "navsim-ext-synthetic",
                           map_version: str = NUPLAN_MAP_VERSION) -> List[ExportReport]:
    """Write a nuPlan map root for ``maps`` ({map name: VectorMap}); locations not assigned get empty maps.

    ``assignment`` maps our map names to nuPlan location names (default :func:`default_assignment`); the root then
    holds ``<map_version>.json`` and all four ``<location>/<version>/map.gpkg``, as ``GPKGMapsDB`` expects. Each
    location's tables are declared in its city's UTM zone (:data:`NUPLAN_UTM_ZONES`); coordinates are written as
    they are (nuPlan reprojects to the ``projectedCoordSystem`` of ``meta``, the same system: no change).
    """
    assignment = dict(assignment) if assignment is not None else default_assignment(maps)
    for name, location in assignment.items():
        if name not in maps:
            raise ValueError(f"assignment names map {name!r}, which is not among {sorted(maps)}")
        if location not in NUPLAN_LOCATIONS:
            raise ValueError(f"map {name!r} assigned to {location!r}: not a nuPlan location {list(NUPLAN_LOCATIONS)}")
    if len(set(assignment.values())) != len(assignment):
        raise ValueError(f"assignment {assignment} puts two maps on one location")
    by_location = {loc: maps[name] for name, loc in assignment.items()}
    reports = [export_location(by_location.get(loc), root, loc, version, utm_north(NUPLAN_UTM_ZONES[loc]))
               for loc in NUPLAN_LOCATIONS]
    with open(os.path.join(root, f"{map_version}.json"), "w", encoding="utf-8") as f:
        json.dump({loc: {"version": version, "layers": {}} for loc in NUPLAN_LOCATIONS}, f, indent=1, sort_keys=True)
    return reports
