"""Which of the dense head's misses cost the pick? On a learning-bench work folder that bench/self_scoring.py has
scored, the scenes where the rule in the world of the *found* vehicles (their true boxes: ``found_true_rule``) picks a
candidate that really collides (NC < 1) and the rule with every true vehicle (``true_vehicles_rule``) does not: the
miss made the difference. Per such scene, the missed vehicle that comes closest to the colliding pick's path at the
same time (the metric cache's log future, 0.5 s poses), where it stood (ego frame), how fast it went, and the dense
head's nearest box to it at *any* confidence with that box's probability: is the vehicle unseen, or seen and not
believed?

Session 27's ad-hoc look at this found the second: a box within 2 m of the missed vehicle, at probability 0.3-0.5,
mostly on the ego lane's slow lead. This script makes that count a benchmark.

    python bench/costly_misses.py --work /work/learn29 --out bench/results/costly_misses.json
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any, Dict, List

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

MATCH_RADIUS = 2.0  # m: AgentDetection's (and self-scoring's) match radius
OFF_CENTRE_RADIUS = 5.0  # m: a box this close but outside the match radius is a localisation miss
EGO_LANE_HALF_WIDTH = 1.75  # m: a vehicle ahead with |y| below this stands in the ego's lane
POSE_STEP = 5  # metric-cache frames (0.1 s) between the candidates' poses (0.5 s)


def nearest_missed(cache, pick: np.ndarray, boxes: np.ndarray, logits: np.ndarray,
                   threshold: float) -> Dict[str, Any]:
    """One scene: ``pick`` (P, 3) ego-frame poses at 0.5 s, the dense head's ``boxes`` (M, 5) ego frame and
    ``logits`` (M,) -> the missed current vehicle closest to the pick's path at the same time (``closest_m``,
    ``at_s``), its frame-0 ``x``, ``y`` (ego frame), ``speed`` (m/s), ``in_ego_lane_ahead``, and the nearest box
    to it (``box_m``, ``box_probability``: any confidence); ``{"missed": 0}`` when PIE found every vehicle."""
    from bench.self_scoring import vehicle_agents, vehicles_in_ego_frame
    from navsim_ext.common.se2 import relative_to_absolute_poses
    from pie_agent.diagnostics import match_agents

    probability = 1.0 / (1.0 + np.exp(-np.asarray(logits, dtype=np.float64)))
    truth, velocity = vehicles_in_ego_frame(cache)
    confident = probability >= threshold
    _, matched = match_agents(boxes[confident, :2], np.ones(int(confident.sum())), truth[:, :2],
                              np.ones(len(truth), bool), MATCH_RADIUS)
    missed = np.setdiff1d(np.arange(len(truth)), matched)
    if not len(missed):
        return {"missed": 0}
    tracks = np.flatnonzero(cache.object_present[0] & vehicle_agents(cache))[missed]
    poses = relative_to_absolute_poses(cache.ego_state[:3], np.asarray(pick, dtype=np.float64))[:, :2]
    frames = POSE_STEP * np.arange(1, len(poses) + 1)
    frames = frames[frames < cache.object_corners.shape[0]]
    present = cache.object_present[frames][:, tracks]  # (P', V)
    centres = cache.object_corners[frames][:, tracks].mean(axis=2)  # (P', V, 2); NaN where absent
    gap = np.where(present, np.linalg.norm(centres - poses[:len(frames), None], axis=-1), np.inf)
    if not np.isfinite(gap).any():  # every missed track ends before the first pose
        return {"missed": int(len(missed)), "closest_m": None}
    when, which = np.unravel_index(np.argmin(gap), gap.shape)
    x, y = truth[missed[which], :2]
    nearest = int(np.argmin(np.linalg.norm(boxes[:, :2] - [x, y], axis=1))) if len(boxes) else None
    return {"missed": int(len(missed)), "closest_m": round(float(gap[when, which]), 2),
            "at_s": round(0.1 * float(frames[when]), 1), "x": round(float(x), 1), "y": round(float(y), 1),
            "speed": round(float(np.linalg.norm(velocity[missed[which]])), 2),
            "in_ego_lane_ahead": bool(x > 0.0 and abs(y) < EGO_LANE_HALF_WIDTH),
            "box_m": None if nearest is None else round(float(np.linalg.norm(boxes[nearest, :2] - [x, y])), 2),
            "box_probability": None if nearest is None else round(float(probability[nearest]), 3)}


def summary(rows: List[Dict[str, Any]], threshold: float) -> Dict[str, int]:
    """Counts over :func:`nearest_missed` rows: the vehicle seen but not believed (a box within the match radius
    below ``threshold``), seen and believed but not matched (a confident box within the radius that another vehicle
    took), off centre (the nearest box 2-5 m away: a localisation miss, e.g. a long vehicle seen from one end),
    unseen (no box within 5 m); in the ego lane ahead; slow (< 3 m/s)."""
    near = [r for r in rows if r.get("closest_m") is not None]
    distance = [np.inf if r["box_m"] is None else r["box_m"] for r in near]
    within = [r for r, d in zip(near, distance) if d <= MATCH_RADIUS]
    return {"scenes": len(rows), "with_a_missed_vehicle_near_the_path": len(near),
            "seen_not_believed": sum(r["box_probability"] < threshold for r in within),
            "believed_not_matched": sum(r["box_probability"] >= threshold for r in within),
            "off_centre": sum(MATCH_RADIUS < d <= OFF_CENTRE_RADIUS for d in distance),
            "unseen": sum(d > OFF_CENTRE_RADIUS for d in distance),
            "in_ego_lane_ahead": sum(r["in_ego_lane_ahead"] for r in near),
            "slower_than_3_mps": sum(r["speed"] < 3.0 for r in near)}


def evaluate(work: Path, threshold: float, tag: str = "") -> Dict[str, Any]:
    from bench.detection_visibility import load_perception
    from bench.reranker_ceilings import metric_cache_paths
    from bench.perception_files import HEADS
    from bench.self_scoring import picks, worlds_path
    from navsim_ext.pdm.cache import load_metric_cache
    from pie_agent.candidate_scorer import SUBSCORE_NAMES

    folder = work / "runs" / "candidates_t0"
    tokens, boxes, logits = load_perception(work, tag)
    n = len(tokens)  # self_scoring's perception covers every scored test scene
    path = worlds_path(work, "t0", "metric_cache_v2", HEADS["dense"], threshold, n, tag)
    if not path.is_file():
        raise SystemExit(f"{path.parent}: no dense-box worlds at threshold {threshold:g}{tag}: run "
                         f"bench/self_scoring.py --threshold {threshold:g} on {work} first")
    with np.load(path) as saved:
        worlds = {key[6:]: saved[key] for key in saved.files if key.startswith("world_")}
        scored_tokens = [str(t) for t in saved["tokens"]]
    with np.load(folder / "test_set.npz") as test:
        if [str(t) for t in test["tokens"]] != scored_tokens or tokens != scored_tokens:
            raise SystemExit(f"{path}: its tokens are not the test set's / perception's first {n}")
        scores, candidates = test["scores"], test["candidates"]
        collided = test["subscores"][..., SUBSCORE_NAMES.index("no_at_fault_collisions")] < 1.0  # (N, K)
    chosen = picks(worlds, scores, scores)
    rows_index = np.arange(n)
    found_hits = collided[rows_index, chosen["found_true_rule"]]
    true_hits = collided[rows_index, chosen["true_vehicles_rule"]]
    costly = np.flatnonzero(found_hits & ~true_hits)
    paths = metric_cache_paths(work, [scored_tokens[i] for i in costly])
    rows = []
    for i in costly:
        row = nearest_missed(load_metric_cache(paths[scored_tokens[i]]), candidates[i, chosen["found_true_rule"][i]],
                             boxes[i], logits[i], threshold)
        rows.append({"token": scored_tokens[i], **row})
    return {"benchmark": "costly_misses", "work": str(work), "threshold": threshold, "test_scenes": n,
            "found_true_rule_collides": int(found_hits.sum()), "true_vehicles_rule_collides": int(true_hits.sum()),
            "summary": summary(rows, threshold), "scenes": rows}


def main(argv: List[str] = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--work", required=True, help="a bench/learning.py work folder self_scoring.py has scored")
    parser.add_argument("--threshold", type=float, default=0.5, help="the self-scoring run's box threshold")
    parser.add_argument("--dense-decode-radius", type=float, default=None, metavar="M",
                        help="read the perception and worlds of bench/self_scoring.py --dense-decode-radius M")
    parser.add_argument("--out", default=str(ROOT / "bench" / "results" / "costly_misses.json"))
    args = parser.parse_args(argv)
    if not 0.0 < args.threshold < 1.0:
        raise SystemExit(f"--threshold {args.threshold} must be in (0, 1)")
    from bench.perception_files import decode_tag

    result = evaluate(Path(args.work), args.threshold, decode_tag(args.dense_decode_radius))
    Path(args.out).write_text(json.dumps(result, indent=1))
    print(json.dumps(result["summary"]), f"-> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
