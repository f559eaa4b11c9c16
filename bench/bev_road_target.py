"""Does a drivable check on the BEV target agree with the scorer's DAC? Transfuser's road class against the
scorer's drivable area (``PIEConfig.bev_road_target``), and PIE's predicted BEV, on a learning-bench work folder.

PIE's re-ranker calls a candidate off-road when its tracked path's footprint leaves the BEV head's drivable area
(road + centre line + vehicle, :data:`pie_agent.model.drivable_check.DRIVABLE_CLASSES`). The head can only learn the
target it is given. Here every test candidate's path, as the PDM scorer simulates it (LQR + bicycle, 40 states),
is checked against the ground-truth BEV target of each :data:`pie_agent.bev_semantic.ROAD_TARGETS` name (the scene's
map and current boxes, rasterised as the target builder does: four corners and centre of each state, as DAC
checks them) and, from the candidate step's features, against PIE's predicted BEV (``tracked_off_steps`` > 0: its
own simulation of the same path). Truths: ``raw``, the scorer's DAC of the path without the human filter, and
``scored``, the candidate's DAC in the scoring (after EPDMS's human filter: where the human leaves the drivable area
too, no candidate counts off). Per site of the synthetic world; recall = both / truth off, precision = both / flagged.

    python bench/bev_road_target.py --work /work/learn25 --out bench/results/bev_road_target.json
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any, Dict, List, Sequence

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def off_states(semantic: np.ndarray, corners: np.ndarray, ego_pose: Sequence[float], radius: float) -> np.ndarray:
    """(H, W) int BEV class map around the global ``ego_pose`` and (K, T, 5, 2) global footprint points -> (K,) int
    states with a point on a pixel that is not drivable (points outside the BEV frame are not held against a path,
    as in :func:`pie_agent.model.drivable_check.off_drivable_counts`)."""
    from pie_agent.bev_semantic import ego_to_pixel, global_to_ego
    from pie_agent.model.drivable_check import DRIVABLE_CLASSES

    k, t = corners.shape[:2]
    height, width = semantic.shape
    column, row = ego_to_pixel(global_to_ego(corners.reshape(-1, 2), ego_pose), semantic.shape, radius).T
    inside = (row >= 0) & (row < height) & (column >= 0) & (column < width)
    labels = np.zeros(len(row), dtype=np.int64)
    labels[inside] = semantic[row[inside], column[inside]]
    off = inside & ~np.isin(labels, DRIVABLE_CLASSES)
    return off.reshape(k, t, -1).any(axis=-1).sum(axis=-1)


def scene_checks(scene, cache, candidates: np.ndarray, radius: float, frame) -> Dict[str, np.ndarray]:
    """One scene: ``raw_dac`` (K,) the scorer's DAC without the human filter, and per road target name (K,) int
    off states of the scorer's simulated path on that ground-truth target."""
    from navsim_ext.pdm.config import PDMScorerConfig
    from navsim_ext.pdm.geometry import ego_corners
    from navsim_ext.pdm.scorer import pdm_score_batch
    from pie_agent.bev_semantic import ROAD_TARGETS, bev_semantic_map

    rows = pdm_score_batch(cache, candidates, config=PDMScorerConfig(human_penalty_filter=False))
    states = np.stack([row["simulated_states"] for row in rows])[:, 1:]  # (K, 40, 11): after the current state
    corners = ego_corners(states)  # (K, 40, 5, 2) global: four corners and the centre
    current = scene.frames[scene.scene_metadata.num_history_frames - 1]
    pose = np.asarray(current.ego_status.ego_pose, dtype=np.float64)
    out = {"raw_dac": np.array([row["drivable_area_compliance"] for row in rows], dtype=np.float64)}
    for name in ROAD_TARGETS:
        semantic = bev_semantic_map(scene.map_api, pose, current.annotations.boxes, current.annotations.names, frame,
                                    radius, name)
        out[name] = off_states(semantic, corners, pose, radius)
    return out


def evaluate(work: Path, label: str = "t0", radius: float = 64.0, frame=(128, 256)) -> Dict[str, Any]:
    from hydra.utils import instantiate
    from tqdm import tqdm

    from bench.self_scoring_analysis import off_road_agreement, scene_kinds, site_masks
    from navsim_ext.compat import SceneLoader
    from bench.reranker_ceilings import metric_cache_paths
    from navsim_ext.pdm.cache import load_metric_cache
    from pie_agent.bev_semantic import ROAD_TARGETS
    from pie_agent.candidate_scorer import SUBSCORE_NAMES, feature_layout
    from pie_agent.pipeline import split_filter

    path = work / "runs" / f"candidates_{label}" / "test_set.npz"
    if not path.is_file():
        raise SystemExit(f"{path} is missing: run bench/learning.py --candidate-oracle on {work} first")
    with np.load(path) as saved:
        test = {key: saved[key] for key in saved.files}
    layout = feature_layout(test["features"].shape[-1])
    if "tracked_off_steps" not in layout:
        raise SystemExit(f"{path}: its {len(layout)} re-ranker features have no tracked path (ego history needed)")
    tokens = [str(t) for t in test["tokens"]]
    caches = metric_cache_paths(work, tokens)
    world = work / "world"
    os.environ.setdefault("NUPLAN_MAPS_ROOT", str(world / "maps"))  # the synthetic world's own maps
    loader = SceneLoader(world / "navsim_logs" / "synthetic", world / "sensor_blobs" / "synthetic",
                         instantiate(split_filter(world, "test")))
    checks: Dict[str, List[np.ndarray]] = {}
    for i, token in enumerate(tqdm(tokens, desc="road targets", unit="scene")):
        scene = loader.get_scene_from_token(token)
        if scene.map_api is None:
            raise SystemExit(f"{token}: no map for {scene.scene_metadata.map_name} under $NUPLAN_MAPS_ROOT")
        for key, value in scene_checks(scene, load_metric_cache(caches[token]), test["candidates"][i], radius,
                                       frame).items():
            checks.setdefault(key, []).append(value)
    stacked = {key: np.stack(value) for key, value in checks.items()}
    truths = {"raw": np.nan_to_num(stacked["raw_dac"], nan=1.0) < 0.5,
              "scored": test["subscores"][..., SUBSCORE_NAMES.index("drivable_area_compliance")] < 0.5}
    flags = {f"target_{name}": stacked[name] > 0 for name in ROAD_TARGETS}
    flags["predicted"] = test["features"][..., layout.index("tracked_off_steps")] > 0
    groups = {"all": np.ones(len(tokens), bool), **site_masks(scene_kinds(work), tokens)}
    agreement = {truth: {group: {source: off_road_agreement(flag[mask], true[mask]) for source, flag in flags.items()}
                         for group, mask in groups.items()} for truth, true in truths.items()}
    return {"benchmark": "bev_road_target", "work": str(work), "label": label, "bev_radius": radius,
            "frame": list(frame), "test_scenes": len(tokens), "candidates": int(test["candidates"].shape[1]),
            "sources": list(flags), "agreement": agreement}


def main(argv: List[str] = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--work", required=True, help="a bench/learning.py work folder with --candidate-oracle sets")
    parser.add_argument("--label", default="t0", help="which candidate set (runs/candidates_<label>)")
    parser.add_argument("--bev-radius", type=float, default=64.0, help="the run's PIEConfig.bev_radius")
    parser.add_argument("--out", default=str(ROOT / "bench" / "results" / "bev_road_target.json"))
    args = parser.parse_args(argv)
    if args.bev_radius <= 0:
        parser.error(f"--bev-radius {args.bev_radius}: must be > 0")
    result = evaluate(Path(args.work), args.label, args.bev_radius)
    Path(args.out).write_text(json.dumps(result, indent=1))
    for truth, groups in result["agreement"].items():
        for group, rows in groups.items():
            print(f"{truth:6s} {group:20s} " + "  ".join(
                f"{source}: R {row['recall']} P {row['precision']} ({row['bev_off']} flagged / {row['true_off']})"
                for source, row in rows.items()))
    print(f"-> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
