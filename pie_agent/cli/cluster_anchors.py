"""Cluster PIE's three command-specific anchor sets from training trajectories (see pie_agent.anchor_clustering).

    python -m pie_agent.cli.cluster_anchors --data-path $OPENSCENE_DATA_ROOT/navsim_logs/synthetic \
        --out anchors/pie_anchors_20.npz            # + anchors/pie_anchors_20.png
    python -m pie_agent.cli.cluster_anchors --cache-path $NAVSIM_EXP_ROOT/training_cache --out anchors.npz

Use it with ``agent.config.anchor_path=<out>``.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from typing import List, Optional

from pie_agent.anchor_clustering import (
    cluster_anchor_sets, plot_anchor_sets, save_anchor_sets, trajectories_from_cache, trajectories_from_loader,
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--data-path", help="folder of OpenScene log pickles (navsim_logs/<split>)")
    source.add_argument("--cache-path", help="feature cache holding the PIE target builder's files")
    parser.add_argument("--out", required=True, help="output .npz")
    parser.add_argument("--png", default=None, help="plot of the three sets (default: <out> with .png)")
    parser.add_argument("--k", type=int, default=20, help="anchors per set (paper: 20)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--num-poses", type=int, default=8)
    parser.add_argument("--frame-interval", type=int, default=1, help="scene start every n frames (with --data-path)")
    parser.add_argument("--max-scenes", type=int, default=None)
    parser.add_argument("--log-names", nargs="*", default=None, help="only these logs (e.g. the training logs)")
    parser.add_argument("--fill-small-groups", action="store_true",
                        help="complete a command group with < k trajectories from the all-trajectory centres")
    parser.add_argument("--no-progress", action="store_true")
    return parser


def main(argv: Optional[List[str]] = None) -> int:
    args = build_parser().parse_args(argv)
    if args.data_path is not None:
        from navsim_ext.compat import SceneFilter, SceneLoader, SensorConfig

        if not os.path.isdir(args.data_path):
            raise FileNotFoundError(f"--data-path {args.data_path} is not a folder")
        scene_filter = SceneFilter(num_history_frames=4, num_future_frames=args.num_poses,
                                   frame_interval=args.frame_interval, has_route=False,
                                   max_scenes=args.max_scenes, log_names=args.log_names)
        loader = SceneLoader(args.data_path, args.data_path, scene_filter,
                             sensor_config=SensorConfig.build_no_sensors())
        trajectories, labels = trajectories_from_loader(loader, args.num_poses, progress=not args.no_progress)
    else:
        trajectories, labels = trajectories_from_cache(args.cache_path)
    anchor_sets = cluster_anchor_sets(trajectories, labels, args.k, args.seed, args.fill_small_groups)
    out = save_anchor_sets(anchor_sets, args.out)
    png = args.png or os.path.splitext(out)[0] + ".png"
    plot_anchor_sets(anchor_sets, png, title=f"k-means k={args.k}, seed {args.seed}, {len(trajectories)} trajectories")
    counts = dict(zip(("left", "straight", "right", "all"), anchor_sets["counts"].tolist()))
    print(json.dumps({"anchors": out, "png": png, "trajectories_per_group": counts}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
