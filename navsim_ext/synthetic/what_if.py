"""What-if twins of a synthetic world's logs: each log written again with another future for its lead vehicle
(:attr:`GeneratorConfig.lead_braking`, e.g. ``"flipped"``) and nothing else changed, so a planner's trajectories can
be scored against two futures its inputs cannot tell apart.

Why: the generator's lead vehicle brakes with probability 1/2 at a time drawn 0.2-3 s after the current frame, so no
input of the current or an earlier frame shows whether it will. The human log replay reacts to the future it has;
an open-loop planner can only hedge. Scoring the same trajectories in both futures bounds what hedging costs
(``bench/lead_braking_what_if.py``). A twin only for logs whose history frames are identical to the original's: that
is checked, frame by frame, for every scene window.
"""
from __future__ import annotations

import dataclasses
import json
import pickle
import re
from pathlib import Path
from typing import Iterable, List

import numpy as np

from navsim_ext.synthetic.generator import (FRAMES_PER_SCENE, NUM_HISTORY_FRAMES, GeneratorConfig, generate_log,
                                          write_maps)
from navsim_ext.synthetic.splits import write_metadata

_LOG_INDEX = re.compile(r"_(\d{4})-(\d{5})$")  # generate_log's log name ends with _<seed:04d>-<log index:05d>
# what a planner sees of a frame (and the scorer's past): ego pose and state, lights, boxes and their velocities
_OBSERVED = ("ego2global_translation", "ego2global_rotation", "ego_dynamic_state", "timestamp", "traffic_lights")
_OBSERVED_ANNOTATIONS = ("gt_boxes", "gt_velocity_3d", "track_tokens")


def world_config(world_root) -> GeneratorConfig:
    """The :class:`GeneratorConfig` a world was written with, as its ``metadata/summary.json`` records it (seed,
    maps, image size, scenes per log, split name); FileNotFoundError naming the file if it is missing."""
    path = Path(world_root) / "metadata" / "summary.json"
    if not path.is_file():
        raise FileNotFoundError(f"{path} is missing: {world_root} is not a world written by navsim_ext.synthetic")
    config = json.loads(path.read_text())["config"]
    return GeneratorConfig(out_dir=str(world_root), num_scenes=1, seed=int(config["seed"]),
                           image_size=tuple(config["image_size"]), split_name=config["split_name"],
                           scenes_per_log=int(config["scenes_per_log"]), map_names=tuple(config["maps"]))


def log_index(log_name: str, seed: int) -> int:
    """The generator's log index of ``log_name``; ValueError if the name is not one of seed ``seed``'s logs."""
    match = _LOG_INDEX.search(log_name)
    if match is None or int(match.group(1)) != seed:
        raise ValueError(f"log {log_name!r} is not a log of the synthetic generator with seed {seed}")
    return int(match.group(2))


def _log_path(root, config: GeneratorConfig, log_name: str) -> Path:
    return Path(root) / "navsim_logs" / config.split_name / f"{log_name}.pkl"


def check_same_history(original: Path, twin: Path, scenes_per_log: int) -> None:
    """ValueError naming the log and frame if a history frame (up to each scene window's current frame) of the
    ``twin`` log file differs from the ``original``'s in what a planner observes."""
    with open(original, "rb") as handle:
        frames_a = pickle.load(handle)
    with open(twin, "rb") as handle:
        frames_b = pickle.load(handle)
    for window in range(scenes_per_log):
        for index in range(window * FRAMES_PER_SCENE, window * FRAMES_PER_SCENE + NUM_HISTORY_FRAMES):
            a, b = frames_a[index], frames_b[index]
            same = all(np.array_equal(np.asarray(a[k]), np.asarray(b[k])) for k in _OBSERVED) and \
                all(np.array_equal(np.asarray(a["anns"][k]), np.asarray(b["anns"][k])) for k in _OBSERVED_ANNOTATIONS)
            if not same:
                raise ValueError(f"what-if twin of {original.stem}: history frame {index} ({a['token']}) differs from "
                                 "the original's, so the two futures are not indistinguishable")


def write_twin_world(world_root, out_root, log_names: Iterable[str], lead_braking: str = "flipped",
                     progress: bool = True) -> List[dict]:
    """Write the logs ``log_names`` of the world at ``world_root`` again under ``out_root`` (logs and maps only, no
    sensors: a twin is for scoring) with ``lead_braking``; returns their metadata rows (with ``lead_vehicle`` and
    ``lead_brake_planned`` of the twin), also written to the twin's ``metadata/``. A log already written there is
    written again (a log takes well under a second); each is checked against the original
    (:func:`check_same_history`). ValueError for a world of several scenes per log."""
    config = dataclasses.replace(world_config(world_root), out_dir=str(out_root), cameras=False, lidar=False,
                                 lead_braking=lead_braking)
    if config.scenes_per_log != 1:  # the lead brakes after the *first* window's current frame: later windows see it
        raise ValueError(f"write_twin_world: {world_root} has {config.scenes_per_log} scenes per log; a twin differs "
                         "from the original only after the first window's current frame, so it needs 1 per log")
    names = sorted(set(log_names))
    for name in names:
        if not _log_path(world_root, config, name).is_file():
            raise FileNotFoundError(f"{_log_path(world_root, config, name)}: log {name} is not in {world_root}")
    map_root = write_maps(config)
    rows: List[dict] = []
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(names), desc=f"what-if logs ({lead_braking} lead braking)", unit="log")
    for name in names:
        written = generate_log(config, log_index(name, config.seed), map_root)
        if written[0]["log_name"] != name:  # the name carries the log's start time: another plan, another log
            raise ValueError(f"what-if twin of {name} came out as {written[0]['log_name']}: the generator no longer "
                             "writes this world's logs (a different version?)")
        check_same_history(_log_path(world_root, config, name), _log_path(out_root, config, name),
                           config.scenes_per_log)
        rows += written
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    write_metadata(config, rows)  # the twin's scenes.csv / summary.json: its own lead columns, a world of its own
    return rows


__all__ = ["world_config", "log_index", "check_same_history", "write_twin_world"]
