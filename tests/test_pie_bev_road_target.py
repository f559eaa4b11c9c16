"""``PIEConfig.bev_road_target``: Transfuser's road class against the PDM scorer's drivable area.

The synthetic intersections' sidewalks reach into the intersection polygon (the hull of the turning connectors).
Transfuser's order paints those pixels walkway; DAC accepts them. ``drivable_area`` must paint DAC's layers as road
(up to the pixel grid), ``drivable_area_exact`` exactly the pixels whose centre lies in them, and the target
builder's cache name must tell the targets apart.
"""
from __future__ import annotations

import numpy as np
import pytest
import shapely
from shapely.geometry import Point

from navsim_ext.maps.queries import VectorMapAPI
from navsim_ext.synthetic import MAP_NAMES, build_town
from pie_agent import PIEConfig
from pie_agent.bev_semantic import CENTERLINE, ROAD, WALKWAY, rasterize_map
from pie_agent.targets import PIETargetBuilder

FRAME, RADIUS = (128, 256), 64.0  # 0.5 m pixels
DAC_LAYERS = ("ROADBLOCK", "INTERSECTION", "CARPARK_AREA")


def _site(vector_map, kind: str) -> dict:
    return next(site for site in vector_map.metadata["sites"] if site["kind"] == kind)


def _pixel_centres_global(pose) -> np.ndarray:
    """(H, W, 2) global xy of every pixel centre of the BEV frame around ``pose`` (pie_agent.bev_semantic frame)."""
    rows, cols = np.meshgrid(np.arange(FRAME[0]), np.arange(FRAME[1]), indexing="ij")
    x = (rows + 0.5) * RADIUS / FRAME[0]
    y = (cols + 0.5 - FRAME[1] / 2.0) * (2.0 * RADIUS / FRAME[1])
    c, s = np.cos(pose[2]), np.sin(pose[2])
    return np.stack([pose[0] + c * x - s * y, pose[1] + s * x + c * y], axis=-1)


@pytest.fixture(scope="module")
def town():
    vector_map = build_town(MAP_NAMES[0])
    return vector_map, VectorMapAPI(vector_map)


def test_walkway_corners_of_an_intersection_are_road_only_in_the_drivable_target(town):
    vector_map, api = town
    site = _site(vector_map, "intersection4")
    junction = vector_map.areas[site["intersection_id"]].shape
    walkways = shapely.union_all([a.shape for a in vector_map.areas.values() if a.layer == "WALKWAYS"])
    overlap = junction.intersection(walkways).buffer(-0.75)  # well inside both: no pixel-edge effects
    assert overlap.area > 1.0, "the synthetic junction no longer overlaps its sidewalks: rewrite this test"
    point = np.asarray(overlap.representative_point().coords[0])
    pose = (point[0] - 20.0, point[1], 0.0)  # the point 20 m ahead on the centre column
    pixel = (int(20.0 * FRAME[0] / RADIUS), FRAME[1] // 2)
    transfuser = rasterize_map(api, pose, FRAME, RADIUS, "transfuser")
    assert transfuser[pixel] == WALKWAY
    for target in ("drivable_area", "drivable_area_exact"):
        assert rasterize_map(api, pose, FRAME, RADIUS, target)[pixel] in (ROAD, CENTERLINE), target


@pytest.mark.parametrize("kind", ["intersection4", "intersection3", "carpark", "curve"])
def test_drivable_target_road_is_the_scorer_drivable_area(town, kind):
    vector_map, api = town
    site = _site(vector_map, kind)
    origin = np.asarray(site["origin"], dtype=float)
    pose = (origin[0] - 25.0, origin[1] - 3.0, 0.3)
    found = api.get_proximal_map_objects(pose[:2], 2 * RADIUS, DAC_LAYERS)
    dac = shapely.union_all([api.polygon(obj) for layer in DAC_LAYERS for obj in found[layer]])
    canvas = rasterize_map(api, pose, FRAME, RADIUS, "drivable_area")
    road = np.isin(canvas, (ROAD, CENTERLINE))
    centres = _pixel_centres_global(pose)
    deep_inside = shapely.contains_xy(dac.buffer(-0.75), centres[..., 0], centres[..., 1])
    far_outside = ~shapely.contains_xy(dac.buffer(0.75), centres[..., 0], centres[..., 1])
    assert deep_inside.sum() > 1000
    assert road[deep_inside].all(), f"{kind}: {int((~road[deep_inside]).sum())} drivable pixels not painted road"
    assert not road[far_outside & (canvas != CENTERLINE)].any(), f"{kind}: road painted off the drivable area"
    # Transfuser's target is the one that disagrees at junctions (their sidewalks paint over the corners)
    transfuser = np.isin(rasterize_map(api, pose, FRAME, RADIUS, "transfuser"), (ROAD, CENTERLINE))
    if kind.startswith("intersection"):
        assert not transfuser[deep_inside].all()


@pytest.mark.parametrize("kind", ["intersection4", "straight", "carpark"])
def test_exact_target_paints_road_iff_the_pixel_centre_is_in_the_drivable_area(town, kind):
    vector_map, api = town
    origin = np.asarray(_site(vector_map, kind)["origin"], dtype=float)
    pose = (origin[0] - 25.0, origin[1] + 1.0, -0.4)
    found = api.get_proximal_map_objects(pose[:2], 2 * RADIUS, DAC_LAYERS)
    dac = shapely.union_all([api.polygon(obj) for layer in DAC_LAYERS for obj in found[layer]])
    centres = _pixel_centres_global(pose)
    inside = shapely.contains_xy(dac, centres[..., 0], centres[..., 1])
    exact = rasterize_map(api, pose, FRAME, RADIUS, "drivable_area_exact")
    assert inside.any() and not inside.all()
    assert inside[exact == ROAD].all()  # no road pixel whose centre is off the drivable area
    assert np.isin(exact[inside], (ROAD, CENTERLINE)).all()  # every pixel whose centre is on it is road
    # the boundary-inclusive fill paints road past the edge: the reason for the exact target
    filled = rasterize_map(api, pose, FRAME, RADIUS, "drivable_area")
    assert (filled == ROAD).sum() > (exact == ROAD).sum()


def test_bad_road_target_is_refused_by_name():
    with pytest.raises(ValueError, match="bev_road_target"):
        PIEConfig.small(bev_road_target="lanes")
    with pytest.raises(ValueError, match="'lanes'"):
        rasterize_map(None, (0.0, 0.0, 0.0), FRAME, RADIUS, "lanes")


def test_target_cache_name_tells_the_road_targets_apart():
    default = PIETargetBuilder(config=PIEConfig.small()).get_unique_name()
    drivable = PIETargetBuilder(config=PIEConfig.small(bev_road_target="drivable_area")).get_unique_name()
    exact = PIETargetBuilder(config=PIEConfig.small(bev_road_target="drivable_area_exact")).get_unique_name()
    assert len({default, drivable, exact}) == 3 and drivable.startswith(default) and exact.endswith("_exact")


def test_map_objects_in_the_frames_corners_are_painted():
    """A walkway only the turned frame's far corner reaches (outside the square of half-size radius) is painted."""
    from navsim_ext.maps.vector_map import WALKWAYS, Area, VectorMap

    heading = np.pi / 4  # the frame's corner (R, R) then lies straight north of the ego, at R * sqrt(2)
    ego_xy = np.array([[RADIUS - 6, RADIUS - 6], [RADIUS - 1, RADIUS - 6], [RADIUS - 1, RADIUS - 1],
                       [RADIUS - 6, RADIUS - 1]])  # 1-6 m inside the corner, in the ego frame
    c, s = np.cos(heading), np.sin(heading)
    patch = np.stack([c * ego_xy[:, 0] - s * ego_xy[:, 1], s * ego_xy[:, 0] + c * ego_xy[:, 1]], axis=-1)
    assert (patch[:, 1] > RADIUS).all()  # wholly outside the axis-aligned square of half-size RADIUS
    vector_map = VectorMap("corner-test", lanes={}, roadblocks={}, traffic_lights={},
                           areas={"w1": Area("w1", WALKWAYS, patch)})
    raster = rasterize_map(VectorMapAPI(vector_map), (0.0, 0.0, heading), FRAME, RADIUS, "transfuser")
    centres = _pixel_centres_global((0.0, 0.0, heading))
    inside = shapely.contains_xy(shapely.Polygon(patch).buffer(-0.5), centres[..., 0], centres[..., 1])
    assert inside.sum() > 10 and (raster[inside] == WALKWAY).all()
