"""Which vehicles does PIE's dense head miss? Recall of the test scenes' current vehicles by how many LiDAR returns
fall in their box, by distance and by site, on a learning-bench work folder that bench/self_scoring.py has read.

The dense vehicle head finds about 55 % of the validation vehicles at ~90 % precision, and as many on the training
logs (bench/results/learning_bev_radius64_perception_lidar2_2000steps.json): not overfitting. A wider, deeper head
trunk (``dense_head_channels=64``, ``dense_head_convs=2``) did not raise it, and the 3x3 peak window can merge at
most the 9 % of vehicles with another centre in a neighbouring 2 m cell. This script asks whether the missed
vehicles are the ones the LiDAR barely sees (occluded or far): per vehicle of the log's current frame (metric cache,
ego frame, :func:`bench.self_scoring.vehicles_in_ego_frame`) the number of the current sweep's returns inside its
box footprint between :data:`Z_RANGE`, and whether one of PIE's confident boxes (``perception.npz`` of the scored
test set, sigmoid >= ``--threshold``) matches it (:func:`pie_agent.diagnostics.match_agents`, 2 m).

    python bench/detection_visibility.py --work /work/learn25 --out bench/results/detection_visibility.json
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any, Dict, List, Sequence

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

Z_RANGE = (0.3, 3.0)  # m above the road plane (z = 0 in the ego frame): body returns, not the ground under a box
RETURN_BINS = (0, 1, 10, 50, 200)  # bin edges of the returns per box: 0, 1-9, 10-49, 50-199, >= 200
DISTANCE_BINS = (0.0, 16.0, 32.0, 48.0, 64.0)  # m from the ego rear axle
AREA_BINS = (0.0, 9.0, 12.0)  # m^2 of the footprint: cars, large cars and vans, trucks and buses
NEIGHBOUR_BINS = (0.0, 3.0, 5.0, 8.0)  # m to the nearest other vehicle: side by side in adjacent lanes is ~3.5 m
UNMATCHED_BINS = (2.0, 3.0, 4.0, 6.0)  # m from a missed vehicle's centre to the nearest box that matched nothing


def returns_in_boxes(points: np.ndarray, boxes: np.ndarray, z_range: Sequence[float] = Z_RANGE) -> np.ndarray:
    """(N, >=3) ego-frame LiDAR points and (V, 5) boxes [x, y, heading, length, width] -> (V,) int returns inside
    each box footprint with z in ``z_range``."""
    points = np.asarray(points, dtype=np.float64)
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 5)
    points = points[(points[:, 2] >= z_range[0]) & (points[:, 2] <= z_range[1]), :2]
    d = points[None, :, :] - boxes[:, None, :2]  # (V, N, 2)
    c, s = np.cos(boxes[:, 2:3]), np.sin(boxes[:, 2:3])
    along, across = c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]
    inside = (np.abs(along) <= boxes[:, 3:4] / 2) & (np.abs(across) <= boxes[:, 4:5] / 2)
    return inside.sum(axis=1)


def recall_by(values: np.ndarray, found: np.ndarray, edges: Sequence[float], unit: str = "") -> Dict[str, Any]:
    """(V,) values and (V,) bool found -> ``{bin label: {"vehicles", "found", "recall"}}`` over ``edges`` (the last
    bin open)."""
    values, found = np.asarray(values, dtype=np.float64), np.asarray(found, dtype=bool)
    out = {}
    for i, low in enumerate(edges):
        high = edges[i + 1] if i + 1 < len(edges) else np.inf
        mask = (values >= low) & ((values < high) | (high == np.inf))  # the open last bin holds inf too
        label = f"{low:g}-{high:g}{unit}" if np.isfinite(high) else f">={low:g}{unit}"
        out[label] = {"vehicles": int(mask.sum()), "found": int(found[mask].sum()),
                      "recall": round(float(found[mask].mean()), 3) if mask.any() else None}
    return out


def load_perception(work: Path, tag: str = ""):
    """(tokens, (S, K, 5) dense boxes, (S, K) logits) of ``perception<tag>.npz`` in the test set's candidate folder
    (``tag``: :func:`bench.perception_files.decode_tag` of another dense decode)."""
    path = work / "runs" / "candidates_t0" / f"perception{tag}.npz"
    if not path.is_file():
        from bench.perception_files import tag_options

        hint = tag_options(tag)
        raise SystemExit(f"{path} is missing: run bench/self_scoring.py{hint} on {work} first (it writes it)")
    with np.load(path) as saved:
        return [str(t) for t in saved["tokens"]], saved["dense_agent_states"], saved["dense_agent_labels"]


def lidar_loader(work: Path, split: str = "test"):
    """A scene loader over one split of the work folder's world that reads only the LiDAR point clouds."""
    from hydra.utils import instantiate

    from navsim_ext.common.sensors import SensorConfig
    from navsim_ext.compat import SceneLoader
    from pie_agent.pipeline import split_filter

    world = work / "world"
    return SceneLoader(world / "navsim_logs" / "synthetic", world / "sensor_blobs" / "synthetic",
                       instantiate(split_filter(world, split)),
                       sensor_config=SensorConfig(**{**vars(SensorConfig.build_no_sensors()), "lidar_pc": True}))


def scene_rows(work: Path, threshold: float, tag: str = "") -> Dict[str, np.ndarray]:
    """Per current-frame vehicle of every scored test scene: ``returns``, ``distance``, footprint ``area`` (m^2),
    ``found``, ``token`` and, for a missed one, ``unmatched_box_m``: how far the nearest confident box that matched
    no vehicle lies from its centre (inf: found, or no such box) - a box beside the vehicle is a localisation miss -
    and ``neighbour_m``, the distance to the nearest other true vehicle's centre (inf: none)."""
    from tqdm import tqdm

    from bench.reranker_ceilings import metric_cache_paths
    from bench.self_scoring import vehicles_in_ego_frame
    from navsim_ext.pdm.cache import load_metric_cache
    from pie_agent.diagnostics import match_agents

    tokens, states, logits = load_perception(work, tag)
    caches = metric_cache_paths(work, tokens)
    loader = lidar_loader(work)
    rows: Dict[str, List] = {"returns": [], "distance": [], "area": [], "found": [], "token": [],
                             "unmatched_box_m": [], "neighbour_m": []}
    for i, token in enumerate(tqdm(tokens, desc="visibility", unit="scene")):
        truth, _ = vehicles_in_ego_frame(load_metric_cache(caches[token]))
        lidar = loader.get_agent_input_from_token(token).lidars[-1].lidar_pc
        if lidar is None:
            raise SystemExit(f"{token}: the current frame has no lidar_pc")
        probability = 1.0 / (1.0 + np.exp(-logits[i]))
        used, matched = match_agents(states[i][:, :2], probability, truth[:, :2], np.ones(len(truth), bool),
                                     threshold=threshold)
        found = np.zeros(len(truth), bool)
        found[matched] = True
        free = np.setdiff1d(np.flatnonzero(probability >= threshold), used)  # confident boxes matched to no vehicle
        gap = np.linalg.norm(truth[:, None, :2] - states[i][None, free, :2], axis=-1)  # (V, free)
        rows["unmatched_box_m"] += np.where(found, np.inf, gap.min(axis=1) if len(free) else np.inf).tolist()
        apart = np.linalg.norm(truth[:, None, :2] - truth[None, :, :2], axis=-1) + np.diag(np.full(len(truth), np.inf))
        rows["neighbour_m"] += (apart.min(axis=1) if len(truth) > 1 else np.full(len(truth), np.inf)).tolist()
        rows["returns"] += returns_in_boxes(np.asarray(lidar).T[:, :3], truth).tolist()
        rows["distance"] += np.linalg.norm(truth[:, :2], axis=1).tolist()
        rows["area"] += (truth[:, 3] * truth[:, 4]).tolist()
        rows["found"] += found.tolist()
        rows["token"] += [token] * len(truth)
    return {key: np.asarray(value) for key, value in rows.items()}


def unmatched_counts(gaps: np.ndarray) -> Dict[str, int]:
    """Missed vehicles by the distance to the nearest confident box that matched nothing (``unmatched_box_m``):
    ``missed``, ``no_free_box`` and one count per :data:`UNMATCHED_BINS` bin (the last open)."""
    gaps = np.asarray(gaps, dtype=np.float64)
    out = {"missed": int(len(gaps)), "no_free_box": int(np.isinf(gaps).sum())}
    edges = (0.0,) + UNMATCHED_BINS
    for i, low in enumerate(edges):
        high = edges[i + 1] if i + 1 < len(edges) else np.inf
        label = f"{low:g}-{high:g} m" if np.isfinite(high) else f">={low:g} m"
        out[label] = int(((gaps >= low) & (gaps < high)).sum())
    return out


def near_clear_misses(rows: Dict[str, np.ndarray]) -> Dict[str, int]:
    """token -> how many vehicles nearer than 32 m with 10 returns or more PIE missed there (tokens with any)."""
    missed = (rows["distance"] < 32.0) & (rows["returns"] >= 10) & ~rows["found"].astype(bool)
    tokens, counts = np.unique(rows["token"][missed], return_counts=True)
    return {str(t): int(c) for t, c in zip(tokens, counts)}


def miss_pictures(work: Path, rows: Dict[str, np.ndarray], count: int, folder: Path, threshold: float,
                  tag: str = "", radius: float = 40.0) -> List[str]:
    """PNGs of the ``count`` test scenes with the most near, well-seen misses: the current sweep's returns above
    0.2 m (what PIE's LiDAR histogram keeps) coloured by height, the true vehicles (green: found, red: missed; their
    returns between :data:`Z_RANGE` written beside them) and PIE's confident dense boxes (dashed)."""
    from matplotlib import pyplot as plt
    from matplotlib.patches import Polygon

    from bench.reranker_ceilings import metric_cache_paths
    from bench.self_scoring import vehicles_in_ego_frame
    from navsim_ext.pdm.cache import load_metric_cache
    from navsim_ext.visualization.bev import box_polygon, to_plot
    from pie_agent.plotting import draw_predicted_agents

    worst = sorted(near_clear_misses(rows).items(), key=lambda item: (-item[1], item[0]))[:count]
    if not worst:
        return []
    tokens, states, logits = load_perception(work, tag)
    caches, loader = metric_cache_paths(work, [t for t, _ in worst]), lidar_loader(work)
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for token, misses in worst:
        points = np.asarray(loader.get_agent_input_from_token(token).lidars[-1].lidar_pc).T[:, :3]
        points = points[(points[:, 2] > 0.2) & (np.abs(points[:, :2]) < radius).all(axis=1)]
        mask = rows["token"] == token
        truth, _ = vehicles_in_ego_frame(load_metric_cache(caches[token]))
        fig, ax = plt.subplots(figsize=(9, 9))
        xy = to_plot(points[:, :2])
        shown = ax.scatter(xy[:, 0], xy[:, 1], c=np.clip(points[:, 2], 0.0, 4.0), s=0.6, cmap="viridis", zorder=2)
        fig.colorbar(shown, ax=ax, fraction=0.04, label="return height (m)")
        for box, found, returns in zip(truth, rows["found"][mask], rows["returns"][mask]):
            colour = "#2ca02c" if found else "#d62728"
            ax.add_patch(Polygon(to_plot(box_polygon(*box[:5])), closed=True, fill=False, edgecolor=colour, lw=1.6,
                                 zorder=5))
            ax.text(*to_plot(box[:2] + 1.5), str(int(returns)), color=colour, fontsize=7, zorder=6, clip_on=True)
        index = tokens.index(token)
        draw_predicted_agents(ax, {"dense_agent_states": states[index], "dense_agent_labels": logits[index]},
                              threshold=threshold, prefix="dense_", colour="#17becf", label="PIE dense head")
        ax.add_patch(Polygon(to_plot(box_polygon(1.5, 0.0, 0.0, 4.9, 2.0)), closed=True, color="black", zorder=4))
        ax.set_xlim(-radius, radius)
        ax.set_ylim(-radius, radius)
        ax.set_aspect("equal")
        ax.set_title(f"{token}: {misses} vehicle(s) within 32 m with >= 10 returns missed\n"
                     f"true vehicles: green found, red missed (number: returns {Z_RANGE[0]:g}-{Z_RANGE[1]:g} m)",
                     fontsize=9)
        path = folder / f"{token}.png"
        fig.savefig(path, dpi=100, bbox_inches="tight")
        plt.close(fig)
        written.append(str(path))
    return written


def main(argv: List[str] = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--work", required=True, help="a bench/learning.py work folder self_scoring.py has read")
    parser.add_argument("--threshold", type=float, default=0.5, help="sigmoid(logit) of a box PIE believes in")
    parser.add_argument("--pictures", type=int, default=0,
                        help="PNGs of the N test scenes with the most near, well-seen misses (<work>/detection_misses/)")
    parser.add_argument("--dense-decode-radius", type=float, default=None, metavar="M",
                        help="read the perception bench/self_scoring.py --dense-decode-radius M wrote")
    parser.add_argument("--out", default=str(ROOT / "bench" / "results" / "detection_visibility.json"))
    args = parser.parse_args(argv)
    if args.pictures < 0:
        raise SystemExit(f"--pictures {args.pictures} must be >= 0")
    from bench.perception_files import decode_tag
    from bench.self_scoring_analysis import scene_kinds, site_masks

    work = Path(args.work)
    tag = decode_tag(args.dense_decode_radius)
    rows = scene_rows(work, args.threshold, tag)
    inside = rows["distance"] < DISTANCE_BINS[-1]  # the BEV square's inscribed circle: where the head can see
    clear = (rows["distance"] < 32.0) & (rows["returns"] >= 10)  # near and well seen: nothing hides these
    found = rows["found"].astype(bool)
    by_site = {site: recall_by(rows["returns"][inside & mask], rows["found"][inside & mask], (0, 1, 10))
               for site, mask in site_masks(scene_kinds(work), list(rows["token"])).items()}
    result = {"benchmark": "detection_visibility", "work": str(work), "threshold": args.threshold,
              "dense_decode_radius_m": args.dense_decode_radius, "z_range_m": list(Z_RANGE), "vehicles": int(inside.sum()),
              "recall": round(float(rows["found"][inside].mean()), 3) if inside.any() else None,
              "by_returns": recall_by(rows["returns"][inside], rows["found"][inside], RETURN_BINS),
              "by_distance": recall_by(rows["distance"], rows["found"], DISTANCE_BINS, " m"),
              "by_distance_with_10_returns_or_more": recall_by(rows["distance"][rows["returns"] >= 10],
                                                               rows["found"][rows["returns"] >= 10], DISTANCE_BINS,
                                                               " m"),
              "by_footprint_within_32m_with_10_returns_or_more": recall_by(rows["area"][clear], rows["found"][clear],
                                                                           AREA_BINS, " m2"),
              "by_site_and_returns": by_site,
              "near_clear_misses_by_unmatched_box": unmatched_counts(rows["unmatched_box_m"][clear & ~found]),
              "near_clear_by_neighbour": recall_by(rows["neighbour_m"][clear], found[clear], NEIGHBOUR_BINS, " m"),
              "pictures": miss_pictures(work, rows, args.pictures, work / f"detection_misses{tag}", args.threshold,
                                        tag)}
    Path(args.out).write_text(json.dumps(result, indent=1))
    print(json.dumps({k: result[k] for k in ("vehicles", "recall", "by_returns", "by_distance")}, indent=1))
    print(f"-> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
