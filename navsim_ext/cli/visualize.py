"""Write PNGs (front cameras + bird's-eye view) of scenes of an OpenScene-format dataset.

Example::

    python -m navsim_ext.cli.visualize --data-root data/synthetic --num 4 --out docs/images

``--data-root`` holds ``navsim_logs/<split>/`` and ``sensor_blobs/<split>/``; maps come from
``$NUPLAN_MAPS_ROOT`` or, when unset, ``<data-root>/maps``.
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import List, Optional


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m navsim_ext.cli.visualize", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data-root", required=True, help="dataset root (OPENSCENE_DATA_ROOT)")
    p.add_argument("--split", default="synthetic", help="folder under navsim_logs/ and sensor_blobs/")
    p.add_argument("--out", required=True, help="folder for the PNGs")
    p.add_argument("--tokens", default="", help="comma-separated scene tokens (default: the first --num scenes)")
    p.add_argument("--num", type=int, default=4, help="number of scenes when --tokens is not given")
    p.add_argument("--no-cameras", action="store_true", help="BEV only (no camera images loaded)")
    p.add_argument("--radius", type=float, default=40.0, help="BEV half-width in metres")
    p.add_argument("--all-cameras", action="store_true", help="also write <token>_cameras.png with all 8 cameras")
    p.add_argument("--mosaic-scale", type=float, default=1.0, help="resize factor of the 8-camera mosaic")
    return p


def main(argv: Optional[List[str]] = None) -> int:
    args = build_parser().parse_args(argv)
    os.environ.setdefault("NUPLAN_MAPS_ROOT", os.path.join(args.data_root, "maps"))
    from navsim_ext.common import SceneFilter, SceneLoader, SensorConfig
    from navsim_ext.visualization import plot_cameras, plot_scene

    logs = Path(args.data_root) / "navsim_logs" / args.split
    if not logs.is_dir():
        raise SystemExit(f"no log folder {logs} (check --data-root and --split)")
    tokens = [t for t in args.tokens.split(",") if t]
    if args.no_cameras:
        sensors = SensorConfig.build_no_sensors()
    elif args.all_cameras:
        sensors = SensorConfig.build_all_sensors(include=[3])
    else:
        sensors = SensorConfig(cam_f0=[3], cam_l0=[3], cam_l1=False, cam_l2=False, cam_r0=[3], cam_r1=False,
                               cam_r2=False, cam_b0=False, lidar_pc=False)
    loader = SceneLoader(logs, Path(args.data_root) / "sensor_blobs" / args.split,
                         SceneFilter(tokens=tokens or None, max_scenes=None if tokens else args.num), sensor_config=sensors)
    for token in loader.tokens:
        scene = loader.get_scene_from_token(token)
        path = plot_scene(scene, os.path.join(args.out, f"{token}.png"), radius=args.radius)
        print(path)
        if args.all_cameras:
            print(plot_cameras(scene, os.path.join(args.out, f"{token}_cameras.png"), scale=args.mosaic_scale))
    return 0


if __name__ == "__main__":
    sys.exit(main())
