"""Spatial queries over a ``VectorMap`` (the object a Scene exposes as ``map_api``).

Mirrors the parts of nuPlan's ``AbstractMap`` that NAVSIM's metric caching and BEV targets use:
``get_proximal_map_objects``, ``get_all_map_objects``, ``is_in_layer``, ``get_map_object``; one shapely
STRtree per layer answers them.
"""
from __future__ import annotations

from typing import Dict, Iterable, List, Optional, Sequence, Tuple

import numpy as np
from shapely import STRtree
from shapely.geometry import Point, Polygon, box

from navsim_ext.maps.geometry import arc_length, headings, project, wrap_angle
from navsim_ext.maps.vector_map import (
    ALL_LAYERS, LANE, LANE_LAYERS, RED, ROADBLOCK, ROADBLOCK_LAYERS, Lane, Roadblock, TrafficLight, VectorMap,
)


class VectorMapAPI:
    """Query layer over one map location. Objects returned are the ``Lane``/``Roadblock``/``Area`` dataclasses."""

    def __init__(self, vector_map: VectorMap):
        self.vector_map = vector_map
        self.map_name = vector_map.map_name
        self._objects: Dict[str, list] = {layer: [] for layer in ALL_LAYERS}
        for lane in vector_map.lanes.values():
            self._objects[lane.layer].append(lane)
        for rb in vector_map.roadblocks.values():
            self._objects[rb.layer].append(rb)
        for area in vector_map.areas.values():
            self._objects[area.layer].append(area)
        for layer in ALL_LAYERS:
            self._objects[layer].sort(key=lambda o: o.id)
        self._polygons: Dict[str, List[Polygon]] = {
            layer: [self._shape(o) for o in objs] for layer, objs in self._objects.items()}
        self._trees: Dict[str, Optional[STRtree]] = {
            layer: (STRtree(polys) if polys else None) for layer, polys in self._polygons.items()}
        self._by_id: Dict[Tuple[str, str], object] = {(o.layer, o.id): o for objs in self._objects.values() for o in objs}
        self._lights_by_connector: Dict[str, TrafficLight] = {}
        for tl in vector_map.traffic_lights.values():
            for lc in tl.lane_connector_ids:
                self._lights_by_connector[lc] = tl

    @staticmethod
    def _shape(obj) -> Polygon:
        return obj.polygon if isinstance(obj, Lane) else obj.shape

    # ---------------------------------------------------------------- lookup
    def get_map_object(self, object_id: str, layer: str):
        """The object with ``object_id`` in ``layer``; KeyError naming both when absent."""
        try:
            return self._by_id[(layer, object_id)]
        except KeyError:
            raise KeyError(f"map {self.map_name}: no {layer} with id {object_id!r}") from None

    def get_lane(self, lane_id: str) -> Lane:
        """A LANE or LANE_CONNECTOR by id."""
        try:
            return self.vector_map.lanes[lane_id]
        except KeyError:
            raise KeyError(f"map {self.map_name}: no lane or lane connector {lane_id!r}") from None

    def get_roadblock(self, roadblock_id: str) -> Roadblock:
        """A ROADBLOCK or ROADBLOCK_CONNECTOR by id."""
        try:
            return self.vector_map.roadblocks[roadblock_id]
        except KeyError:
            raise KeyError(f"map {self.map_name}: no roadblock {roadblock_id!r}") from None

    def polygon(self, obj) -> Polygon:
        """Shapely polygon of any map object."""
        return self._shape(obj)

    def objects(self, layer: str) -> list:
        """All objects of a layer, sorted by id."""
        self._check_layer(layer)
        return list(self._objects[layer])

    # ---------------------------------------------------------------- spatial
    def get_proximal_map_objects(self, point: Sequence[float], radius: float, layers: Iterable[str]) -> Dict[str, list]:
        """Objects of each layer whose polygon intersects the square of half-size ``radius`` around ``point``
        (nuPlan's ``get_proximal_map_objects`` semantics)."""
        x, y = float(point[0]), float(point[1])
        query = box(x - radius, y - radius, x + radius, y + radius)
        out = {}
        for layer in layers:
            self._check_layer(layer)
            tree = self._trees[layer]
            if tree is None:
                out[layer] = []
                continue
            idx = sorted(int(i) for i in tree.query(query, predicate="intersects"))
            out[layer] = [self._objects[layer][i] for i in idx]
        return out

    def get_all_map_objects(self, point: Sequence[float], layer: str) -> list:
        """Objects of ``layer`` whose polygon contains (or touches) ``point``."""
        self._check_layer(layer)
        tree = self._trees[layer]
        if tree is None:
            return []
        idx = sorted(int(i) for i in tree.query(Point(float(point[0]), float(point[1])), predicate="intersects"))
        return [self._objects[layer][i] for i in idx]

    def is_in_layer(self, point: Sequence[float], layer: str) -> bool:
        """True when ``point`` lies on an object of ``layer``."""
        return len(self.get_all_map_objects(point, layer)) > 0

    def lanes_containing(self, point: Sequence[float], include_connectors: bool = True) -> List[Lane]:
        """Lanes (and optionally lane connectors) containing ``point``."""
        layers = LANE_LAYERS if include_connectors else (LANE,)
        return [o for layer in layers for o in self.get_all_map_objects(point, layer)]

    def roadblocks_containing(self, point: Sequence[float], include_connectors: bool = True) -> List[Roadblock]:
        """Roadblocks (and optionally roadblock connectors) containing ``point``."""
        layers = ROADBLOCK_LAYERS if include_connectors else (ROADBLOCK,)
        return [o for layer in layers for o in self.get_all_map_objects(point, layer)]

    def nearest_lane(self, pose: Sequence[float], radius: float = 10.0, heading_weight: float = 5.0,
                     include_connectors: bool = True) -> Tuple[Optional[Lane], float]:
        """Lane best matching a pose (x, y[, heading]): min of lateral distance + heading_weight * |heading error|.

        Returns (lane, cost); (None, inf) when nothing lies within ``radius``.
        """
        layers = LANE_LAYERS if include_connectors else (LANE,)
        found = self.get_proximal_map_objects(pose, radius, layers)
        best, best_cost = None, float("inf")
        xy = np.asarray(pose[:2], dtype=np.float64)[None]
        for layer in layers:
            for lane in found[layer]:
                s, lat = project(lane.centerline, xy)
                cost = abs(float(lat[0]))
                if len(pose) > 2:
                    h = np.interp(s[0], arc_length(lane.centerline), np.unwrap(headings(lane.centerline)))
                    cost += heading_weight * abs(float(wrap_angle(pose[2] - h)))
                if cost < best_cost - 1e-9:
                    best, best_cost = lane, cost
        return best, best_cost

    # ---------------------------------------------------------------- lights and speeds
    def traffic_light_of(self, lane_connector_id: str) -> Optional[TrafficLight]:
        """The light controlling a lane connector, None if it is unsignalised."""
        return self._lights_by_connector.get(lane_connector_id)

    def traffic_light_status(self, time_us: int) -> List[Tuple[str, bool]]:
        """``[(lane_connector_id, is_red)]`` for every signalised connector at ``time_us`` (OpenScene log format)."""
        t = time_us * 1e-6
        out = []
        for lc_id in sorted(self._lights_by_connector):
            out.append((lc_id, self._lights_by_connector[lc_id].status(t) == RED))
        return out

    def speed_limit(self, lane_id: str) -> Optional[float]:
        """Speed limit of a lane or connector in m/s (None when unknown)."""
        return self.get_lane(lane_id).speed_limit_mps

    # ---------------------------------------------------------------- graph
    def successors(self, lane_id: str) -> List[Lane]:
        return [self.get_lane(i) for i in self.get_lane(lane_id).successor_ids]

    def predecessors(self, lane_id: str) -> List[Lane]:
        return [self.get_lane(i) for i in self.get_lane(lane_id).predecessor_ids]

    def left_neighbor(self, lane_id: str) -> Optional[Lane]:
        ref = self.get_lane(lane_id).left_neighbor_id
        return None if ref is None else self.get_lane(ref)

    def right_neighbor(self, lane_id: str) -> Optional[Lane]:
        ref = self.get_lane(lane_id).right_neighbor_id
        return None if ref is None else self.get_lane(ref)

    def _check_layer(self, layer: str) -> None:
        if layer not in self._objects:
            raise ValueError(f"unknown map layer {layer!r}; known: {', '.join(ALL_LAYERS)}")

