"""GPKG-free vector maps (nuPlan semantic layers in JSON) and their query API; see docs/maps.md.

``load_vector_map(map_root, map_name)`` is what the scene loader calls to resolve ``Scene.map_api``.
"""
from __future__ import annotations

import os
from typing import Dict, Tuple

from navsim_ext.maps.queries import VectorMapAPI
from navsim_ext.maps.route import driving_command, route_centerline, route_lanes, route_search
from navsim_ext.maps.vector_map import (
    ALL_LAYERS, CARPARK_AREA, CROSSWALK, GREEN, INTERSECTION, LANE, LANE_CONNECTOR, RED, ROADBLOCK,
    ROADBLOCK_CONNECTOR, STOP_LINE, WALKWAYS, YELLOW, Area, Lane, Roadblock, TrafficLight, VectorMap,
    map_file_path, read_vector_map, save_vector_map,
)

_CACHE: Dict[Tuple[str, str, float], VectorMapAPI] = {}


def load_vector_map(map_root: str, map_name: str) -> VectorMapAPI:
    """Query API of ``<map_root>/<map_name>.json[.gz]`` (cached per file and mtime).

    Raises FileNotFoundError naming the looked-up paths when the map file does not exist.
    """
    if map_root is None:
        raise FileNotFoundError(f"vector map {map_name!r}: no map root given (set NUPLAN_MAPS_ROOT)")
    path = map_file_path(map_root, map_name)
    key = (os.path.abspath(map_root), map_name, os.path.getmtime(path) if path else -1.0)
    if key not in _CACHE:
        _CACHE[key] = VectorMapAPI(read_vector_map(map_root, map_name))
    return _CACHE[key]


__all__ = [
    "load_vector_map", "VectorMapAPI", "VectorMap", "Lane", "Roadblock", "Area", "TrafficLight",
    "read_vector_map", "save_vector_map", "map_file_path", "route_search", "route_lanes", "route_centerline",
    "driving_command", "ALL_LAYERS", "LANE", "LANE_CONNECTOR", "ROADBLOCK", "ROADBLOCK_CONNECTOR",
    "INTERSECTION", "CROSSWALK", "WALKWAYS", "CARPARK_AREA", "STOP_LINE", "GREEN", "YELLOW", "RED",
]
