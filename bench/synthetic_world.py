"""Synthetic world generation throughput and the scene-mix shares of the issue's quality bar.

Generates ``--scenes`` scenes (default 500) at the README demo settings into a temporary folder (or ``--out``),
then reports scenes/s, peak resident memory (main process and workers), the output size and the shares of
scenes with a braking lead or a red light ahead, a blocked lane, a crossing pedestrian, left and right turns
(from the generator's own metadata, ``metadata/summary.json``), and the share of scenes whose logged expert motion
passes each of NAVSIM's comfort bounds (the scorer's ``comfort_checks`` on the 14 logged ego states sampled at 0.1 s,
as the v2 history comfort reads them). Writes ``bench/results/synthetic_world.json``.

    OMP_NUM_THREADS=1 python bench/synthetic_world.py [--scenes 500] [--workers 2] [--image-size 320x180]
"""
from __future__ import annotations

import argparse
import glob
import json
import os
import pickle
import platform
import resource
import shutil
import tempfile
import time

import numpy as np

os.environ.setdefault("OMP_NUM_THREADS", "1")

from navsim_ext.cli.synthetic import build_parser, config_from_args  # noqa: E402
from navsim_ext.synthetic.generator import FRAMES_PER_SCENE, generate  # noqa: E402

QUALITY_BAR = {"lead_brakes_or_red_light": 0.25, "blocked_lane": 0.10, "crossing_pedestrian": 0.10,
               "turn_left": 0.15, "turn_right": 0.15}


COMFORT_CHECKS = ("lon_accel", "lat_accel", "jerk", "lon_jerk", "yaw_accel", "yaw_rate")


def expert_comfort_shares(log_root: str) -> dict:
    """Share of scene windows whose logged ego motion passes each comfort bound, and all six together."""
    # imported here, after the memory of the generation was read: the scorer's imports are not the generator's cost
    from navsim_ext.pdm.caching import ego_state_row
    from navsim_ext.pdm.metrics.comfort import comfort_checks
    from navsim_ext.pdm.trajectory import sample_states_us

    passed = []
    for path in sorted(glob.glob(os.path.join(log_root, "*.pkl"))):
        with open(path, "rb") as f:
            frames = pickle.load(f)
        for start in range(0, len(frames) - FRAMES_PER_SCENE + 1, FRAMES_PER_SCENE):
            window = frames[start:start + FRAMES_PER_SCENE]
            yaw = [2.0 * np.arctan2(fr["ego2global_rotation"][3], fr["ego2global_rotation"][0]) for fr in window]
            states = np.stack([ego_state_row((fr["ego2global_translation"][0], fr["ego2global_translation"][1], h),
                                             fr["ego_dynamic_state"][:2], fr["ego_dynamic_state"][2:4])
                               for fr, h in zip(window, np.unwrap(yaw))])
            times = np.array([fr["timestamp"] for fr in window], dtype=np.int64)
            sample = np.arange(times[0], times[-1] + 1, 100000, dtype=np.int64)
            dense = sample_states_us(times, states[:, :3], sample, states[:, [3, 4, 5, 6, 7]])
            passed.append(comfort_checks(dense[None], (sample - sample[0]) * 1e-6, "v2")[0])
    passed = np.array(passed, dtype=bool).reshape(-1, len(COMFORT_CHECKS))
    shares = {name: round(float(passed[:, i].mean()), 4) for i, name in enumerate(COMFORT_CHECKS)}
    shares["all"] = round(float(passed.all(axis=1).mean()), 4)
    return shares


def _folder_bytes(root: str) -> int:
    return sum(os.path.getsize(os.path.join(d, f)) for d, _, files in os.walk(root) for f in files)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenes", type=int, default=500)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--image-size", default="320x180")
    p.add_argument("--lidar-beams", default="32x512")
    p.add_argument("--sensor-frames", default="history", choices=("history", "all"))
    p.add_argument("--out", default=None, help="keep the dataset here (default: a temporary folder, deleted)")
    p.add_argument("--result", default=os.path.join(os.path.dirname(__file__), "results", "synthetic_world.json"))
    args = p.parse_args()
    out = args.out or tempfile.mkdtemp(prefix="synthetic_bench_")
    gen_args = build_parser().parse_args([
        "--out", out, "--scenes", str(args.scenes), "--seed", str(args.seed), "--image-size", args.image_size,
        "--lidar-beams", args.lidar_beams, "--sensor-frames", args.sensor_frames])
    cfg = config_from_args(gen_args)
    start = time.perf_counter()
    rows = generate(cfg, workers=args.workers, progress=True)
    wall = time.perf_counter() - start
    with open(os.path.join(out, "metadata", "summary.json")) as f:
        summary = json.load(f)
    size = _folder_bytes(out)
    peak_main_mb = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, 1)
    comfort = expert_comfort_shares(os.path.join(out, "navsim_logs", cfg.split_name))
    result = {
        "benchmark": "synthetic_world",
        "settings": {"scenes": args.scenes, "seed": args.seed, "workers": args.workers, "image_size": args.image_size,
                     "lidar_beams": args.lidar_beams, "sensor_frames": args.sensor_frames},
        "machine": {"nproc": os.cpu_count(), "python": platform.python_version(), "platform": platform.platform(),
                    "load_average_at_end": list(os.getloadavg())},
        "wall_s": round(wall, 2), "scenes_per_s": round(len(rows) / wall, 3),
        "peak_rss_main_mb": peak_main_mb,
        "peak_rss_worker_mb": round(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0, 1),
        "output_mb": round(size / 2**20, 1), "output_mb_per_scene": round(size / 2**20 / max(len(rows), 1), 3),
        "shares": summary["shares"], "quality_bar": QUALITY_BAR,
        "quality_bar_met": {k: summary["shares"][k] >= v for k, v in QUALITY_BAR.items()},
        "counts": summary["counts"],
        "expert_comfort_shares": comfort,
    }
    os.makedirs(os.path.dirname(args.result), exist_ok=True)
    with open(args.result, "w") as f:
        json.dump(result, f, indent=1)
    print(json.dumps({k: result[k] for k in ("wall_s", "scenes_per_s", "peak_rss_main_mb", "peak_rss_worker_mb",
                                            "output_mb", "shares", "quality_bar_met",
                                            "expert_comfort_shares")}, indent=1))
    if args.out is None:
        shutil.rmtree(out, ignore_errors=True)


if __name__ == "__main__":
    main()
