"""How wrong are the velocities of the vehicles PIE finds? On a learning-bench work folder that bench/self_scoring.py
has read, every test scene's dense-head boxes of sigmoid >= ``--threshold`` are matched to the log's vehicles
(:func:`pie_agent.diagnostics.match_agents`: Hungarian, centres within 2 m) and each matched pair's velocity error
|v_PIE - v_true| (m/s, ego frame; the truth from the log's first 0.1 s) is reported for the network's velocities
(``perception.npz``) and, with ``--lidar-velocity-search M``, for the same boxes at the velocities measured from the
two LiDAR sweeps (``perception_lvM.npz``: :mod:`pie_agent.lidar_box_velocity`; ``--lidar-velocity-refine N`` also
those refined on the frame N back, ``perception_lvM_fN.npz``), split by the vehicle's true speed,
its distance, and whether it is a route lead (the vehicle the self-scoring rule brakes).

The speed bias (|v_PIE| - |v_true|) per speed band shows a regression to the mean: stopped vehicles read as moving,
fast ones as slower.

    python bench/velocity_error.py --work /work/learn29 --threshold 0.3 --lidar-velocity-search 5 \\
        --out bench/results/velocity_error_height_bands.json
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any, Dict, List, Optional

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SPEED_BANDS = ((0.0, 1.0), (1.0, 5.0), (5.0, 10.0), (10.0, float("inf")))  # m/s, true speed
DISTANCE_BANDS = ((0.0, 20.0), (20.0, 40.0), (40.0, float("inf")))  # m from the ego
SOURCES = {"network": "", "lidar": None}  # velocity source -> perception file tag (lidar: set by the option)


def matched_rows(work: Path, threshold: float, tags: Dict[str, str]) -> Dict[str, np.ndarray]:
    """Per matched (box, vehicle) pair of the test scenes: ``true`` (V, 2) velocities, ``speed`` (V,), ``distance``
    (V,), ``lead`` (V,) bool and, per source in ``tags`` (name -> perception file tag), its (V, 2) velocities."""
    from bench.forecast_worlds import route_leads
    from bench.reranker_ceilings import metric_cache_paths
    from bench.perception_files import detections, same_box_velocities, tag_options
    from bench.self_scoring import vehicle_agents, vehicles_in_ego_frame
    from navsim_ext.pdm.cache import load_metric_cache
    from pie_agent.diagnostics import match_agents

    folder = work / "runs" / "candidates_t0"
    for tag in tags.values():
        if not (folder / f"perception{tag}.npz").is_file():
            raise SystemExit(f"{folder / f'perception{tag}.npz'} is missing: run bench/self_scoring.py --work {work}"
                             f"{tag_options(tag)} first")
    with np.load(folder / f"perception{next(iter(tags.values()))}.npz") as saved:
        first = {key: saved[key] for key in saved.files}
    if "dense_agent_states" not in first:
        raise SystemExit(f"{folder / 'perception.npz'}: no dense head boxes (dense_agent_head=false?)")
    velocities = {name: same_box_velocities(folder / f"perception{tag}.npz", first) for name, tag in tags.items()}
    tokens = [str(t) for t in first["tokens"]]
    paths = metric_cache_paths(work, tokens, ("metric_cache_v2",))
    rows: Dict[str, List] = {key: [] for key in ("true", "speed", "distance", "lead", *tags)}
    for i, token in enumerate(tokens):
        cache = load_metric_cache(paths[token])
        truth, velocity = vehicles_in_ego_frame(cache)
        leads = route_leads(cache)[cache.object_present[0] & vehicle_agents(cache)]
        boxes, _ = detections(first, i, "dense_", threshold)
        if not len(boxes) or not len(truth):
            continue
        found, matched = match_agents(boxes[:, :2], np.ones(len(boxes)), truth[:, :2], np.ones(len(truth), bool))
        rows["true"].append(velocity[matched])
        rows["speed"].append(np.linalg.norm(velocity[matched], axis=1))
        rows["distance"].append(np.linalg.norm(truth[matched, :2], axis=1))
        rows["lead"].append(leads[matched])
        for name in tags:
            rows[name].append(detections(dict(first, dense_agent_velocities=velocities[name]), i, "dense_",
                                         threshold)[1][found])
    if not rows["true"]:
        raise SystemExit(f"{work}: no box matched a vehicle at threshold {threshold:g}")
    return {key: np.concatenate(value) for key, value in rows.items()}


def error_summary(rows: Dict[str, np.ndarray], sources) -> Dict[str, Any]:
    """Per group (all, route leads, speed and distance bands): count and, per source, the mean / median error (m/s),
    the share above 3 m/s, and the speed bias (mean |v| - |v_true|)."""
    groups = {"all": np.ones(len(rows["speed"]), bool), "route_leads": rows["lead"].astype(bool)}
    groups.update({f"speed_{lo:g}_{hi:g}": (rows["speed"] >= lo) & (rows["speed"] < hi) for lo, hi in SPEED_BANDS})
    groups.update({f"distance_{lo:g}_{hi:g}": (rows["distance"] >= lo) & (rows["distance"] < hi)
                   for lo, hi in DISTANCE_BANDS})
    out = {}
    for group, chosen in groups.items():
        entry: Dict[str, Any] = {"vehicles": int(chosen.sum())}
        for name in sources:
            if not chosen.any():
                entry[name] = None
                continue
            error = np.linalg.norm(rows[name][chosen] - rows["true"][chosen], axis=1)
            bias = np.linalg.norm(rows[name][chosen], axis=1) - rows["speed"][chosen]
            entry[name] = {"mean_error": round(float(error.mean()), 3), "median_error": round(float(np.median(error)), 3),
                           "above_3": round(float((error > 3.0).mean()), 3), "speed_bias": round(float(bias.mean()), 3)}
        out[group] = entry
    return out


def evaluate(work: Path, threshold: float, lidar_search: Optional[float], refine: int = 0) -> Dict[str, Any]:
    from bench.perception_files import decode_tag

    tags = {"network": ""}
    if lidar_search is not None:
        tags["lidar"] = decode_tag(None, lidar_search)
    if refine:
        tags[f"lidar_refined_{refine}"] = decode_tag(None, lidar_search, refine)
    rows = matched_rows(work, threshold, tags)
    return {"benchmark": "velocity_error", "work": str(work), "threshold": threshold,
            "dense_velocity_lidar_search_m": lidar_search, "dense_velocity_lidar_refine_frames_back": refine,
            "matched_vehicles": int(len(rows["speed"])),
            "groups": error_summary(rows, tuple(tags))}


def main(argv: List[str] = None) -> int:
    from bench.perception_files import check_perception_arguments, perception_arguments

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--work", required=True, help="a bench/learning.py work folder self_scoring.py has read")
    perception_arguments(parser)
    parser.add_argument("--out", default=str(ROOT / "bench" / "results" / "velocity_error.json"))
    args = parser.parse_args(argv)
    check_perception_arguments(args)
    result = evaluate(Path(args.work), args.threshold, args.lidar_velocity_search, args.lidar_velocity_refine)
    for group, entry in result["groups"].items():
        parts = [f"{name} {value['mean_error']:.2f} (bias {value['speed_bias']:+.2f})"
                 for name, value in entry.items() if isinstance(value, dict)]
        print(f"{group:18s} {entry['vehicles']:5d}  " + "  ".join(parts))
    Path(args.out).write_text(json.dumps(result, indent=1))
    print(f"-> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
