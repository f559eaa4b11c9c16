"""BEV semantic map target of navsim's ``TransfuserTargetBuilder`` (pie-reference-facts.md §2.1, §2.3).

Frame ``(H, W)`` (128 x 256 in the paper): row = x / pixel (0 .. bev_radius ahead), column = y / pixel + W / 2
(-bev_radius .. +bev_radius, left = larger column), pixel = bev_radius / H = 2 bev_radius / W (0.25 m).
Classes, later ones painted over earlier ones: 0 background, 1 road (LANE + INTERSECTION polygons),
2 walkways, 3 centre lines (LANE + LANE_CONNECTOR baseline paths, 0.5 m wide), 4 static objects, 5 vehicles,
6 pedestrians (boxes of the current frame's annotations). The map is ours (``navsim_ext.maps``) or nuPlan's.

``road_target="drivable_area"`` (:data:`ROAD_TARGETS`, not Transfuser's) paints the walkways first and then, as
road, the layers the PDM scorer's DAC accepts (ROADBLOCK, INTERSECTION, CARPARK_AREA): where a walkway polygon
overlaps an intersection (a corner the right-turn connectors cut) or a lane edge, the pixel stays road, so the
road class is the scorer's drivable area up to the pixel grid (cv2 fills every pixel a boundary touches: painted
last, the road reaches up to one pixel past the kerb; docs/pie_agent.md, Targets). ``drivable_area_exact`` paints
the same classes by pixel centre (:data:`PIXEL_CENTRE_TARGETS`): a pixel is road iff its centre lies in DAC's layers.
"""
from __future__ import annotations

from typing import Iterable, List, Sequence, Tuple

import cv2
import numpy as np
import shapely

from navsim_ext.maps.queries import VectorMapAPI

ROAD, WALKWAY, CENTERLINE, STATIC_OBJECT, VEHICLE, PEDESTRIAN = 1, 2, 3, 4, 5, 6
BEV_CLASS_NAMES = ("background", "road", "walkway", "centerline", "static_object", "vehicle", "pedestrian")
MAP_POLYGON_CLASSES = ((ROAD, ("LANE", "INTERSECTION")), (WALKWAY, ("WALKWAYS",)))
# polygon classes in paint order per road target; "drivable_area": DAC's layers (navsim-interface.md, NON_DRIVABLE_AREA)
DRIVABLE_POLYGON_CLASSES = ((WALKWAY, ("WALKWAYS",)), (ROAD, ("ROADBLOCK", "INTERSECTION", "CARPARK_AREA")))
ROAD_TARGETS = {"transfuser": MAP_POLYGON_CLASSES, "drivable_area": DRIVABLE_POLYGON_CLASSES,
                "drivable_area_exact": DRIVABLE_POLYGON_CLASSES}
# targets whose polygons cover a pixel iff its centre lies inside (cv2.fillPoly takes every pixel a boundary touches,
# up to one pixel past the edge: half a metre of kerb at bev_radius 64)
PIXEL_CENTRE_TARGETS = ("drivable_area_exact",)
MAP_LINE_CLASSES = ((CENTERLINE, ("LANE", "LANE_CONNECTOR")),)
BOX_CLASSES = (
    (STATIC_OBJECT, ("czone_sign", "barrier", "traffic_cone", "generic_object")),
    (VEHICLE, ("vehicle",)),
    (PEDESTRIAN, ("pedestrian",)),
)
CENTERLINE_WIDTH_M = 0.5  # Transfuser: 2 px at 0.25 m
FRAME_QUERY_FACTOR = float(np.sqrt(2.0))  # map query half-size / radius: the square that holds the turned frame


def global_to_ego(xy: np.ndarray, ego_pose: Sequence[float]) -> np.ndarray:
    """(N, 2) global points -> the frame of ``ego_pose`` = (x, y, heading)."""
    c, s = np.cos(ego_pose[2]), np.sin(ego_pose[2])
    d = np.asarray(xy, dtype=np.float64) - np.asarray(ego_pose[:2], dtype=np.float64)
    return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=1)


def ego_to_pixel(xy: np.ndarray, frame: Tuple[int, int], radius: float) -> np.ndarray:
    """(N, 2) ego metres -> (N, 2) int32 cv2 points (column, row) of the BEV frame ``(H, W)``."""
    height, width = frame
    row = xy[:, 0] * (height / radius)
    column = xy[:, 1] * (width / (2.0 * radius)) + width / 2.0
    return np.floor(np.stack([column, row], axis=1)).astype(np.int32)


def box_corners(boxes: np.ndarray) -> np.ndarray:
    """(N, >=7) [x, y, z, length, width, height, heading] -> (N, 4, 2) corner xy."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    c, s = np.cos(boxes[:, 6]), np.sin(boxes[:, 6])
    unit = np.array([[0.5, 0.5], [-0.5, 0.5], [-0.5, -0.5], [0.5, -0.5]])
    lx = unit[None, :, 0] * boxes[:, 3:4]
    ly = unit[None, :, 1] * boxes[:, 4:5]
    return np.stack([boxes[:, :1] + c[:, None] * lx - s[:, None] * ly,
                     boxes[:, 1:2] + s[:, None] * lx + c[:, None] * ly], axis=-1)


def _rings(geometry) -> List[np.ndarray]:
    """Exterior rings of a shapely Polygon / MultiPolygon as (K, 2) arrays."""
    parts = getattr(geometry, "geoms", [geometry])
    return [np.asarray(part.exterior.coords)[:, :2] for part in parts if not part.is_empty]


class MapGeometryAdapter:
    """Uniform access to polygons and baseline paths for our ``VectorMapAPI`` and nuPlan's ``AbstractMap``."""

    def __init__(self, map_api):
        self.map_api = map_api
        self.is_vector_map = isinstance(map_api, VectorMapAPI)

    def _layer(self, name: str):
        if self.is_vector_map:
            return name
        from nuplan.common.maps.maps_datatypes import SemanticMapLayer

        return SemanticMapLayer[name]

    def proximal(self, xy: Sequence[float], radius: float, layers: Iterable[str]) -> dict:
        layers = list(layers)
        if self.is_vector_map:
            return self.map_api.get_proximal_map_objects(xy, radius, layers)
        from nuplan.common.actor_state.state_representation import Point2D

        found = self.map_api.get_proximal_map_objects(Point2D(float(xy[0]), float(xy[1])), radius,
                                                      [self._layer(n) for n in layers])
        return {name: found[self._layer(name)] for name in layers}

    def polygon_rings(self, obj) -> List[np.ndarray]:
        geometry = self.map_api.polygon(obj) if self.is_vector_map else obj.polygon
        return _rings(geometry)

    def baseline(self, obj) -> np.ndarray:
        path = obj.baseline_path
        line = getattr(path, "linestring", path)  # nuPlan: PolylineMapObject.linestring; ours: a LineString
        return np.asarray(line.coords)[:, :2]


def pixel_centres(frame: Tuple[int, int], radius: float) -> np.ndarray:
    """(H, W, 2) ego-frame metres of every pixel centre of the BEV frame (the inverse of :func:`ego_to_pixel`)."""
    height, width = frame
    rows, columns = np.meshgrid(np.arange(height) + 0.5, np.arange(width) + 0.5, indexing="ij")
    return np.stack([rows * radius / height, (columns - width / 2.0) * (2.0 * radius / width)], axis=-1)


def centres_inside(rings: Sequence[np.ndarray], centres: np.ndarray) -> np.ndarray:
    """(K, 2) ego-frame rings and (H, W, 2) pixel centres -> (H, W) bool: the centre lies inside a ring's polygon."""
    polygons = [shapely.Polygon(ring).buffer(0) for ring in rings if len(ring) >= 3]
    if not polygons:
        return np.zeros(centres.shape[:2], dtype=bool)
    return shapely.contains_xy(shapely.union_all(polygons), centres[..., 0], centres[..., 1])


def polygon_classes(road_target: str) -> Tuple:
    """The ``(label, layers)`` polygon classes of a :data:`ROAD_TARGETS` name in paint order; ValueError naming it."""
    if road_target not in ROAD_TARGETS:
        raise ValueError(f"BEV road target {road_target!r}: must be one of {sorted(ROAD_TARGETS)}")
    return ROAD_TARGETS[road_target]


def rasterize_map(map_api, ego_pose: Sequence[float], frame: Tuple[int, int], radius: float,
                  road_target: str = "transfuser") -> np.ndarray:
    """(H, W) int64 class map of the map layers around the global ``ego_pose`` (classes 1..3); ``road_target``
    picks which layers are road and whether walkways paint over it (:data:`ROAD_TARGETS`)."""
    polygons = polygon_classes(road_target)
    canvas = np.zeros(frame, dtype=np.int64)
    adapter = MapGeometryAdapter(map_api)
    thickness = max(1, int(round(CENTERLINE_WIDTH_M * frame[0] / radius)))
    all_layers = {n for _, names in polygons + MAP_LINE_CLASSES for n in names}
    # the frame's far corners lie radius * sqrt(2) from the ego: an axis-aligned query square of half-size radius
    # misses them whenever the ego is turned (found by bench/nuplan_map_crosscheck.py; up to ~4 % of the pixels)
    found = adapter.proximal(ego_pose[:2], radius * FRAME_QUERY_FACTOR, sorted(all_layers))
    centres = pixel_centres(frame, radius) if road_target in PIXEL_CENTRE_TARGETS else None
    for label, layers in polygons:
        rings = [global_to_ego(ring, ego_pose) for layer in layers for obj in found[layer]
                 for ring in adapter.polygon_rings(obj)]
        if centres is not None:
            mask = centres_inside(rings, centres)
        else:
            mask = np.zeros(frame, dtype=np.uint8)
            for ring in rings:
                cv2.fillPoly(mask, [ego_to_pixel(ring, frame, radius)], 1)
        canvas[mask > 0] = label
    for label, layers in MAP_LINE_CLASSES:
        mask = np.zeros(frame, dtype=np.uint8)
        for layer in layers:
            for obj in found[layer]:
                points = ego_to_pixel(global_to_ego(adapter.baseline(obj), ego_pose), frame, radius)
                cv2.polylines(mask, [points], isClosed=False, color=1, thickness=thickness)
        canvas[mask > 0] = label
    return canvas


def rasterize_boxes(canvas: np.ndarray, boxes: np.ndarray, names: Sequence[str], radius: float) -> np.ndarray:
    """Paint ego-frame annotation boxes (N, 7) into ``canvas`` (H, W) by class (4 static, 5 vehicle, 6 pedestrian)."""
    names = np.asarray([str(n) for n in names])
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    for label, classes in BOX_CLASSES:
        selected = np.isin(names, classes) if len(names) else np.zeros(0, dtype=bool)
        if not selected.any():
            continue
        mask = np.zeros(canvas.shape, dtype=np.uint8)
        for corners in box_corners(boxes[selected]):
            cv2.fillPoly(mask, [ego_to_pixel(corners, canvas.shape, radius)], 1)
        canvas[mask > 0] = label
    return canvas


def bev_semantic_map(map_api, ego_pose: Sequence[float], boxes: np.ndarray, names: Sequence[str],
                     frame: Tuple[int, int], radius: float, road_target: str = "transfuser") -> np.ndarray:
    """The full (H, W) int64 target: map classes (if ``map_api`` is not None) then annotation boxes."""
    polygon_classes(road_target)  # a bad name fails with or without a map
    canvas = rasterize_map(map_api, ego_pose, frame, radius, road_target) if map_api is not None \
        else np.zeros(frame, dtype=np.int64)
    return rasterize_boxes(canvas, boxes, names, radius)


__all__ = ["bev_semantic_map", "rasterize_map", "polygon_classes", "ROAD_TARGETS", "pixel_centres",
           "centres_inside", "rasterize_boxes", "ego_to_pixel",
           "global_to_ego", "box_corners", "MapGeometryAdapter", "BEV_CLASS_NAMES"]
