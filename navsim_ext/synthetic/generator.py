"""Synthetic OpenScene dataset generation: plan -> simulate -> frame dicts + sensors, one log at a time.

Each log depends only on (seed, log index), so the output is byte-identical for a seed whatever the
number of worker processes. Layout (navsim-interface.md §4.1)::

    <out>/navsim_logs/<split>/<log>.pkl
    <out>/sensor_blobs/<split>/<log>/{CAM_F0..CAM_B0}/<token>.jpg, MergedPointCloud/<token>.pcd
    <out>/maps/<map>.json                 (NUPLAN_MAPS_ROOT for navsim_ext.maps)
    <out>/splits/*.yaml                   (scene filters)
    <out>/metadata/scenes.csv, summary.json
"""
from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from navsim_ext.maps import load_vector_map, save_vector_map
from navsim_ext.maps.queries import VectorMapAPI
from navsim_ext.maps.route import driving_command
from navsim_ext.maps.vector_map import RED
from navsim_ext.synthetic.actors import VEHICLE_COLORS
from navsim_ext.synthetic.cameras import build_rig
from navsim_ext.synthetic.layouts import MAP_NAMES, SIGNAL_CYCLE_S, build_town
from navsim_ext.synthetic.lidar import LidarPattern, cast_lidar
from navsim_ext.synthetic.render import render_cameras
from navsim_ext.synthetic.scenario import LEAD_BRAKING, plan_log
from navsim_ext.synthetic.scene_stats import scene_flags
from navsim_ext.synthetic.scenery import scenery_for
from navsim_ext.synthetic.world import SIM_DT, simulate
from navsim_ext.synthetic.writer import (
    annotations, camera_entries, frame_dict, global_to_ego, hex_token, write_log, write_sensors,
)

NUM_HISTORY_FRAMES, NUM_FUTURE_FRAMES = 4, 10
FRAMES_PER_SCENE = NUM_HISTORY_FRAMES + NUM_FUTURE_FRAMES
FRAME_DT_S = 0.5
PRE_ROLL_S = 2.0  # simulated before the first logged frame so traffic is settled
BASE_TIME_S = 1626400000  # 2021-07-16, the era of nuPlan's logs
ANNOTATION_RANGE_M = 100.0
LIGHT_RANGE_M = 150.0
WHAT_IF_STREAM = 1  # third seed word of the side stream plan_log draws what-if lead brakes from
NAME_COLORS = {"pedestrian": None, "bicycle": (30, 30, 170), "traffic_cone": (0, 110, 255),
               "barrier": (50, 60, 210), "czone_sign": (0, 140, 255), "generic_object": (60, 90, 120)}


@dataclass(frozen=True)
class GeneratorConfig:
    out_dir: str
    num_scenes: int
    seed: int = 0
    image_size: Tuple[int, int] = (320, 180)
    split_name: str = "synthetic"
    scenes_per_log: int = 1
    cameras: bool = True
    lidar: bool = True
    lidar_pattern: LidarPattern = field(default_factory=LidarPattern)
    map_names: Tuple[str, ...] = MAP_NAMES
    test_fraction: float = 0.2
    test_logs: Optional[int] = None  # exactly this many test logs (smallest split hash) instead of test_fraction
    # with test_logs: draw them among the first test_pool logs only, so a bigger world of the same seed keeps a
    # smaller one's test split and its training logs, and only adds training logs (a data-scaling probe)
    test_pool: Optional[int] = None
    test_maps: Tuple[str, ...] = ()
    sensor_frames: str = "all"  # "history": only frames that are a history frame of some scene window
    # whether each log's lead vehicle brakes after the current frame (scenario.LEAD_BRAKING): "flipped" writes the
    # same logs with the other future of the lead, for what-if scoring (bench/lead_braking_what_if.py)
    lead_braking: str = "as_drawn"

    def __post_init__(self):
        if self.lead_braking not in LEAD_BRAKING:
            raise ValueError(f"GeneratorConfig.lead_braking: {self.lead_braking!r}, expected one of {LEAD_BRAKING}")
        if self.test_pool is not None and (self.test_logs is None or self.test_maps
                                           or not self.test_logs <= self.test_pool <= self.num_logs):
            raise ValueError(f"GeneratorConfig.test_pool={self.test_pool}: needs test_logs ({self.test_logs}) <= "
                             f"test_pool <= the number of logs ({self.num_logs}) and no test_maps")

    @property
    def num_logs(self) -> int:
        return int(np.ceil(self.num_scenes / self.scenes_per_log))


_WORLD: Dict[str, VectorMapAPI] = {}


def world_map(name: str, map_root: Optional[str] = None) -> VectorMapAPI:
    """The map of a location (read from ``map_root`` when given, so ids match the written files)."""
    if name not in _WORLD:
        _WORLD[name] = load_vector_map(map_root, name) if map_root else VectorMapAPI(build_town(name))
    return _WORLD[name]


def write_maps(cfg: GeneratorConfig) -> str:
    root = os.path.join(cfg.out_dir, "maps")
    for name in cfg.map_names:
        save_vector_map(build_town(name), root)
    return root


def log_timing(cfg: GeneratorConfig, log_index: int, plan, api: VectorMapAPI) -> int:
    """Start of the simulation in µs: logs a minute apart (seeds ~1 day apart), shifted within one signal
    cycle so the ego's light shows the phase the plan asked for (a random phase otherwise)."""
    slot_s = BASE_TIME_S + (cfg.seed % 1000) * 100_000 + log_index * 60
    target = plan.info.get("signal_target")
    if target:
        light = api.vector_map.traffic_lights[target[0]]
        # want (t0 - offset) mod cycle == phase  ->  t0 = slot + ((phase + offset - slot) mod cycle)
        shift = (target[1] + light.offset_s - slot_s) % light.cycle_s
    else:
        shift = plan.info["random_phase_s"] * SIGNAL_CYCLE_S
    return int(round((slot_s + shift) * 1e6))


def _box_style(agent) -> Tuple[Tuple[int, int, int], str]:
    if agent.name == "vehicle":
        return VEHICLE_COLORS[agent.color], "vehicle"
    if agent.name == "pedestrian":
        return ((40, 60, 150), (120, 60, 30), (30, 30, 30), (60, 130, 60))[agent.color % 4], "pedestrian"
    return NAME_COLORS.get(agent.name) or (100, 100, 100), agent.name


def generate_log(cfg: GeneratorConfig, log_index: int, map_root: Optional[str] = None) -> List[dict]:
    """Generate, write and describe one log; returns one metadata row per scene window."""
    rng = np.random.default_rng([cfg.seed, log_index])
    map_name = cfg.map_names[int(rng.integers(len(cfg.map_names)))]
    api = world_map(map_name, map_root)
    n_frames = FRAMES_PER_SCENE * cfg.scenes_per_log
    duration = PRE_ROLL_S + FRAME_DT_S * (n_frames - 1)
    now_s = PRE_ROLL_S + FRAME_DT_S * (NUM_HISTORY_FRAMES - 1)
    # a side stream for what-if brakes, so the main stream (and every other choice of the log) stays as drawn
    what_if = np.random.default_rng([cfg.seed, log_index, WHAT_IF_STREAM])
    plan = plan_log(api, rng, duration, now_s, lead_braking=cfg.lead_braking, what_if_rng=what_if)
    t0_us = log_timing(cfg, log_index, plan, api)
    result = simulate(plan, api, t0_us * 1e-6, duration)

    first_s = t0_us // 1_000_000 + int(PRE_ROLL_S)
    stamp = time.strftime("%Y.%m.%d.%H.%M.%S", time.gmtime(first_s))
    log_name = f"{stamp}_synth-{plan.info['site']}_{cfg.seed:04d}-{log_index:05d}"
    log_token = hex_token(cfg.seed, log_index, "log")
    steps = [int(round((PRE_ROLL_S + FRAME_DT_S * f) / SIM_DT)) for f in range(n_frames)]
    tokens = [hex_token(cfg.seed, log_index, "frame", f) for f in range(n_frames)]
    track_tokens = [hex_token(cfg.seed, log_index, "track", a.track_id) for a in result.agents]
    split_dir_logs = os.path.join(cfg.out_dir, "navsim_logs", cfg.split_name)
    blob_root = os.path.join(cfg.out_dir, "sensor_blobs", cfg.split_name)
    rig = build_rig(cfg.image_size)
    scenery = scenery_for(api)
    route_line = plan.ego.path.points
    lights = sorted(api.vector_map.traffic_lights.values(), key=lambda tl: tl.id)
    styles = [_box_style(a) for a in result.agents]
    frames = []
    for f, (k, token) in enumerate(zip(steps, tokens)):
        x, y, yaw, v, acc, kappa = result.ego[k]
        ego_pose = (x, y, yaw)
        st = result.states[k]
        near = np.where(np.hypot(st[:, 0] - x, st[:, 1] - y) < ANNOTATION_RANGE_M)[0] if len(st) else np.zeros(0, int)
        boxes_g = np.array([[st[j, 0], st[j, 1], result.agents[j].height / 2.0, result.agents[j].length,
                             result.agents[j].width, result.agents[j].height, st[j, 2]] for j in near]).reshape(-1, 7)
        anns = annotations(boxes_g, st[near, 3:5] if len(near) else np.zeros((0, 2)),
                           [result.agents[j].name for j in near], [track_tokens[j] for j in near],
                           [hex_token(token, track_tokens[j]) for j in near], ego_pose)
        tl_list = []
        for tl in lights:
            if np.hypot(tl.position[0] - x, tl.position[1] - y) < LIGHT_RANGE_M:
                red = bool(result.light_status[tl.id][k] == RED)
                tl_list += [(lc, red) for lc in tl.lane_connector_ids]
        window = f // FRAMES_PER_SCENE
        frames.append(frame_dict(
            token=token, timestamp_us=t0_us + int(round(k * SIM_DT * 1e6)), log_name=log_name, log_token=log_token,
            scene_token=hex_token(cfg.seed, log_index, "scene", window), scene_name=f"{log_name}-{window:02d}",
            map_location=map_name, frame_idx=f, roadblock_ids=plan.route_roadblock_ids, traffic_lights=tl_list,
            driving_command=driving_command(route_line, (x, y)), ego_pose=ego_pose,
            ego_dynamic_state=(v, 0.0, acc, v * v * kappa), yaw_rate=v * kappa,
            cams=camera_entries(rig, log_name, token), lidar_path=f"{log_name}/MergedPointCloud/{token}.pcd",
            anns=anns, prev_token=tokens[f - 1] if f > 0 else None,
            next_token=tokens[f + 1] if f + 1 < n_frames else None))
        is_history = f <= n_frames - FRAMES_PER_SCENE + NUM_HISTORY_FRAMES - 1
        if (cfg.cameras or cfg.lidar) and (cfg.sensor_frames == "all" or is_history):
            _write_frame_sensors(cfg, rig, scenery, result, near, anns, styles, ego_pose, k, blob_root, log_name, token)
    write_log(split_dir_logs, log_name, frames)
    rows = []
    for w in range(cfg.scenes_per_log):
        idx = list(range(w * FRAMES_PER_SCENE, (w + 1) * FRAMES_PER_SCENE))
        cur = idx[NUM_HISTORY_FRAMES - 1]
        flags = scene_flags(plan, result, [steps[i] for i in idx], NUM_HISTORY_FRAMES - 1)
        cmd = ["left", "straight", "right", "unknown"][int(np.argmax(frames[cur]["driving_command"]))]
        rows.append({"token": tokens[cur], "log_name": log_name, "log_index": log_index, "map_location": map_name,
                     "site": plan.info["site"], "route_turn": plan.info.get("route_turn", ""),
                     "junction_mode": plan.info.get("junction_mode", ""),
                     "ego_maneuver": plan.info.get("ego_maneuver", ""), "driving_command": cmd,
                     "num_agents": len(result.agents), "removed_agents": len(result.removed_track_ids),
                     "lead_vehicle": plan.info["lead_vehicle"],
                     "lead_brake_planned": plan.info["lead_vehicle"] and plan.info["lead_brake_planned"],
                     **flags})
    return rows


def _write_frame_sensors(cfg, rig, scenery, result, near, anns, styles, ego_pose, k, blob_root, log_name, token):
    boxes = anns["gt_boxes"].astype(np.float64)
    colors = [styles[j][0] for j in near]
    kinds = [styles[j][1] for j in near]
    names = list(anns["gt_names"])
    lamps = [0] * len(near)
    sb = scenery.light_boxes
    if len(sb):
        d = np.hypot(sb[:, 0] - ego_pose[0], sb[:, 1] - ego_pose[1])
        sel = np.where(d < 90.0)[0]
        if len(sel):
            local = sb[sel].copy()
            local[:, :2] = global_to_ego(sb[sel, :2], ego_pose)
            local[:, 6] = sb[sel, 6] - ego_pose[2]
            boxes = np.concatenate([boxes, local])
            for i in sel:
                lid = scenery.light_ids[i]
                colors.append((35, 35, 35) if lid else (120, 120, 120))
                kinds.append("light_head" if lid else "scenery")
                names.append("scenery")
                lamps.append(int(result.light_status[lid][k]) if lid else 0)
    images = {}
    if cfg.cameras:
        images = render_cameras(rig, scenery, ego_pose, boxes, colors, kinds, lamps)
    cloud = cast_lidar(boxes, names, cfg.lidar_pattern) if cfg.lidar else None
    write_sensors(blob_root, log_name, token, images, cloud)


def generate(cfg: GeneratorConfig, workers: int = 1, progress: bool = True) -> List[dict]:
    """Write maps, all logs, split files and metadata; returns the per-scene metadata rows."""
    from navsim_ext.synthetic.splits import write_metadata, write_splits

    map_root = write_maps(cfg)
    indices = list(range(cfg.num_logs))
    rows: List[dict] = []
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=cfg.num_logs * cfg.scenes_per_log, desc="synthetic scenes", unit="scene")
    if workers <= 1:
        for i in indices:
            out = generate_log(cfg, i, map_root)
            rows += out
            if bar is not None:
                bar.update(len(out))
    else:
        import multiprocessing as mp
        with mp.get_context("spawn").Pool(workers) as pool:
            for out in pool.imap(_worker, [(cfg, i, map_root) for i in indices]):
                rows += out
                if bar is not None:
                    bar.update(len(out))
    if bar is not None:
        bar.close()
    write_splits(cfg, rows)
    write_metadata(cfg, rows)
    return rows


def _worker(args: Sequence) -> List[dict]:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    cfg, i, map_root = args
    return generate_log(cfg, i, map_root)
