"""Generate a synthetic OpenScene-format dataset (logs, sensor blobs, maps, split filters, metadata).

Example (the README demo size)::

    python -m navsim_ext.cli.synthetic --out data/synthetic --scenes 150 --seed 0 --image-size 320x180

Then point NAVSIM-style tools at it: ``OPENSCENE_DATA_ROOT=data/synthetic NUPLAN_MAPS_ROOT=data/synthetic/maps``
and ``train_test_split.data_split=synthetic`` (the default ``--split-name``).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from typing import List, Optional

from navsim_ext.synthetic.cameras import parse_image_size
from navsim_ext.synthetic.generator import GeneratorConfig, generate
from navsim_ext.synthetic.layouts import MAP_NAMES
from navsim_ext.synthetic.lidar import LidarPattern


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m navsim_ext.cli.synthetic", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, help="output dataset root (becomes OPENSCENE_DATA_ROOT)")
    p.add_argument("--scenes", type=int, required=True, help="number of NAVSIM scenes (4 history + 10 future frames)")
    p.add_argument("--seed", type=int, default=0, help="generation seed; same seed -> identical bytes")
    p.add_argument("--image-size", default="320x180", help="camera image size WxH (full NAVSIM size: 1920x1080)")
    p.add_argument("--split-name", default="synthetic", help="folder under navsim_logs/ and sensor_blobs/")
    p.add_argument("--scenes-per-log", type=int, default=1, help="consecutive scene windows per log (14 frames each)")
    p.add_argument("--lidar-beams", default="32x1024", help="LiDAR rays RINGSxAZIMUTHS (e.g. 32x512 for a lighter demo)")
    p.add_argument("--sensor-frames", choices=("all", "history"), default="all",
                   help="'history': write sensors only for frames that are a history frame of some scene (smaller)")
    p.add_argument("--no-cameras", action="store_true", help="skip camera images")
    p.add_argument("--no-lidar", action="store_true", help="skip LiDAR point clouds")
    p.add_argument("--maps", default=",".join(MAP_NAMES), help="comma-separated map locations to use")
    p.add_argument("--test-fraction", type=float, default=0.2, help="share of logs in the test split (by log-name hash)")
    p.add_argument("--test-logs", type=int, default=None,
                   help="exactly this many test logs (the smallest log-name hashes) instead of --test-fraction")
    p.add_argument("--test-pool", type=int, default=None, metavar="N",
                   help="with --test-logs: draw the test logs among the first N logs, so a bigger world of the same "
                        "seed keeps a smaller one's test split and only adds training logs")
    p.add_argument("--test-maps", default="", help="comma-separated map locations held out as the test split instead")
    p.add_argument("--workers", type=int, default=1, help="worker processes (output does not depend on it)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def config_from_args(args: argparse.Namespace) -> GeneratorConfig:
    if args.scenes < 1:
        raise SystemExit(f"--scenes must be >= 1, got {args.scenes}")
    try:
        rings, azimuths = (int(v) for v in args.lidar_beams.lower().split("x"))
    except ValueError:
        raise SystemExit(f"--lidar-beams must look like 32x1024, got {args.lidar_beams!r}") from None
    maps = tuple(m for m in args.maps.split(",") if m)
    unknown = [m for m in maps if m not in MAP_NAMES]
    if unknown:
        raise SystemExit(f"--maps: unknown map locations {unknown}; known: {', '.join(MAP_NAMES)}")
    try:
        size = parse_image_size(args.image_size)
    except ValueError as err:
        raise SystemExit(f"--image-size: {err}") from None
    try:  # GeneratorConfig checks the pool against test_logs and the number of logs
        cfg = GeneratorConfig(
            out_dir=args.out, num_scenes=args.scenes, seed=args.seed, image_size=size, split_name=args.split_name,
            scenes_per_log=args.scenes_per_log, cameras=not args.no_cameras, lidar=not args.no_lidar,
            lidar_pattern=LidarPattern(rings=rings, azimuths=azimuths), map_names=maps,
            test_fraction=args.test_fraction, test_logs=args.test_logs,
            test_maps=tuple(m for m in args.test_maps.split(",") if m), sensor_frames=args.sensor_frames,
            test_pool=args.test_pool)
    except ValueError as err:
        if args.test_pool is None:
            raise
        raise SystemExit(f"--test-pool must be in [--test-logs, the number of logs], got {args.test_pool} ({err})") \
            from None
    if cfg.test_logs is not None and not 0 <= cfg.test_logs <= cfg.num_logs:  # fail before hours of generation
        raise SystemExit(f"--test-logs must be in [0, {cfg.num_logs}] (the number of logs), got {cfg.test_logs}")
    return cfg


def main(argv: Optional[List[str]] = None) -> int:
    args = build_parser().parse_args(argv)
    cfg = config_from_args(args)
    start = time.perf_counter()
    generate(cfg, workers=args.workers, progress=not args.quiet)
    elapsed = time.perf_counter() - start
    with open(os.path.join(cfg.out_dir, "metadata", "summary.json"), encoding="utf-8") as f:
        summary = json.load(f)
    print(f"wrote {summary['num_scenes']} scenes in {summary['num_logs']} logs to {cfg.out_dir} in {elapsed:.1f} s")
    print("scene shares: " + ", ".join(f"{k} {v:.0%}" for k, v in summary["shares"].items()))
    print(f"use: OPENSCENE_DATA_ROOT={cfg.out_dir} NUPLAN_MAPS_ROOT={os.path.join(cfg.out_dir, 'maps')} "
          f"(logs: navsim_logs/{cfg.split_name}, filters: splits/*.yaml)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
