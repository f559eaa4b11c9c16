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
  head's score) - perfect perception, no prediction of the other agents beyond these hypotheses. The ``path_``
  worlds move each object by the same speed hypotheses but along the track it really drives (straight on past its
  end): a perfect forecast of *where* the others go, none of *when* - the ceiling of a lane-following forecast.
  With ``--lane-worlds`` the ``lane_`` worlds move every moving vehicle and cyclist along the true map's lanes
  instead (every branch at a fork; :mod:`bench.forecast_worlds`): what a lane-following rule gets from the present.
  The ``lead`` worlds brake only the vehicles ahead on the ego's route (now to a stop, the generator's typical
  brake, or its prior sampled at :data:`PRIOR_DELAYS`); :data:`HEDGES` pick by the mean / minimum over a set of
  worlds. ``--what-if`` (bench/lead_braking_what_if.py's per-scene file of the same candidates) splits every world
  pick by the lead's future and scores it in the other one.
- **Privileged columns in the fit** (3 seeds, the default fit of the learning bench otherwise): the sub-scores and
  EPDMS of the cv and static worlds, or of all three (``worlds3``): all of them, the object-based NC and TTC only,
  the map-based DAC, DDC, LK, TLC and EP only, DAC or EP alone; and drivable-area compliance on the true map
  judged along the candidate's own poses (``raw``), along the path the scorer's LQR + bicycle simulation drives
  (``tracked``; what :mod:`pie_agent.tracked_path` reads on the predicted BEV), and along that path but only where
  PIE's BEV frame reaches (``tracked_in_frame``: x in [0, bev_radius) ahead, the rest counted as on the road).

    python bench/reranker_ceilings.py --work /work/learn16 --label t0
    python bench/reranker_ceilings.py --work /work/learn16 --worlds-only   # the world picks alone (test scenes)

Prints a table and writes ``bench/results/reranker_ceilings.json``.
"""
from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path
from typing import Any, Dict, List

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.forecast_worlds import Brake, frozen_world, lane_world, path_world, route_leads  # noqa: E402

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
    # the forecast worlds (FORECASTS; the lane ones only with --lane-worlds): a tuple names the worlds side by side
    "+path_lead_typical_all": (("path_cv", "path_lead_typical"), tuple(range(len(WORLD_KEYS)))),
    "+lane_lead_typical_all": (("lane_cv", "lane_lead_typical"), tuple(range(len(WORLD_KEYS)))),
}


WORLDS = {"cv": None, "brake": BRAKE, "static": 0.0}  # name -> deceleration (m/s^2; None: constant velocity)
# forecasts beyond the straight line: name -> (how the objects move, deceleration, only the route's leads brake).
# "path": along the track each object really drives (privileged: where the others go is known, when they get
# there is not - the ceiling of a lane-following forecast); "lane": along the true map's lanes, every branch at a
# fork (what a lane-following rule forecasts from the present alone; --lane-worlds); "straight": as WORLDS.
# "typical": the mean of the generator's lead brake (navsim_ext.synthetic.scenario._lead_brake: after U(0.2, 3) s,
# at U(2.5, 4) m/s^2, down to U(0, 0.4) of its speed) - prior knowledge a learned forecast could take from the logs.
TYPICAL = Brake(3.25, delay=1.6, floor=0.2)
FORECASTS = {"path_cv": ("path", None, False), "path_brake": ("path", BRAKE, False),
             "path_lead_brake": ("path", BRAKE, True), "path_lead_typical": ("path", TYPICAL, True),
             "lead_brake": ("straight", BRAKE, True), "lead_typical": ("straight", TYPICAL, True),
             "lane_cv": ("lane", None, False), "lane_brake": ("lane", BRAKE, False),
             "lane_lead_brake": ("lane", BRAKE, True), "lane_lead_typical": ("lane", TYPICAL, True)}
# the generator's prior, sampled: the lead drives on (p = 1/2) or brakes after one of these delays (s; the typical
# deceleration and floor) - the mean over the worlds of "lead_prior" is the Bayes pick for a selector that knows
# the world's brake statistics and sees everything else of the present
PRIOR_DELAYS = (0.2, 1.0, 2.0, 3.0)
FORECASTS.update({f"lead_prior_{delay:g}s": ("straight", Brake(TYPICAL.deceleration, delay, TYPICAL.floor), True)
                  for delay in PRIOR_DELAYS})
# picks by the mean / minimum EPDMS over a set of worlds (a world named twice weighs twice): name -> worlds
HEDGES = {"of_3": tuple(WORLDS), "path_3": ("path_cv", "path_brake", "static"), "lead": ("cv", "lead_brake"),
          "lead_typical": ("cv", "lead_typical"), "path_lead": ("path_cv", "path_lead_brake"),
          "path_lead_typical": ("path_cv", "path_lead_typical"), "lane_3": ("lane_cv", "lane_brake", "static"),
          "lane_lead": ("lane_cv", "lane_lead_brake"), "lane_lead_typical": ("lane_cv", "lane_lead_typical"),
          "lead_prior": ("cv",) * len(PRIOR_DELAYS) + tuple(f"lead_prior_{delay:g}s" for delay in PRIOR_DELAYS)}


def forecast_world(cache, name: str, api=None):
    """The :data:`FORECASTS` world ``name`` of ``cache`` (``api``: the map of its log, for the lane worlds)."""
    how, deceleration, leads_only = FORECASTS[name]
    braking = route_leads(cache) if leads_only else None
    if how == "path":
        return path_world(cache, deceleration, braking)
    if how == "lane":
        return lane_world(cache, api, deceleration, braking)
    return frozen_world(cache, deceleration, braking)


def _scored(world, candidates: np.ndarray):
    """(K, 9) :data:`WORLD_KEYS` of every candidate in ``world`` (NaN where undefined) and the scorer's rows."""
    from navsim_ext.pdm.scorer import pdm_score_batch

    rows = pdm_score_batch(world, candidates)
    return np.array([[np.nan if row[key] is None else row[key] for key in WORLD_KEYS] for row in rows],
                    dtype=np.float64), rows


def scene_columns(cache, candidates: np.ndarray, bev_radius: float, api=None) -> Dict[str, np.ndarray]:
    """One scene's privileged columns: one (K, 9) row block per world of :data:`WORLDS` and :data:`FORECASTS`
    (the lane worlds only when the map ``api`` of the scene's log is given) and ``dac`` (K, 3) raw / tracked /
    tracked-in-frame compliance on the true map."""
    import shapely

    from navsim_ext.common.se2 import relative_to_absolute_poses
    from navsim_ext.pdm.context import CARPARK_AREA, DRIVABLE_AREA, INTERSECTION, ROADBLOCK
    from navsim_ext.pdm.geometry import ego_corners

    out = {}
    for name, (how, _, _) in FORECASTS.items():
        if how != "lane" or api is not None:
            out[name] = _scored(forecast_world(cache, name, api), candidates)[0]
    for name, deceleration in WORLDS.items():  # last: the tracked path below is the "static" world's
        out[name], rows = _scored(frozen_world(cache, deceleration), candidates)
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


class LogMaps:
    """log name -> the :class:`~navsim_ext.maps.queries.VectorMapAPI` of its map: the map named by the log's first
    frame (``<world>/navsim_logs/*/<log>.pkl``), read from ``<world>/maps`` once per map (a few maps serve all logs)."""

    def __init__(self, world: Path):
        self.world = world
        self._files = {path.stem: path for path in world.glob("navsim_logs/*/*.pkl")}
        self._apis: Dict[str, Any] = {}

    def __getitem__(self, log: str):
        import pickle

        from navsim_ext.maps.queries import VectorMapAPI
        from navsim_ext.maps.vector_map import read_vector_map

        if log not in self._files:
            raise SystemExit(f"{self.world}/navsim_logs: no log {log} (the lane worlds need the run's world)")
        with open(self._files[log], "rb") as handle:
            name = pickle.load(handle)[0]["map_location"]
        if name not in self._apis:
            self._apis[name] = VectorMapAPI(read_vector_map(str(self.world / "maps"), name))
        return self._apis[name]


def metric_cache_paths(work: Path, tokens: List[str], roots=("metric_cache_v2",)) -> Dict[str, Path]:
    """``{token: metric_cache.pkl}`` for ``tokens`` from the learning bench's cache folders ``<work>/runs/<root>``
    (one glob each); SystemExit naming the folders, the count and one token if any token has none."""
    paths = {}
    for root in roots:
        paths.update({p.parent.name: p for p in (work / "runs" / root).glob("*/*/*/metric_cache.pkl")})
    missing = [t for t in tokens if t not in paths]
    if missing:
        raise SystemExit(f"{work}/runs/{'|'.join(roots)}: no metric cache for {len(missing)} tokens, e.g. {missing[0]}")
    return {t: paths[t] for t in tokens}


def privileged_sets(work: Path, sets: Dict[str, Dict[str, np.ndarray]], bev_radius: float,
                    splits=("train", "test"), lanes: bool = False) -> Dict[str, Dict]:
    from tqdm import tqdm

    from navsim_ext.pdm.cache import load_metric_cache

    paths = metric_cache_paths(work, [str(t) for split in splits for t in sets[split]["tokens"]],
                               ("metric_cache_v2", "metric_cache_scorer_train_v2"))
    maps = LogMaps(work / "world") if lanes else None  # one file index and one API per map for every split
    out = {}
    for split in splits:
        tokens = [str(t) for t in sets[split]["tokens"]]
        caches = (load_metric_cache(paths[t]) for t in tokens)
        parts = []
        for i, cache in enumerate(tqdm(caches, total=len(tokens), desc=f"privileged {split}", unit="scene")):
            parts.append(scene_columns(cache, sets[split]["candidates"][i], bev_radius,
                                       maps[cache.log_name] if maps is not None else None))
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
        names = group if isinstance(group, tuple) else (group,)
        block = np.concatenate([extra[name][..., list(columns)] for name in names], axis=-1)
    return np.concatenate([features, np.nan_to_num(block, nan=1.0).astype(np.float32)], axis=-1)


def what_if_groups(path: str, tokens: List[str]) -> Dict[str, Any]:
    """The per-scene file of bench/lead_braking_what_if.py (``<its --work>/what_if_scenes.npz``) aligned to
    ``tokens``: ``twin_epdms`` (N, K) and ``masks`` of the scenes whose lead brakes / drives on / that have none."""
    with np.load(path) as saved:
        index = {str(t): i for i, t in enumerate(saved["tokens"])}
        missing = [t for t in tokens if t not in index]
        if missing:
            raise SystemExit(f"{path}: no what-if rows for {len(missing)} test tokens, e.g. {missing[0]}")
        order = [index[t] for t in tokens]
        lead, brakes = saved["lead"][order], saved["brakes"][order]
        return {"twin_epdms": saved["twin_epdms"][order],
                "masks": {"lead_brakes": brakes, "lead_drives_on": lead & ~brakes, "no_lead": ~lead}}


def evaluate(args) -> Dict[str, Any]:
    import torch

    from bench.candidate_scorer_variants import scored_sets
    from navsim_ext.evaluation.compare import paired_score_difference
    from pie_agent.candidate_scorer import SUBSCORE_NAMES, fit_scorer

    checkpoint, sets = scored_sets(args)
    train, test = sets["train"], sets["test"]
    start = time.perf_counter()
    splits = ("test",) if args.worlds_only else ("train", "test")
    extra = privileged_sets(Path(args.work), sets, args.bev_radius, splits, lanes=args.lane_worlds)
    privileged_seconds = round(time.perf_counter() - start, 1)
    rows = np.arange(len(test["epdms"]))
    tokens = [str(t) for t in test["tokens"]]
    head = test["epdms"][rows, test["scores"].argmax(axis=1)]
    rules = {}
    worlds = {name: extra["test"][name][..., -1] for name in (*WORLDS, *FORECASTS) if name in extra["test"]}
    worlds["mean_cv_static"] = 0.5 * (worlds["cv"] + worlds["static"])
    for hedge, names in HEDGES.items():
        if all(name in worlds for name in names):  # mean: the Bayes pick if the worlds were equally likely
            worlds[f"mean_{hedge}"] = np.mean([worlds[name] for name in names], axis=0)
            worlds[f"min_{hedge}"] = np.min([worlds[name] for name in names], axis=0)  # the safest in all
    groups = what_if_groups(args.what_if, tokens) if args.what_if else None
    shown = {"nc": SUBSCORE_NAMES.index("no_at_fault_collisions"), "ep": SUBSCORE_NAMES.index("ego_progress"),
             "ttc": SUBSCORE_NAMES.index("time_to_collision_within_bound")}
    for name, value in worlds.items():
        chosen = np.argmax(value + 1e-6 * test["scores"], axis=1)
        picked = test["epdms"][rows, chosen]
        rules[name] = {"test_epdms": round(100 * float(picked.mean()), 2),
                       **{key: round(100 * float(np.nanmean(test["subscores"][rows, chosen, column])), 1)
                          for key, column in shown.items()},
                       "minus_head": paired_score_difference(dict(zip(tokens, picked)), dict(zip(tokens, head)))}
        if groups is not None:  # the pick by the lead's future, and scored in its twin (the other future)
            twin = groups["twin_epdms"][rows, chosen]
            rules[name]["by_lead"] = {group: {"scenes": int(mask.sum()),
                                              "epdms": round(100 * float(picked[mask].mean()), 2),
                                              "twin_epdms": round(100 * float(twin[mask].mean()), 2)}
                                      for group, mask in groups["masks"].items() if mask.any()}
        print(f"world {name:26s} pick {rules[name]['test_epdms']:6.2f}  NC {rules[name]['nc']:5.1f}  "
              f"EP {rules[name]['ep']:5.1f}  TTC {rules[name]['ttc']:5.1f}", flush=True)
    fits, first = {}, {}
    variants = {name: spec for name, spec in COLUMN_VARIANTS.items()
                if spec is None or not isinstance(spec[0], tuple) or all(world in extra["test"] for world in spec[0])}
    for name, spec in ({} if args.worlds_only else variants).items():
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
            "privileged_seconds": privileged_seconds, "what_if": args.what_if,
            "forecasts": {name: {"moves": how, "brake": None if brake is None else str(brake), "leads_only": leads}
                          for name, (how, brake, leads) in FORECASTS.items()},
            "hedges": {name: list(names) for name, names in HEDGES.items()}, "world_picks": rules, "fits": fits}


def main(argv: List[str] = None) -> int:
    from bench.candidate_scorer_variants import work_folder_arguments, write_result

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    work_folder_arguments(parser)
    parser.add_argument("--bev-radius", type=float, default=32.0, help="how far ahead PIE's BEV frame reaches (m)")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--lane-worlds", action="store_true",
                        help="also the lane-following worlds on the true map (reads <work>/world)")
    parser.add_argument("--what-if", default=None, help="bench/lead_braking_what_if.py's what_if_scenes.npz of "
                        "the same candidates: the world picks by the lead's future and in its twin")
    parser.add_argument("--worlds-only", action="store_true",
                        help="only the self-scoring world picks on the test scenes (no fits, no training scenes)")
    parser.add_argument("--out", default=str(ROOT / "bench" / "results" / "reranker_ceilings.json"))
    args = parser.parse_args(argv)
    if args.seeds < 1:
        raise SystemExit(f"--seeds {args.seeds}: need at least 1")
    write_result(evaluate(args), args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
