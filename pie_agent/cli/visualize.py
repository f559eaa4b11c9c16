"""Picture PIE's prediction for scene tokens: BEV with map, agents, predicted boxes and velocity arrows, the
selected anchor set, the 20 candidates (shaded by score; with ``--collision-veto`` the vetoed ones dashed red), the
chosen trajectory and the ground truth, plus the stitched camera strip (the paper's Fig. 5-6 in spirit). One PNG
per token.

    python -m pie_agent.cli.visualize --data-path $OPENSCENE_DATA_ROOT/navsim_logs/synthetic \
        --sensor-path $OPENSCENE_DATA_ROOT/sensor_blobs/synthetic --maps-root $NUPLAN_MAPS_ROOT \
        --checkpoint exp/pie/checkpoints/last.ckpt --num-tokens 4 --out-dir pictures/

The PIEConfig comes from ``--config`` (YAML), else from the checkpoint (saved by PIE's training callback),
else from ``--preset``.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from typing import Any, Dict, List, Optional


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data-path", required=True, help="folder of OpenScene log pickles (navsim_logs/<split>)")
    parser.add_argument("--sensor-path", required=True, help="sensor_blobs/<split>")
    parser.add_argument("--maps-root", default=None, help="sets NUPLAN_MAPS_ROOT (map of the BEV)")
    parser.add_argument("--token", action="append", default=None, help="scene token (repeatable)")
    parser.add_argument("--num-tokens", type=int, default=1, help="without --token: the first n scenes")
    parser.add_argument("--checkpoint", default=None, help="Lightning checkpoint or state dict (default: untrained)")
    parser.add_argument("--config", default=None, help="PIEConfig YAML")
    parser.add_argument("--preset", default="small", help="PIEConfig preset when neither --config nor a stored one")
    parser.add_argument("--anchors", default=None, help="anchor .npz (overrides the config's anchor_path)")
    parser.add_argument("--collision-veto", action="store_true",
                        help="pick with PIEConfig.collision_veto (needs the dense head) and draw the vetoed candidates")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--out-dir", default="pie_pictures")
    return parser


def choose_config(args: argparse.Namespace) -> Dict[str, Any]:
    """PIEConfig mapping from --config, the checkpoint's stored config, or --preset."""
    from pie_agent.agent import stored_config
    from pie_agent.config import PIEConfig

    if args.config is not None:
        values = PIEConfig.from_yaml(args.config).to_dict()
    else:
        values = {"preset": args.preset}
        if args.checkpoint is not None and os.path.isfile(args.checkpoint):
            values = stored_config(args.checkpoint) or values
    if args.anchors is not None:
        values["anchor_path"] = args.anchors
    if getattr(args, "collision_veto", False):  # pie-navsim-fit-scorer builds its config here too, without it
        values["collision_veto"] = True
    return values


def main(argv: Optional[List[str]] = None) -> int:
    args = build_parser().parse_args(argv)
    if args.maps_root is not None:
        os.environ["NUPLAN_MAPS_ROOT"] = args.maps_root
        from navsim_ext.common.map_api import clear_map_cache

        clear_map_cache()
    from navsim_ext.compat import SceneFilter, SceneLoader
    from pie_agent.agent import PIEAgent
    from pie_agent.plotting import plot_pie_prediction

    agent = PIEAgent(config=choose_config(args), checkpoint_path=args.checkpoint, device=args.device)
    if args.checkpoint is not None:
        agent.initialize()
    else:
        agent.eval()
    scene_filter = SceneFilter(num_history_frames=4, num_future_frames=agent.config.num_poses, frame_interval=1,
                               has_route=False, tokens=args.token)
    loader = SceneLoader(args.data_path, args.sensor_path, scene_filter, sensor_config=agent.get_sensor_config())
    tokens = args.token or loader.tokens[: args.num_tokens]
    missing = [t for t in tokens if t not in loader.tokens]
    if missing:
        raise ValueError(f"token(s) {missing} are not scenes of {args.data_path}")
    written = []
    for token in tokens:
        scene = loader.get_scene_from_token(token)
        predictions = agent.predict(scene.get_agent_input())
        written.append(plot_pie_prediction(scene, predictions, os.path.join(args.out_dir, f"{token}.png"),
                                           ground_radius=agent.config.bev_radius))
    print(json.dumps({"pictures": written}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
