"""Synthetic world generation throughput and the scene-mix shares of the issue's quality bar.

Generates ``--scenes`` scenes (default 500) at the README demo settings into a temporary folder (or ``--out``),
then reports scenes/s, peak resident memory (main process and workers), the output size and the shares of
scenes with a braking lead or a red light ahead, a blocked lane, a crossing pedestrian, left and right turns
(from the generator's own metadata, ``metadata/summary.json``). Writes ``bench/results/synthetic_world.json``.

    OMP_NUM_THREADS=1 python bench/synthetic_world.py [--scenes 500] [--workers 2] [--image-size 320x180]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import shutil
import tempfile
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

from navsim_ext.cli.synthetic import build_parser, config_from_args  # noqa: E402
from navsim_ext.synthetic.generator import generate  # noqa: E402

QUALITY_BAR = {"lead_brakes_or_red_light": 0.25, "blocked_lane": 0.10, "crossing_pedestrian": 0.10,
               "turn_left": 0.15, "turn_right": 0.15}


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
    result = {
        "benchmark": "synthetic_world",
        "settings": {"scenes": args.scenes, "seed": args.seed, "workers": args.workers, "image_size": args.image_size,
                     "lidar_beams": args.lidar_beams, "sensor_frames": args.sensor_frames},
        "machine": {"nproc": os.cpu_count(), "python": platform.python_version(), "platform": platform.platform(),
                    "load_average_at_end": list(os.getloadavg())},
        "wall_s": round(wall, 2), "scenes_per_s": round(len(rows) / wall, 3),
        "peak_rss_main_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, 1),
        "peak_rss_worker_mb": round(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0, 1),
        "output_mb": round(size / 2**20, 1), "output_mb_per_scene": round(size / 2**20 / max(len(rows), 1), 3),
        "shares": summary["shares"], "quality_bar": QUALITY_BAR,
        "quality_bar_met": {k: summary["shares"][k] >= v for k, v in QUALITY_BAR.items()},
        "counts": summary["counts"],
    }
    os.makedirs(os.path.dirname(args.result), exist_ok=True)
    with open(args.result, "w") as f:
        json.dump(result, f, indent=1)
    print(json.dumps({k: result[k] for k in ("wall_s", "scenes_per_s", "peak_rss_main_mb", "peak_rss_worker_mb",
                                            "output_mb", "shares", "quality_bar_met")}, indent=1))
    if args.out is None:
        shutil.rmtree(out, ignore_errors=True)


if __name__ == "__main__":
    main()
