"""Procedural map locations: straight roads, curves, 4-way and T intersections (signalised, with
crosswalks and stop lines) and a road beside a carpark, placed far apart at UTM-like coordinates.

Maps depend only on the location name (not on the generation seed), so logs generated with different
seeds share one map folder.
"""
from __future__ import annotations

import zlib
from dataclasses import dataclass
from typing import Dict, List

import numpy as np
from shapely.ops import unary_union

from navsim_ext.maps.geometry import wrap_angle
from navsim_ext.maps.vector_map import CARPARK_AREA, CROSSWALK, INTERSECTION, STOP_LINE, Area, TrafficLight, VectorMap
from navsim_ext.synthetic.roads import (
    MapBuilder, add_connector, add_sidewalk, add_two_way_road, group_connectors,
)

SITE_KINDS = ("straight", "curve", "intersection4", "intersection3", "carpark")


@dataclass(frozen=True)
class TownStyle:
    """Per-location road design: lane width, lanes per direction (main / side roads), speed limit, median."""

    name: str
    lane_width: float
    main_lanes: int
    side_lanes: int
    speed_limit: float  # m/s
    median: float
    origin: tuple  # UTM-like (x, y) of the first site


TOWNS: Dict[str, TownStyle] = {t.name: t for t in (
    TownStyle("synth-town-01", 3.5, 2, 1, 13.4, 0.0, (664000.0, 3997000.0)),
    TownStyle("synth-town-02", 3.3, 1, 1, 11.2, 0.0, (587000.0, 4475000.0)),
    TownStyle("synth-town-03", 3.7, 2, 2, 15.6, 1.0, (331000.0, 4691000.0)),
    TownStyle("synth-town-04", 3.6, 3, 1, 17.9, 0.6, (365000.0, 143000.0)),
)}
MAP_NAMES = tuple(TOWNS)
# each town's origin lies in the UTM zone of one nuPlan city: the location its nuPlan-format export takes
# (navsim_ext.cli.export_nuplan_maps), so the GeoPackage's declared system matches the coordinates
NUPLAN_LOCATION_OF_TOWN = {"synth-town-01": "us-nv-las-vegas-strip", "synth-town-02": "us-pa-pittsburgh-hazelwood",
                           "synth-town-03": "us-ma-boston", "synth-town-04": "sg-one-north"}
SIGNAL_GREEN_S, SIGNAL_YELLOW_S, SIGNAL_ALL_RED_S = 14.0, 3.0, 3.0
SIGNAL_CYCLE_S = 2.0 * (SIGNAL_GREEN_S + SIGNAL_YELLOW_S + SIGNAL_ALL_RED_S)


def _line(p0, p1, step: float = 1.0) -> np.ndarray:
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    n = max(int(np.linalg.norm(p1 - p0) / step), 1) + 1
    return np.linspace(p0, p1, n)


def _strip(center_a, center_b, half_left: float, half_right: float) -> np.ndarray:
    """Rectangle along segment a->b extending ``half_left`` to its left and ``half_right`` to its right."""
    a, b = np.asarray(center_a, float), np.asarray(center_b, float)
    d = (b - a) / np.linalg.norm(b - a)
    n = np.array([-d[1], d[0]])
    return np.array([a + n * half_left, b + n * half_left, b - n * half_right, a - n * half_right])


def build_straight(b: MapBuilder, style: TownStyle, rng) -> dict:
    ref = _line((0.0, 0.0), (420.0, 0.0))
    fwd, bwd = add_two_way_road(b, ref, style.main_lanes, style.main_lanes, style.lane_width,
                                style.speed_limit, rng, median=style.median)
    return {"kind": "straight", "entry_lane_ids": fwd.lane_ids[0] + bwd.lane_ids[0]}


def build_curve(b: MapBuilder, style: TownStyle, rng) -> dict:
    radius = float(rng.uniform(38.0, 80.0))
    angle = float(rng.uniform(0.45, 0.55) * np.pi)
    t = np.linspace(0.0, angle, max(int(radius * angle / 1.0), 8))
    arc = np.stack([120.0 + radius * np.sin(t), radius - radius * np.cos(t)], axis=1)
    end = arc[-1] + 150.0 * np.array([np.cos(angle), np.sin(angle)])
    ref = np.concatenate([_line((0.0, 0.0), (120.0, 0.0))[:-1], arc, _line(arc[-1], end)[1:]])
    speed = min(style.speed_limit, 13.4)
    fwd, bwd = add_two_way_road(b, ref, style.main_lanes, style.main_lanes, style.lane_width, speed, rng,
                                median=style.median)
    return {"kind": "curve", "radius": radius, "entry_lane_ids": fwd.lane_ids[0] + bwd.lane_ids[0]}


def build_intersection(b: MapBuilder, style: TownStyle, rng, arms: int) -> dict:
    """Signalised 4-way (arms=4) or T (arms=3) junction at the site origin; arm k points along ``angles[k]``."""
    w = style.lane_width
    angles = [0.0, 0.5 * np.pi, np.pi, 1.5 * np.pi] if arms == 4 else [0.0, np.pi, 1.5 * np.pi]
    lanes_of = [style.main_lanes if abs(np.sin(a)) < 0.5 else style.side_lanes for a in angles]
    d_box = max(lanes_of) * w + 2.0
    d_stop = d_box + 3.5
    arm_len = 160.0
    arm_data = []
    for ang, n in zip(angles, lanes_of):
        u = np.array([np.cos(ang), np.sin(ang)])
        ref = _line(u * d_stop, u * (d_stop + arm_len))
        out_side, in_side = add_two_way_road(b, ref, n, n, w, style.speed_limit, rng, sidewalk=False)
        sw_ref = _line(u * (d_box - 2.0), u * (d_stop + arm_len))
        add_sidewalk(b, sw_ref, n * w + 0.3, 2.5, side=-1)
        add_sidewalk(b, sw_ref, n * w + 0.3, 2.5, side=+1)
        cw = b.add_area(CROSSWALK, _strip(u * d_box, u * (d_box + 3.0), n * w + 0.3, n * w + 0.3))
        arm_data.append({"angle": ang, "n": n, "u": u, "out": out_side, "in": in_side, "crosswalk": cw})
    if arms == 3:  # sidewalk closing the top of the T
        add_sidewalk(b, _line((-d_stop - 10.0, 0.0), (d_stop + 10.0, 0.0)), lanes_of[0] * w + 0.3, 2.5, side=+1)
    site_offset = float(rng.uniform(0.0, SIGNAL_CYCLE_S))
    connectors: List[str] = []
    for a_idx, arm in enumerate(arm_data):
        incoming = arm["in"].lane_ids[-1]
        heading_in = arm["angle"] + np.pi
        arm_conn = []
        for b_idx, other in enumerate(arm_data):
            if b_idx == a_idx:
                continue
            outgoing = other["out"].lane_ids[0]
            delta = float(wrap_angle(other["angle"] - heading_in))
            if abs(delta) < 0.3:
                pairs = [(incoming[j], outgoing[j], "straight") for j in range(min(len(incoming), len(outgoing)))]
            elif delta > 0:
                pairs = [(incoming[0], outgoing[0], "left")]
            else:
                pairs = [(incoming[-1], outgoing[-1], "right")]
            for src, dst, turn in pairs:
                speed = style.speed_limit if turn == "straight" else 6.7
                arm_conn.append(add_connector(b, src, dst, w, turn, speed))
        u = arm["u"]
        stop = b.add_area(STOP_LINE, _strip(u * d_stop, u * (d_stop + 0.4), arm["n"] * w, 0.0), arm_conn)
        for lc in arm_conn:
            b.lanes[lc].stop_line_id = stop
        main_axis = abs(np.sin(arm["angle"])) < 0.5
        light_id = b.next_id("tl_")
        pos = b.place((u * d_stop + np.array([-u[1], u[0]]) * (arm["n"] * w + 0.8))[None])[0]
        b.lights[light_id] = TrafficLight(
            light_id, arm_conn, SIGNAL_CYCLE_S, SIGNAL_GREEN_S, SIGNAL_YELLOW_S,
            offset_s=round(site_offset + (0.0 if main_axis else SIGNAL_CYCLE_S / 2.0), 3),
            position=(float(pos[0]), float(pos[1])), heading=float(wrap_angle(heading_in + b.yaw)))
        arm["light"] = light_id
        connectors += arm_conn
    hull = unary_union([b.lanes[c].polygon for c in connectors]).convex_hull
    inter_id = b.next_id("int_")
    b.areas[inter_id] = Area(inter_id, INTERSECTION, np.asarray(hull.exterior.coords)[:-1], sorted(connectors))
    group_connectors(b, connectors, inter_id)
    return {"kind": "intersection4" if arms == 4 else "intersection3", "intersection_id": inter_id,
            "entry_lane_ids": [l for arm in arm_data for l in arm["in"].lane_ids[0]],
            "crosswalk_ids": [arm["crosswalk"] for arm in arm_data],
            "light_ids": [arm["light"] for arm in arm_data]}


def build_carpark(b: MapBuilder, style: TownStyle, rng) -> dict:
    w, n = style.lane_width, style.main_lanes
    ref = _line((0.0, 0.0), (340.0, 0.0))
    fwd, bwd = add_two_way_road(b, ref, n, n, w, min(style.speed_limit, 11.2), rng, median=style.median)
    inner = style.median / 2.0 + n * w + 3.0
    x0, x1, depth = 140.0, 215.0, 30.0
    area = b.add_area(CARPARK_AREA, np.array([[x0, -inner], [x1, -inner], [x1, -inner - depth], [x0, -inner - depth]]))
    slots = []
    for row_y, heading in ((-inner - 2.8, -np.pi / 2), (-inner - depth + 2.8, np.pi / 2)):
        for x in np.arange(x0 + 2.0, x1 - 2.0, 2.7):
            p = b.place(np.array([[x, row_y]]))[0]
            slots.append([round(float(p[0]), 3), round(float(p[1]), 3), round(float(wrap_angle(heading + b.yaw)), 6)])
    return {"kind": "carpark", "carpark_id": area, "parking_slots": slots,
            "entry_lane_ids": fwd.lane_ids[0] + bwd.lane_ids[0]}


def build_town(map_name: str) -> VectorMap:
    """The full map of one location (deterministic in its name)."""
    if map_name not in TOWNS:
        raise ValueError(f"unknown synthetic map location {map_name!r}; known: {', '.join(MAP_NAMES)}")
    style = TOWNS[map_name]
    rng = np.random.default_rng(zlib.crc32(map_name.encode()))
    b = MapBuilder(map_name)
    builders = [build_straight, build_curve, lambda b_, s_, r_: build_intersection(b_, s_, r_, 4),
                lambda b_, s_, r_: build_intersection(b_, s_, r_, 3), build_carpark]
    for k, fn in enumerate(builders):
        b.yaw = float(rng.uniform(-np.pi, np.pi))
        b.origin = (style.origin[0] + 2500.0 * k, style.origin[1] + float(rng.uniform(-300, 300)))
        site = fn(b, style, rng)
        site["id"] = f"site_{k}"
        site["origin"] = [b.origin[0], b.origin[1]]
        site["yaw"] = b.yaw
        b.sites.append(site)
    return b.build({"generator": "navsim_ext.synthetic.layouts", "lane_width": style.lane_width,
                    "speed_limit_mps": style.speed_limit, "signal_cycle_s": SIGNAL_CYCLE_S})

