"""What would PIE's candidate re-ranker gain from perfect perception? Privileged probes on an existing
``bench/learning.py --candidate-oracle`` work folder, no rescoring of the agents.

The re-ranker (:mod:`pie_agent.candidate_scorer`) reads PIE's own predictions. This script gives it, instead or
in addition, columns that only the metric cache knows, and measures the pick on the test scenes (mean EPDMS of the
chosen candidate, the scored values of the learning bench). It is a diagnosis of where the missing points are,
not a planner: every column here is privileged.

- **Self-scoring worlds** (no fit): each candidate scored by our PDM scorer in a copy of the scene whose objects
  are the *current* ones (frame 0 of the cache) moved at constant velocity (``cv``; from the first 0.1 s of each
  track), braking from it at 3 m/s^2 (``brake``) or standing still (``static``), red lights frozen, the true map, no
  human filter; the pick is the best candidate of that world, or of the mean / minimum over the three (ties: the
  head's score) - perfect perception, no prediction of the other agents beyond these hypotheses.
- **Privileged columns in the fit** (3 seeds, the default fit of the learning bench otherwise): the sub-scores and
  EPDMS of the cv and static worlds, or of all three (``worlds3``): all of them, the object-based NC and TTC only,
  the map-based DAC, DDC, LK, TLC and EP only, DAC or EP alone; and drivable-area compliance on the true map
  judged along the candidate's own poses (``raw``), along the path the scorer's LQR + bicycle simulation drives
  (``tracked``; what :mod:`pie_agent.tracked_path` reads on the predicted BEV), and along that path but only where
  PIE's BEV frame reaches (``tracked_in_frame``: x in [0, bev_radius) ahead, the rest counted as on the road).

    python bench/reranker_ceilings.py --work /work/learn16 --label t0

Prints a table and writes ``bench/results/reranker_ceilings.json``.
"""
from __future__ import annotations

import argparse
import copy
import platform
import sys
import time
from pathlib import Path
from typing import Any, Dict, List, Optional

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

WORLD_KEYS = ("no_at_fault_collisions", "drivable_area_compliance", "driving_direction_compliance",
              "traffic_light_compliance", "ego_progress", "time_to_collision_within_bound", "lane_keeping",
              "history_comfort", "pdm_score")
OBJECTS, MAP = (0, 5), (1, 2, 6, 3, 4)  # indices into WORLD_KEYS: NC, TTC / DAC, DDC, LK, TLC, EP
BRAKE = 3.0  # m/s^2: the "brake" world's deceleration of every moving object (a firm, not an emergency, stop)
COLUMN_VARIANTS: Dict[str, Any] = {  # name -> what is appended to the re-ranker's own features
    "default": None,
    "+worlds_all": ("worlds", tuple(range(len(WORLD_KEYS)))),
    "+worlds_objects_nc_ttc": ("worlds", OBJECTS),
    "+worlds3_all": ("worlds3", tuple(range(len(WORLD_KEYS)))),
    "+worlds3_objects_nc_ttc": ("worlds3", OBJECTS),
    "+worlds_map_dac_ddc_lk_tlc_ep": ("worlds", MAP),
    "+cv_world_dac": ("cv", (1,)),
    "+cv_world_ep": ("cv", (4,)),
    "+true_map_dac_raw_poses": ("dac", ("raw",)),
    "+true_map_dac_tracked": ("dac", ("tracked",)),
    "+true_map_dac_tracked_in_frame": ("dac", ("tracked_in_frame",)),
}


WORLDS = {"cv": None, "brake": BRAKE, "static": 0.0}  # name -> deceleration (m/s^2; None: constant velocity)


def frozen_world(cache, deceleration: Optional[float]):
    """A copy of ``cache`` whose future holds only the objects of frame 0, each moving along its current velocity
    (from its first 0.1 s) and slowing at ``deceleration`` to a stop (None: never; 0.0 stands for not moving at
    all), with the red lights of frame 0, scored without the human filter."""
    world = copy.copy(cache)
    present0, corners0 = cache.object_present[0], cache.object_corners[0]
    velocity = np.zeros((len(present0), 2))
    both = present0 & cache.object_present[1]
    if deceleration != 0.0:
        velocity[both] = (cache.object_corners[1][both].mean(axis=1) - corners0[both].mean(axis=1)) / 0.1
    times = np.arange(cache.num_frames) * 0.1
    speed = np.linalg.norm(velocity, axis=-1)  # (K,)
    if deceleration:  # distance travelled: v t - a t^2 / 2 until standstill at t = v / a
        stop = speed / deceleration
        held = np.minimum(times[:, None], stop[None])  # (T, K)
        distance = speed[None] * held - 0.5 * deceleration * held ** 2
        direction = np.divide(velocity, speed[:, None], out=np.zeros_like(velocity), where=speed[:, None] > 0)
        shift = distance[..., None] * direction[None]  # (T, K, 2)
    else:
        shift = velocity[None] * times[:, None, None]
    moved = corners0[None] + shift[:, :, None, :]
    world.object_corners = np.where(present0[None, :, None, None], moved, np.nan)
    world.object_present = np.repeat(present0[None], cache.num_frames, axis=0)
    world.red_light_active = np.repeat(cache.red_light_active[:1], cache.num_frames, axis=0)
    world.scene_type, world._derived = 1, {}
    return world


def scene_columns(cache, candidates: np.ndarray, bev_radius: float) -> Dict[str, np.ndarray]:
    """One scene's privileged columns: one (K, 9) row block per world of :data:`WORLDS` and ``dac`` (K, 3) raw /
    tracked / tracked-in-frame compliance on the true map."""
    import shapely

    from navsim_ext.common.se2 import relative_to_absolute_poses
    from navsim_ext.pdm.context import CARPARK_AREA, DRIVABLE_AREA, INTERSECTION, ROADBLOCK
    from navsim_ext.pdm.geometry import ego_corners
    from navsim_ext.pdm.scorer import pdm_score_batch

    out = {}
    for name, deceleration in WORLDS.items():
        rows = pdm_score_batch(frozen_world(cache, deceleration), candidates)
        out[name] = np.array([[np.nan if row[key] is None else row[key] for key in WORLD_KEYS] for row in rows],
                             dtype=np.float64)
    tracked = np.stack([row["simulated_states"] for row in rows])  # (K, 41, 11) global; objects do not steer
    drivable = shapely.union_all([polygon for polygon, kind in zip(cache.map_polygons, cache.map_types)
                                  if kind in (ROADBLOCK, INTERSECTION, DRIVABLE_AREA, CARPARK_AREA)])
    shapely.prepare(drivable)
    raw = relative_to_absolute_poses(cache.ego_state[:3], candidates.reshape(-1, 3)).reshape(candidates.shape)

    def inside(poses):  # (..., >= 3) rear-axle poses or states -> their four box corners and which lie on the map
        corners = ego_corners(poses)[..., :4, :]
        return corners, shapely.contains_xy(drivable, corners[..., 0], corners[..., 1])

    _, raw_in = inside(raw)
    corners, tracked_in = inside(tracked)
    x0, y0, h0 = cache.ego_state[:3]
    ahead = np.cos(h0) * (corners[..., 0] - x0) + np.sin(h0) * (corners[..., 1] - y0)  # metres ahead of t0's axle
    in_frame = tracked_in | (ahead < 0.0) | (ahead >= bev_radius)
    k = len(candidates)
    out["dac"] = np.stack([raw_in.reshape(k, -1).all(1), tracked_in.reshape(k, -1).all(1),
                           in_frame.reshape(k, -1).all(1)], axis=1).astype(np.float64)
    return out


def privileged_sets(work: Path, sets: Dict[str, Dict[str, np.ndarray]], bev_radius: float) -> Dict[str, Dict]:
    from tqdm import tqdm

    from navsim_ext.pdm.cache import load_metric_cache

    paths = {}
    for root in ("metric_cache_v2", "metric_cache_scorer_train_v2"):
        paths.update({p.parent.name: p for p in (work / "runs" / root).glob("*/*/*/metric_cache.pkl")})
    out = {}
    for split in ("train", "test"):
        tokens = [str(t) for t in sets[split]["tokens"]]
        missing = [t for t in tokens if t not in paths]
        if missing:
            raise SystemExit(f"{work}/runs: no metric cache for {len(missing)} {split} tokens, e.g. {missing[0]}")
        parts = [scene_columns(load_metric_cache(paths[t]), sets[split]["candidates"][i], bev_radius)
                 for i, t in enumerate(tqdm(tokens, desc=f"privileged {split}", unit="scene"))]
        out[split] = {key: np.stack([part[key] for part in parts]) for key in parts[0]}
    return out


def appended(features: np.ndarray, extra: Dict[str, np.ndarray], spec) -> np.ndarray:
    if spec is None:
        return features
    group, columns = spec
    if group == "dac":
        names = ("raw", "tracked", "tracked_in_frame")
        block = extra["dac"][..., [names.index(c) for c in columns]]
    elif group in ("worlds", "worlds3"):  # cv + static; cv + brake + static
        names = ("cv", "static") if group == "worlds" else tuple(WORLDS)
        block = np.concatenate([extra[name][..., list(columns)] for name in names], axis=-1)
    else:
        block = extra[group][..., list(columns)]
    return np.concatenate([features, np.nan_to_num(block, nan=1.0).astype(np.float32)], axis=-1)


def evaluate(args) -> Dict[str, Any]:
    import torch

    from bench.candidate_scorer_variants import scored_sets
    from navsim_ext.evaluation.compare import paired_score_difference
    from pie_agent.candidate_scorer import fit_scorer

    checkpoint, sets = scored_sets(args)
    train, test = sets["train"], sets["test"]
    start = time.perf_counter()
    extra = privileged_sets(Path(args.work), sets, args.bev_radius)
    privileged_seconds = round(time.perf_counter() - start, 1)
    rows = np.arange(len(test["epdms"]))
    tokens = [str(t) for t in test["tokens"]]
    head = test["epdms"][rows, test["scores"].argmax(axis=1)]
    rules = {}
    worlds = {name: extra["test"][name][..., -1] for name in WORLDS}
    worlds["mean_cv_static"] = 0.5 * (worlds["cv"] + worlds["static"])
    worlds["mean_of_3"] = np.mean([worlds[name] for name in WORLDS], axis=0)
    worlds["min_of_3"] = np.min([worlds[name] for name in WORLDS], axis=0)  # the candidate safest in all three
    for name, value in worlds.items():
        picked = test["epdms"][rows, np.argmax(value + 1e-6 * test["scores"], axis=1)]
        rules[name] = {"test_epdms": round(100 * float(picked.mean()), 2),
                       "minus_head": paired_score_difference(dict(zip(tokens, picked)), dict(zip(tokens, head)))}
        print(f"world {name:26s} pick {rules[name]['test_epdms']:6.2f}", flush=True)
    fits, first = {}, {}
    for name, spec in COLUMN_VARIANTS.items():
        started = time.perf_counter()
        x_train, x_test = appended(train["features"], extra["train"], spec), appended(test["features"],
                                                                                      extra["test"], spec)
        scores = []
        for seed in range(args.seeds):
            scorer = fit_scorer(x_train, train["epdms"], seed=seed).scorer
            with torch.no_grad():
                chosen = scorer(torch.from_numpy(x_test)).argmax(dim=-1).numpy()
            picked = test["epdms"][rows, chosen]
            scores.append(100 * float(picked.mean()))
            if seed == 0:
                first[name] = picked
        fits[name] = {"columns_added": int(x_test.shape[-1] - test["features"].shape[-1]),
                      "test_epdms_mean": round(float(np.mean(scores)), 2),
                      "test_epdms_per_seed": [round(v, 2) for v in scores],
                      "seconds": round(time.perf_counter() - started, 1)}
        print(f"fit {name:32s} {fits[name]['test_epdms_mean']:6.2f}  {fits[name]['test_epdms_per_seed']}", flush=True)
    for name in fits:
        fits[name]["minus_default_seed0"] = paired_score_difference(dict(zip(tokens, first[name])),
                                                                    dict(zip(tokens, first["default"])))
    return {"benchmark": "reranker_ceilings", "machine": {"python": platform.python_version(),
                                                         "processor": platform.processor(),
                                                         "torch_threads": args.threads},
            "work": str(args.work), "label": args.label, "checkpoint": checkpoint,
            "features": int(test["features"].shape[-1]), "train_scenes": len(train["epdms"]),
            "test_scenes": len(tokens), "seeds": args.seeds, "bev_radius": args.bev_radius,
            "test_head_epdms": round(100 * float(head.mean()), 2),
            "test_oracle_epdms": round(100 * float(test["epdms"].max(axis=1).mean()), 2),
            "privileged_seconds": privileged_seconds, "world_picks": rules, "fits": fits}


def main(argv: List[str] = None) -> int:
    from bench.candidate_scorer_variants import work_folder_arguments, write_result

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    work_folder_arguments(parser)
    parser.add_argument("--bev-radius", type=float, default=32.0, help="how far ahead PIE's BEV frame reaches (m)")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--out", default=str(ROOT / "bench" / "results" / "reranker_ceilings.json"))
    args = parser.parse_args(argv)
    if args.seeds < 1:
        raise SystemExit(f"--seeds {args.seeds}: need at least 1")
    write_result(evaluate(args), args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
