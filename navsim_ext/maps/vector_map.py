"""GPKG-free vector map: dataclasses of nuPlan's semantic layers and their JSON (optionally gzipped) file format.

One file per map location: ``<map_root>/<map_name>.json`` or ``<map_root>/<map_name>.json.gz``; see docs/maps.md.
Layer names follow nuPlan's ``SemanticMapLayer``; ids are strings, unique per layer.
"""
from __future__ import annotations

import gzip
import json
import os
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Tuple

import numpy as np
from shapely.geometry import LineString, Polygon

FORMAT_NAME = "navsim_ext.vector_map"
FORMAT_VERSION = 1

LANE = "LANE"
LANE_CONNECTOR = "LANE_CONNECTOR"
ROADBLOCK = "ROADBLOCK"
ROADBLOCK_CONNECTOR = "ROADBLOCK_CONNECTOR"
INTERSECTION = "INTERSECTION"
CROSSWALK = "CROSSWALK"
WALKWAYS = "WALKWAYS"
CARPARK_AREA = "CARPARK_AREA"
STOP_LINE = "STOP_LINE"
LANE_LAYERS = (LANE, LANE_CONNECTOR)
ROADBLOCK_LAYERS = (ROADBLOCK, ROADBLOCK_CONNECTOR)
AREA_LAYERS = (INTERSECTION, CROSSWALK, WALKWAYS, CARPARK_AREA, STOP_LINE)
ALL_LAYERS = LANE_LAYERS + ROADBLOCK_LAYERS + AREA_LAYERS

# traffic light states, nuPlan TrafficLightStatusType values (RED = 2 is what NAVSIM calls "is_red")
GREEN, YELLOW, RED, UNKNOWN = 0, 1, 2, 3


def _xy(array) -> np.ndarray:
    out = np.asarray(array, dtype=np.float64).reshape(-1, 2)
    return out


@dataclass
class Lane:
    """A lane (layer LANE) or a lane connector through an intersection (layer LANE_CONNECTOR)."""

    id: str
    layer: str
    roadblock_id: str
    centerline: np.ndarray  # (N, 2), in the travel direction (nuPlan baseline path)
    left_boundary: np.ndarray  # (N, 2)
    right_boundary: np.ndarray  # (N, 2)
    speed_limit_mps: Optional[float]
    successor_ids: List[str] = field(default_factory=list)
    predecessor_ids: List[str] = field(default_factory=list)
    left_neighbor_id: Optional[str] = None  # same-direction lane on the left (LANE only)
    right_neighbor_id: Optional[str] = None
    turn_type: Optional[str] = None  # connectors: "left" | "straight" | "right" | "uturn"
    stop_line_id: Optional[str] = None  # connectors: stop line at their entry

    @property
    def polygon(self) -> Polygon:
        ring = np.concatenate([self.left_boundary, self.right_boundary[::-1]])
        return Polygon(ring).buffer(0)

    @property
    def baseline_path(self) -> LineString:
        return LineString(self.centerline)

    @property
    def length(self) -> float:
        return float(np.sum(np.linalg.norm(np.diff(self.centerline, axis=0), axis=1)))


@dataclass
class Roadblock:
    """A group of parallel same-direction lanes (ROADBLOCK) or of connectors between two roadblocks (ROADBLOCK_CONNECTOR)."""

    id: str
    layer: str
    lane_ids: List[str]  # left-most first for ROADBLOCK
    polygon: np.ndarray  # (K, 2) exterior ring
    successor_ids: List[str] = field(default_factory=list)
    predecessor_ids: List[str] = field(default_factory=list)
    intersection_id: Optional[str] = None

    @property
    def shape(self) -> Polygon:
        return Polygon(self.polygon).buffer(0)


@dataclass
class Area:
    """A polygon layer object: INTERSECTION, CROSSWALK, WALKWAYS, CARPARK_AREA or STOP_LINE."""

    id: str
    layer: str
    polygon: np.ndarray  # (K, 2)
    lane_ids: List[str] = field(default_factory=list)  # STOP_LINE: governed connectors; INTERSECTION: its connectors

    @property
    def shape(self) -> Polygon:
        return Polygon(self.polygon).buffer(0)


@dataclass
class TrafficLight:
    """A signal head controlling ``lane_connector_ids``; fixed-time cycle green -> yellow -> red.

    Phase at time t (s): ``u = (t - offset_s) mod cycle_s``; green for ``u < green_s``, yellow for
    ``green_s <= u < green_s + yellow_s``, red otherwise.
    """

    id: str
    lane_connector_ids: List[str]
    cycle_s: float
    green_s: float
    yellow_s: float
    offset_s: float
    position: Tuple[float, float] = (0.0, 0.0)  # where the head stands (for rendering)
    heading: float = 0.0  # direction the controlled traffic drives

    def status(self, time_s: float) -> int:
        u = (time_s - self.offset_s) % self.cycle_s
        if u < self.green_s:
            return GREEN
        if u < self.green_s + self.yellow_s:
            return YELLOW
        return RED


@dataclass
class VectorMap:
    """All objects of one map location, keyed by id."""

    map_name: str
    lanes: Dict[str, Lane]
    roadblocks: Dict[str, Roadblock]
    areas: Dict[str, Area]
    traffic_lights: Dict[str, TrafficLight]
    metadata: Dict[str, object] = field(default_factory=dict)

    def to_json_dict(self) -> dict:
        def pts(a):
            return np.round(np.asarray(a, dtype=np.float64), 4).tolist()

        lanes = []
        for lane in self.lanes.values():
            lanes.append({
                "id": lane.id, "layer": lane.layer, "roadblock_id": lane.roadblock_id,
                "centerline": pts(lane.centerline), "left_boundary": pts(lane.left_boundary),
                "right_boundary": pts(lane.right_boundary), "speed_limit_mps": lane.speed_limit_mps,
                "successor_ids": list(lane.successor_ids), "predecessor_ids": list(lane.predecessor_ids),
                "left_neighbor_id": lane.left_neighbor_id, "right_neighbor_id": lane.right_neighbor_id,
                "turn_type": lane.turn_type, "stop_line_id": lane.stop_line_id,
            })
        roadblocks = [{
            "id": rb.id, "layer": rb.layer, "lane_ids": list(rb.lane_ids), "polygon": pts(rb.polygon),
            "successor_ids": list(rb.successor_ids), "predecessor_ids": list(rb.predecessor_ids),
            "intersection_id": rb.intersection_id,
        } for rb in self.roadblocks.values()]
        areas = [{"id": a.id, "layer": a.layer, "polygon": pts(a.polygon), "lane_ids": list(a.lane_ids)}
                 for a in self.areas.values()]
        lights = [{
            "id": tl.id, "lane_connector_ids": list(tl.lane_connector_ids), "cycle_s": tl.cycle_s,
            "green_s": tl.green_s, "yellow_s": tl.yellow_s, "offset_s": tl.offset_s,
            "position": [round(float(tl.position[0]), 4), round(float(tl.position[1]), 4)],
            "heading": round(float(tl.heading), 6),
        } for tl in self.traffic_lights.values()]
        return {"format": FORMAT_NAME, "version": FORMAT_VERSION, "map_name": self.map_name,
                "metadata": self.metadata, "lanes": lanes, "roadblocks": roadblocks, "areas": areas,
                "traffic_lights": lights}

    @classmethod
    def from_json_dict(cls, data: dict, source: str = "<dict>") -> "VectorMap":
        if data.get("format") != FORMAT_NAME:
            raise ValueError(f"{source}: not a {FORMAT_NAME} file (format={data.get('format')!r})")
        if int(data.get("version", -1)) > FORMAT_VERSION:
            raise ValueError(f"{source}: map format version {data.get('version')} is newer than {FORMAT_VERSION}")
        try:
            lanes = {}
            for d in data["lanes"]:
                lanes[d["id"]] = Lane(
                    id=d["id"], layer=d["layer"], roadblock_id=d["roadblock_id"], centerline=_xy(d["centerline"]),
                    left_boundary=_xy(d["left_boundary"]), right_boundary=_xy(d["right_boundary"]),
                    speed_limit_mps=d.get("speed_limit_mps"), successor_ids=list(d.get("successor_ids", [])),
                    predecessor_ids=list(d.get("predecessor_ids", [])), left_neighbor_id=d.get("left_neighbor_id"),
                    right_neighbor_id=d.get("right_neighbor_id"), turn_type=d.get("turn_type"),
                    stop_line_id=d.get("stop_line_id"))
            roadblocks = {d["id"]: Roadblock(
                id=d["id"], layer=d["layer"], lane_ids=list(d["lane_ids"]), polygon=_xy(d["polygon"]),
                successor_ids=list(d.get("successor_ids", [])), predecessor_ids=list(d.get("predecessor_ids", [])),
                intersection_id=d.get("intersection_id")) for d in data["roadblocks"]}
            areas = {d["id"]: Area(id=d["id"], layer=d["layer"], polygon=_xy(d["polygon"]),
                                   lane_ids=list(d.get("lane_ids", []))) for d in data["areas"]}
            lights = {d["id"]: TrafficLight(
                id=d["id"], lane_connector_ids=list(d["lane_connector_ids"]), cycle_s=float(d["cycle_s"]),
                green_s=float(d["green_s"]), yellow_s=float(d["yellow_s"]), offset_s=float(d["offset_s"]),
                position=tuple(d.get("position", (0.0, 0.0))), heading=float(d.get("heading", 0.0)))
                for d in data.get("traffic_lights", [])}
        except KeyError as err:
            raise ValueError(f"{source}: map object is missing the key {err}") from None
        vmap = cls(map_name=data["map_name"], lanes=lanes, roadblocks=roadblocks, areas=areas,
                   traffic_lights=lights, metadata=dict(data.get("metadata", {})))
        vmap.validate(source)
        return vmap

    def validate(self, source: str = "<map>") -> None:
        """Raise ValueError on dangling references or wrong layers (never silently load a broken graph)."""
        for lane in self.lanes.values():
            if lane.layer not in LANE_LAYERS:
                raise ValueError(f"{source}: lane {lane.id} has layer {lane.layer!r}")
            if lane.roadblock_id not in self.roadblocks:
                raise ValueError(f"{source}: lane {lane.id} references unknown roadblock {lane.roadblock_id}")
            for ref in lane.successor_ids + lane.predecessor_ids + [lane.left_neighbor_id, lane.right_neighbor_id]:
                if ref is not None and ref not in self.lanes:
                    raise ValueError(f"{source}: lane {lane.id} references unknown lane {ref}")
            if len(lane.centerline) < 2:
                raise ValueError(f"{source}: lane {lane.id} has fewer than 2 centerline points")
        for rb in self.roadblocks.values():
            for ref in rb.lane_ids:
                if ref not in self.lanes:
                    raise ValueError(f"{source}: roadblock {rb.id} lists unknown lane {ref}")
            for ref in rb.successor_ids + rb.predecessor_ids:
                if ref not in self.roadblocks:
                    raise ValueError(f"{source}: roadblock {rb.id} references unknown roadblock {ref}")
        for tl in self.traffic_lights.values():
            for ref in tl.lane_connector_ids:
                if ref not in self.lanes or self.lanes[ref].layer != LANE_CONNECTOR:
                    raise ValueError(f"{source}: traffic light {tl.id} controls {ref}, which is no lane connector")


def map_file_path(map_root: str, map_name: str) -> Optional[str]:
    """Existing ``<map_root>/<map_name>.json`` (preferred) or ``.json.gz``; None if neither exists."""
    for ext in (".json", ".json.gz"):
        path = os.path.join(map_root, map_name + ext)
        if os.path.isfile(path):
            return path
    return None


def save_vector_map(vmap: VectorMap, map_root: str, compress: bool = False) -> str:
    """Write ``vmap`` to ``<map_root>/<map_name>.json[.gz]`` with sorted keys (byte-deterministic); returns the path."""
    os.makedirs(map_root, exist_ok=True)
    text = json.dumps(vmap.to_json_dict(), sort_keys=True, separators=(",", ":"))
    if compress:
        path = os.path.join(map_root, vmap.map_name + ".json.gz")
        with open(path, "wb") as f:
            # mtime=0 keeps the gzip header free of the wall clock
            with gzip.GzipFile(fileobj=f, mode="wb", mtime=0) as gz:
                gz.write(text.encode("utf-8"))
    else:
        path = os.path.join(map_root, vmap.map_name + ".json")
        with open(path, "w", encoding="utf-8") as f:
            f.write(text)
    return path


def read_vector_map(map_root: str, map_name: str) -> VectorMap:
    """Read the map file; FileNotFoundError naming the looked-up paths when it is missing."""
    path = map_file_path(map_root, map_name)
    if path is None:
        raise FileNotFoundError(
            f"vector map {map_name!r} not found: neither {os.path.join(map_root, map_name + '.json')} "
            f"nor {os.path.join(map_root, map_name + '.json.gz')} exists (set NUPLAN_MAPS_ROOT to the maps folder "
            f"written by `python -m navsim_ext.cli.synthetic`)")
    opener = gzip.open if path.endswith(".gz") else open
    with opener(path, "rt", encoding="utf-8") as f:
        try:
            data = json.load(f)
        except json.JSONDecodeError as err:
            raise ValueError(f"{path}: invalid JSON ({err})") from None
    return VectorMap.from_json_dict(data, source=path)
