"""Map-building blocks: a ``MapBuilder`` that collects nuPlan-layer objects, two-way roads split into
roadblocks, sidewalks, and lane connectors between two lanes (cubic Hermite curves)."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, List, Optional, Tuple

import numpy as np
from shapely.geometry import MultiPolygon, Polygon
from shapely.ops import unary_union

from navsim_ext.maps.geometry import arc_length, hermite, offset, resample
from navsim_ext.maps.vector_map import (
    LANE, LANE_CONNECTOR, ROADBLOCK, ROADBLOCK_CONNECTOR, Area, Lane, Roadblock, TrafficLight, VectorMap,
)

POINT_SPACING_M = 2.0  # centreline vertex spacing: fine enough for curves of radius >= 30 m


@dataclass
class RoadSide:
    """The roadblocks of one travel direction of a road, in travel order; lanes left-most first."""

    roadblock_ids: List[str]
    lane_ids: List[List[str]]  # per roadblock


@dataclass
class MapBuilder:
    """Accumulates map objects in a site-local frame and places them with a rigid transform."""

    map_name: str
    lanes: Dict[str, Lane] = field(default_factory=dict)
    roadblocks: Dict[str, Roadblock] = field(default_factory=dict)
    areas: Dict[str, Area] = field(default_factory=dict)
    lights: Dict[str, TrafficLight] = field(default_factory=dict)
    sites: List[dict] = field(default_factory=list)
    origin: Tuple[float, float] = (0.0, 0.0)
    yaw: float = 0.0
    _counter: int = 0

    def next_id(self, prefix: str) -> str:
        self._counter += 1
        return f"{prefix}{self._counter:05d}"

    def place(self, pts: np.ndarray) -> np.ndarray:
        """Site-local (N, 2) -> global (N, 2)."""
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        pts = np.asarray(pts, dtype=np.float64)
        return np.stack([self.origin[0] + c * pts[:, 0] - s * pts[:, 1],
                         self.origin[1] + s * pts[:, 0] + c * pts[:, 1]], axis=1)

    def add_area(self, layer: str, polygon_local: np.ndarray, lane_ids: Optional[List[str]] = None) -> str:
        area_id = self.next_id(layer.lower()[:3] + "_")
        self.areas[area_id] = Area(area_id, layer, self.place(polygon_local), list(lane_ids or []))
        return area_id

    def build(self, metadata: dict) -> VectorMap:
        meta = dict(metadata)
        meta["sites"] = self.sites
        vmap = VectorMap(self.map_name, self.lanes, self.roadblocks, self.areas, self.lights, meta)
        vmap.validate(self.map_name)
        return vmap


def _link(builder: MapBuilder, from_lane: str, to_lane: str) -> None:
    builder.lanes[from_lane].successor_ids.append(to_lane)
    builder.lanes[to_lane].predecessor_ids.append(from_lane)


def _link_roadblocks(builder: MapBuilder, a: str, b: str) -> None:
    if b not in builder.roadblocks[a].successor_ids:
        builder.roadblocks[a].successor_ids.append(b)
        builder.roadblocks[b].predecessor_ids.append(a)


def split_lengths(total: float, rng: np.random.Generator, lo: float = 40.0, hi: float = 90.0) -> List[float]:
    """Cut a road of ``total`` metres into roadblock lengths within [lo, hi] (the last one absorbs the rest)."""
    cuts, s = [0.0], 0.0
    while total - s > hi:
        step = float(rng.uniform(lo, hi))
        if total - (s + step) < lo:
            break
        s += step
        cuts.append(s)
    cuts.append(total)
    return cuts


def add_road_side(builder: MapBuilder, ref: np.ndarray, n_lanes: int, width: float, speed: float,
                  cuts: List[float], inner_offset: float = 0.0) -> RoadSide:
    """Lanes right of the (site-local) reference polyline ``ref`` travelling along it, one roadblock per cut."""
    ref = resample(ref, POINT_SPACING_M / 2.0)
    s = arc_length(ref)
    # offset the whole reference once, then cut: consecutive roadblocks share their boundary points exactly
    offsets = {}
    for i in range(n_lanes):
        offsets[("c", i)] = offset(ref, -(inner_offset + (i + 0.5) * width))
        offsets[("l", i)] = offset(ref, -(inner_offset + i * width))
        offsets[("r", i)] = offset(ref, -(inner_offset + (i + 1) * width))
    side = RoadSide([], [])
    prev_lanes: Optional[List[str]] = None
    for k in range(len(cuts) - 1):
        n_pts = max(int(np.ceil((cuts[k + 1] - cuts[k]) / POINT_SPACING_M)), 1) + 1
        s_seg = np.linspace(cuts[k], cuts[k + 1], n_pts)

        def cut(line, s_seg=s_seg):
            return np.stack([np.interp(s_seg, s, line[:, 0]), np.interp(s_seg, s, line[:, 1])], axis=1)
        rb_id = builder.next_id("rb_")
        lane_ids = []
        for i in range(n_lanes):
            lane_id = builder.next_id("lane_")
            left, right, center = cut(offsets[("l", i)]), cut(offsets[("r", i)]), cut(offsets[("c", i)])
            builder.lanes[lane_id] = Lane(lane_id, LANE, rb_id, builder.place(center), builder.place(left),
                                          builder.place(right), speed)
            lane_ids.append(lane_id)
        for i in range(n_lanes):
            lane = builder.lanes[lane_ids[i]]
            lane.left_neighbor_id = lane_ids[i - 1] if i > 0 else None
            lane.right_neighbor_id = lane_ids[i + 1] if i + 1 < n_lanes else None
        poly = np.concatenate([builder.lanes[lane_ids[0]].left_boundary,
                               builder.lanes[lane_ids[-1]].right_boundary[::-1]])
        builder.roadblocks[rb_id] = Roadblock(rb_id, ROADBLOCK, lane_ids, poly)
        if prev_lanes is not None:
            _link_roadblocks(builder, side.roadblock_ids[-1], rb_id)
            for a, b in zip(prev_lanes, lane_ids):
                _link(builder, a, b)
        side.roadblock_ids.append(rb_id)
        side.lane_ids.append(lane_ids)
        prev_lanes = lane_ids
    return side


def add_two_way_road(builder: MapBuilder, ref: np.ndarray, n_fwd: int, n_bwd: int, width: float, speed: float,
                     rng: np.random.Generator, median: float = 0.0, sidewalk: bool = True) -> Tuple[RoadSide, RoadSide]:
    """A road along ``ref``: ``n_fwd`` lanes travelling along it (right side), ``n_bwd`` against it, sidewalks."""
    total = float(arc_length(resample(ref, 1.0))[-1])
    cuts = split_lengths(total, rng)
    fwd = add_road_side(builder, ref, n_fwd, width, speed, cuts, median / 2.0)
    ref_rev = ref[::-1].copy()
    cuts_rev = [total - c for c in cuts[::-1]]
    bwd = add_road_side(builder, ref_rev, n_bwd, width, speed, cuts_rev, median / 2.0)
    if sidewalk:
        add_sidewalk(builder, ref, median / 2.0 + n_fwd * width + 0.3, 2.5, side=-1)
        add_sidewalk(builder, ref, median / 2.0 + n_bwd * width + 0.3, 2.5, side=+1)
    return fwd, bwd


def add_sidewalk(builder: MapBuilder, ref: np.ndarray, inner: float, width: float, side: int) -> str:
    """WALKWAYS strip between lateral offsets ``side*inner`` and ``side*(inner+width)`` of ``ref``."""
    ref = resample(ref, POINT_SPACING_M)
    a = offset(ref, side * inner)
    b = offset(ref, side * (inner + width))
    return builder.add_area("WALKWAYS", np.concatenate([a, b[::-1]]))


def add_connector(builder: MapBuilder, from_lane: str, to_lane: str, width: float, turn_type: str,
                  speed: float) -> str:
    """LANE_CONNECTOR from the end of ``from_lane`` to the start of ``to_lane`` (global coordinates)."""
    a, b = builder.lanes[from_lane].centerline, builder.lanes[to_lane].centerline
    h0 = float(np.arctan2(*(a[-1] - a[-2])[::-1]))
    h1 = float(np.arctan2(*(b[1] - b[0])[::-1]))
    center = hermite(a[-1], h0, b[0], h1, spacing=1.0)
    lane_id = builder.next_id("lc_")
    builder.lanes[lane_id] = Lane(lane_id, LANE_CONNECTOR, "", center, offset(center, width / 2.0),
                                  offset(center, -width / 2.0), speed, turn_type=turn_type)
    _link(builder, from_lane, lane_id)
    _link(builder, lane_id, to_lane)
    return lane_id


def group_connectors(builder: MapBuilder, connector_ids: List[str], intersection_id: Optional[str]) -> None:
    """Put connectors into ROADBLOCK_CONNECTORs, one per (entry roadblock, exit roadblock) pair (nuPlan grouping)."""
    groups: Dict[Tuple[str, str], List[str]] = {}
    for lc in connector_ids:
        lane = builder.lanes[lc]
        src = builder.lanes[lane.predecessor_ids[0]].roadblock_id
        dst = builder.lanes[lane.successor_ids[0]].roadblock_id
        groups.setdefault((src, dst), []).append(lc)
    for (src, dst), members in sorted(groups.items()):
        rbc_id = builder.next_id("rbc_")
        shape = unary_union([builder.lanes[m].polygon for m in members])
        if isinstance(shape, MultiPolygon) or not isinstance(shape, Polygon):
            shape = shape.convex_hull
        ring = np.asarray(shape.exterior.coords)[:-1]
        builder.roadblocks[rbc_id] = Roadblock(rbc_id, ROADBLOCK_CONNECTOR, sorted(members), ring,
                                               intersection_id=intersection_id)
        for m in members:
            builder.lanes[m].roadblock_id = rbc_id
        _link_roadblocks(builder, src, rbc_id)
        _link_roadblocks(builder, rbc_id, dst)
