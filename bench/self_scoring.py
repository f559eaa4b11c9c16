"""Self-scoring with PIE's own perception: every candidate scored by our PDM scorer in a world built from the
objects PIE *predicts* (its dense vehicle head's boxes and velocities, or the paper's agent head), beside the same
rule on the true current objects, on an existing ``bench/learning.py --candidate-oracle`` work folder.

bench/reranker_ceilings.py measured the rule with perfect perception of the present: the mean EPDMS of two worlds,
the objects at constant velocity (``cv``) and the route's leads braking to a stop (``lead_brake``), picks 89.4 where
the learned re-ranker picks 82.1 (session 22). This script asks what that rule keeps when the objects are PIE's:

- ``perceived``: PIE's confident boxes (sigmoid(logit) >= ``--threshold``) with their predicted velocities, the
  true map (DAC, DDC, TLC, LK, EP, and the route whose leads brake): the price of PIE's object perception alone;
- ``perceived_own_path``: the same, the leads taken along the head's own pick instead of the map's route;
- ``true`` / ``true_vehicles``: the log's current objects (all / only vehicles, PIE's dense head's one class): the
  rule's ceiling and what a vehicles-only perception could reach;
- ``found_true`` / ``found_true_pie_velocity``: the log's vehicles that PIE's boxes match (Hungarian, 2 m), with
  their true boxes at their true / PIE's velocities - between ``true_vehicles`` and ``perceived`` they split the
  price of perception into misses, velocity error, and box error with false boxes;
- ``learned_nc_gate_<world>`` / ``head_nc_gate_<world>``: the learned re-ranker (PIE's BEV and box columns, no map)
  or the head, choosing first among the candidates without an at-fault collision in both worlds - the worlds only
  veto, the map-free scorers rank; the ``perceived_own_path`` gate uses the map only through the scorer's
  at-fault rules (the ``perceived`` one also through the route of the leads).

Every pick is scored by the candidate's real EPDMS (the learning bench's scored candidates), paired against the
head and the learned re-ranker, and split by whether the scene has a route lead among the log's current objects and
(:mod:`bench.self_scoring_analysis`) by site and manoeuvre; the BEV's drivable column is checked against the scoring's
and the raw map's DAC of the same tracked paths. PIE's predictions come from one seeded pass over the test scenes that must
reproduce the scored candidates (checked), kept as ``<work>/runs/candidates_<label>/perception.npz``; the scored
worlds are kept under ``.../self_scoring/`` (a rerun with the same scenes, candidates and threshold reads them).

``--dense-decode-radius M`` decodes the dense head's boxes with ``PIEConfig.dense_decode_radius_m = M`` instead of
the checkpoint's (no retraining; its perception and worlds files carry ``_rM``). ``--lidar-velocity-search M`` gives
the dense boxes the velocities measured from the two LiDAR sweeps (``PIEConfig.dense_velocity_lidar_search_m = M``,
:mod:`pie_agent.lidar_box_velocity`; files ``_lvM``): the same boxes, another velocity; ``--lidar-velocity-refine N``
refines them on the frame N back (``dense_velocity_lidar_refine_frames_back``, files ``_lvM_fN``; test scenes only:
the training scenes' feature cache lacks that frame).

``--fit-seeds N`` also refits the re-ranker with the perceived worlds' rows as columns
(:data:`bench.self_scoring_analysis.VARIANTS`: all nine; NC and TTC only, the map-free part; the true map's DAC,
DDC, LK, TLC and EP together and one by one), on the training scenes' own perception.

    python bench/self_scoring.py --work /work/learn25 --fit-seeds 3 --out bench/results/self_scoring.json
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

from bench.forecast_worlds import VEHICLE, frozen_world, perceived_cache, route_leads  # noqa: E402
from bench.perception_files import HEADS, check_perception_arguments, decode_tag, detections, perception, \
    perception_arguments  # noqa: E402
from bench.reranker_ceilings import BRAKE, WORLD_KEYS, _scored, metric_cache_paths  # noqa: E402
from bench.self_scoring_analysis import by_scene_kind, drivable_report, fits_with_worlds  # noqa: E402
from pie_agent.collision_veto import OWN_PATH_REACH  # noqa: E402  the agent's veto extends its own path as far

NC, EPDMS = WORLD_KEYS.index("no_at_fault_collisions"), WORLD_KEYS.index("pdm_score")
# whose objects a world holds; "found_true": the log's vehicles PIE's boxes match (centres within 2 m), with their
# true boxes and velocities; "found_true_pie_velocity": the same boxes at PIE's velocities - true_vehicles ->
# found_true -> found_true_pie_velocity -> perceived separates misses, velocity error and box error / false boxes
SOURCES = ("perceived", "perceived_own_path", "true", "true_vehicles", "found_true", "found_true_pie_velocity")


def own_path_line(cache, poses: np.ndarray) -> np.ndarray:
    """(N, 3) global x, y, heading: the ego pose, the ``poses`` (P, 3, ego frame) of one candidate, then
    :data:`OWN_PATH_REACH` m straight on along its last heading (along the ego's when it barely moves)."""
    from navsim_ext.common.se2 import relative_to_absolute_poses

    path = np.vstack([cache.ego_state[None, :3], relative_to_absolute_poses(cache.ego_state[:3], poses)])
    steps = np.linalg.norm(np.diff(path[:, :2], axis=0), axis=1)
    if steps.sum() < 1.0:
        path = path[:1]
    end = path[-1]
    far = end + np.array([OWN_PATH_REACH * np.cos(end[2]), OWN_PATH_REACH * np.sin(end[2]), 0.0])
    line = np.vstack([path, far])
    return line[np.concatenate([[True], np.linalg.norm(np.diff(line[:, :2], axis=0), axis=1) > 1e-3])]


def vehicle_agents(cache) -> np.ndarray:
    """(K,) bool: the tracks that are vehicle agents (the dense head's one class)."""
    return (cache.object_types == VEHICLE) & cache.object_is_agent


def only_vehicles(cache):
    """``cache`` with the tracks that are not vehicle agents dropped (what a vehicles-only perception could see)."""
    import copy

    keep = vehicle_agents(cache)
    world = copy.copy(cache)
    world.object_corners, world.object_present = cache.object_corners[:, keep], cache.object_present[:, keep]
    world.object_tokens = [token for token, kept in zip(cache.object_tokens, keep) if kept]
    for name in ("object_types", "object_is_agent", "object_first_speed", "object_first_seen_us"):
        setattr(world, name, getattr(cache, name)[keep])
    world._derived = {}
    return world


def vehicles_in_ego_frame(cache):
    """(V, 5) x, y, heading, length, width and (V, 2) velocities (from the first 0.1 s; zero where the track ends)
    of the log's frame-0 vehicle agents in the ego rear-axle frame: what a perfect dense head would output."""
    from bench.forecast_worlds import _box_headings
    from navsim_ext.common.se2 import absolute_to_relative_poses

    keep = cache.object_present[0] & vehicle_agents(cache)
    box0, box1 = cache.object_corners[0, keep], cache.object_corners[1, keep]
    moved = np.nan_to_num((box1.mean(axis=1) - box0.mean(axis=1)) / 0.1)  # (V, 2) global
    pose = absolute_to_relative_poses(cache.ego_state[:3], np.column_stack([box0.mean(axis=1), _box_headings(box0)]))
    states = np.column_stack([pose, np.linalg.norm(box0[:, 0] - box0[:, 1], axis=1),
                              np.linalg.norm(box0[:, 0] - box0[:, 3], axis=1)])
    # a velocity is a vector: turned into the ego frame, not moved
    velocity = absolute_to_relative_poses(np.r_[0.0, 0.0, cache.ego_state[2]],
                                          np.column_stack([moved, np.zeros(len(moved))]))[:, :2]
    return states.reshape(-1, 5), velocity.reshape(-1, 2)


def scene_worlds(cache, candidates: np.ndarray, head: int, states: np.ndarray, velocities: np.ndarray,
                 sources=SOURCES) -> Dict[str, np.ndarray]:
    """One scene's (K, 9) :data:`WORLD_KEYS` rows of every candidate per world ``<source>_<cv|lead_brake>`` of the
    object ``sources`` (:data:`SOURCES`); ``head``: the head's pick, whose path the own-path leads follow."""
    from pie_agent.diagnostics import match_agents

    perceived = perceived_cache(cache, states, velocities)
    objects = {"perceived": (perceived, None), "true": (cache, None), "true_vehicles": (only_vehicles(cache), None),
               "perceived_own_path": (perceived, own_path_line(cache, candidates[head]))}
    if {"found_true", "found_true_pie_velocity"} & set(sources):
        truth, truth_velocity = vehicles_in_ego_frame(cache)
        found, matched = match_agents(states[:, :2], np.ones(len(states)), truth[:, :2], np.ones(len(truth), bool))
        objects["found_true"] = (perceived_cache(cache, truth[matched], truth_velocity[matched]), None)
        objects["found_true_pie_velocity"] = (perceived_cache(cache, truth[matched], velocities[found]), None)
    out = {}
    for name in sources:
        world, line = objects[name]
        cv = "perceived_cv" if name == "perceived_own_path" else f"{name}_cv"  # the same objects, the same world
        out[f"{name}_cv"] = out[cv] if cv in out else _scored(frozen_world(world, None), candidates)[0]
        out[f"{name}_lead_brake"] = _scored(frozen_world(world, BRAKE, route_leads(world, line=line)), candidates)[0]
    return out


def all_scene_worlds(work: Path, cache_root: str, scored: Dict[str, np.ndarray], kept: Dict[str, np.ndarray],
                     prefix: str, threshold: float, n: int, sources=SOURCES, desc: str = "self-scoring"):
    """:func:`scene_worlds` of the first ``n`` scenes of a scored set, stacked (N, K, 9) per world, and per scene
    the detections, true vehicles and whether a route lead exists / is perceived."""
    from tqdm import tqdm

    from navsim_ext.pdm.cache import load_metric_cache

    tokens = [str(t) for t in scored["tokens"][:n]]
    paths = metric_cache_paths(work, tokens, (cache_root,))
    parts, counts = [], {"detected": [], "true_vehicles": [], "leads": [], "found": []}
    for i, token in enumerate(tqdm(tokens, desc=desc, unit="scene")):
        cache = load_metric_cache(paths[token])
        states, velocities = detections(kept, i, prefix, threshold)
        parts.append(scene_worlds(cache, scored["candidates"][i], int(scored["scores"][i].argmax()), states,
                                  velocities, sources))
        counts["detected"].append(len(states))
        counts["true_vehicles"].append(int((cache.object_present[0] & vehicle_agents(cache)).sum()))
        counts["leads"].append(bool(route_leads(cache).any()))
        counts["found"].append(bool(route_leads(perceived_cache(cache, states, velocities)).any()))
    return {key: np.stack([part[key] for part in parts]) for key in parts[0]}, \
        {key: np.array(value) for key, value in counts.items()}


def worlds_path(work: Path, label: str, cache_root: str, prefix: str, threshold: float, n: int, tag: str = "") -> Path:
    """Where :func:`stored_worlds` keeps the worlds of the first ``n`` scenes (``tag``: :func:`decode_tag`)."""
    return (work / "runs" / f"candidates_{label}" / "self_scoring"
            / f"worlds_{cache_root}_{prefix or 'query_'}{threshold:g}_{n}{tag}.npz")


def stored_worlds(work: Path, label: str, cache_root: str, scored: Dict[str, np.ndarray], kept: Dict[str, np.ndarray],
                  prefix: str, threshold: float, n: int, sources=SOURCES, desc: str = "self-scoring", tag: str = ""):
    """:func:`all_scene_worlds`, kept in ``<work>/runs/candidates_<label>/self_scoring/``: reused when the file's
    sources, tokens and candidates are these (a rerun for other picks or fits skips the scoring), else redone;
    ``tag``: :func:`decode_tag` of the perception the worlds hold."""
    path = worlds_path(work, label, cache_root, prefix, threshold, n, tag)
    folder = path.parent
    tokens, candidates = [str(t) for t in scored["tokens"][:n]], np.asarray(scored["candidates"][:n])
    if path.is_file():
        with np.load(path) as saved:
            if ([str(x) for x in saved["sources"]] == list(sources) and [str(t) for t in saved["tokens"]] == tokens
                    and np.array_equal(saved["candidates"], candidates)):
                return ({k[6:]: saved[k] for k in saved.files if k.startswith("world_")},
                        {k[6:]: saved[k] for k in saved.files if k.startswith("count_")})
        print(f"{path}: other scenes, candidates or sources - scoring again", flush=True)
    worlds, counts = all_scene_worlds(work, cache_root, scored, kept, prefix, threshold, n, sources, desc)
    folder.mkdir(parents=True, exist_ok=True)
    np.savez(path, sources=np.asarray(sources), tokens=np.asarray(tokens), candidates=candidates,
             **{f"world_{k}": v for k, v in worlds.items()}, **{f"count_{k}": v for k, v in counts.items()})
    return worlds, counts


def picks(worlds: Dict[str, np.ndarray], scores: np.ndarray, learned: np.ndarray) -> Dict[str, np.ndarray]:
    """(N,) chosen candidate per rule from the stacked world rows (N, K, 9), head ``scores`` and ``learned``
    re-ranker scores (N, K): the mean-of-two-worlds pick and the no-collision gates of each object source."""
    out = {}
    for name in SOURCES:
        cv, lead = worlds[f"{name}_cv"], worlds[f"{name}_lead_brake"]
        mean = 0.5 * (np.nan_to_num(cv[..., EPDMS]) + np.nan_to_num(lead[..., EPDMS]))
        out[f"{name}_rule"] = np.argmax(mean + 1e-6 * scores, axis=1)  # ties: the head's score
        safe = (np.nan_to_num(cv[..., NC], nan=1.0) >= 1.0) & (np.nan_to_num(lead[..., NC], nan=1.0) >= 1.0)
        safe |= ~safe.any(axis=1, keepdims=True)  # no safe candidate: the gate lets every one through
        for ranker, value in (("learned", learned), ("head", scores)):
            out[f"{ranker}_nc_gate_{name}"] = np.argmax(np.where(safe, value, -np.inf), axis=1)
    return out


def evaluate(args) -> Dict[str, Any]:
    import torch

    from bench.candidate_scorer_variants import scored_sets
    from navsim_ext.evaluation.compare import paired_score_difference
    from pie_agent.candidate_scorer import SUBSCORE_NAMES, load_scorer

    checkpoint, sets = scored_sets(args)
    test, work = sets["test"], Path(args.work)
    n = len(test["epdms"]) if not args.scenes else min(args.scenes, len(test["epdms"]))
    kept = perception(work, args.label, checkpoint, args.preset, test, decode_radius=args.dense_decode_radius,
                      lidar_search=args.lidar_velocity_search, refine=args.lidar_velocity_refine)
    prefix = HEADS[args.boxes]
    if f"{prefix}agent_states" not in kept:
        raise SystemExit(f"{checkpoint}: no {args.boxes} head's boxes (dense_agent_head=false?): use --boxes query")
    scorer_path = work / "runs" / f"candidates_{args.label}_train" / "candidate_scorer.pt"
    with torch.no_grad():
        learned = load_scorer(scorer_path).eval()(torch.as_tensor(test["features"][:n], dtype=torch.float32)).numpy()
    started = time.perf_counter()
    worlds, counts = stored_worlds(work, args.label, "metric_cache_v2", test, kept, prefix, args.threshold, n,
                                   tag=decode_tag(args.dense_decode_radius, args.lidar_velocity_search,
                                                  args.lidar_velocity_refine))
    seconds = round(time.perf_counter() - started, 1)
    tokens = [str(t) for t in test["tokens"][:n]]
    rows, scores, epdms = np.arange(n), test["scores"][:n], test["epdms"][:n]
    chosen = {"head": scores.argmax(axis=1), "learned": learned.argmax(axis=1), "oracle": epdms.argmax(axis=1),
              **picks(worlds, scores, learned)}
    shown = {key: SUBSCORE_NAMES.index(name) for key, name in (
        ("nc", "no_at_fault_collisions"), ("dac", "drivable_area_compliance"), ("ep", "ego_progress"),
        ("ttc", "time_to_collision_within_bound"))}
    picked = {name: epdms[rows, index] for name, index in chosen.items()}
    leads, found = counts["leads"], counts["found"]
    report = {}
    for name, index in chosen.items():
        report[name] = {"test_epdms": round(100 * float(picked[name].mean()), 2),
                        **{key: round(100 * float(np.nanmean(test["subscores"][:n][rows, index, column])), 1)
                           for key, column in shown.items()},
                        "by_route_lead": {group: round(100 * float(picked[name][mask].mean()), 2)
                                          for group, mask in (("lead", leads), ("no_lead", ~leads)) if mask.any()},
                        "by_route_lead_subscores": {  # where the points go, per group (mean sub-score, percent)
                            group: {key: round(100 * float(np.nanmean(test["subscores"][:n][rows, index][mask, j])), 1)
                                    for j, key in enumerate(SUBSCORE_NAMES)}
                            for group, mask in (("lead", leads), ("no_lead", ~leads)) if mask.any()}}
        for base in ("head", "learned"):
            if name not in ("head", base):
                report[name][f"minus_{base}"] = paired_score_difference(dict(zip(tokens, picked[name])),
                                                                        dict(zip(tokens, picked[base])))
        print(f"{name:34s} {report[name]['test_epdms']:6.2f}  NC {report[name]['nc']:5.1f}  "
              f"DAC {report[name]['dac']:5.1f}  EP {report[name]['ep']:5.1f}", flush=True)
    return {"benchmark": "self_scoring", "machine": {"python": platform.python_version(),
                                                     "processor": platform.processor(), "torch_threads": args.threads},
            "work": str(args.work), "label": args.label, "checkpoint": checkpoint, "boxes": args.boxes,
            "threshold": args.threshold, "dense_decode_radius_m": args.dense_decode_radius,
            "dense_velocity_lidar_search_m": args.lidar_velocity_search,
            "dense_velocity_lidar_refine_frames_back": args.lidar_velocity_refine, "test_scenes": n, "lead_brake": BRAKE,
            "scoring_seconds": seconds,
            "perception": {"detected_per_scene": round(float(np.mean(counts["detected"])), 2),
                           "true_vehicles_per_scene": round(float(np.mean(counts["true_vehicles"])), 2),
                           "scenes_with_route_lead": int(leads.sum()),
                           "route_lead_found": int((leads & found).sum()),
                           "route_lead_invented": int((~leads & found).sum())},
            "test_head_epdms": report["head"]["test_epdms"], "test_oracle_epdms": report["oracle"]["test_epdms"],
            "picks": report, "by_scene_kind": by_scene_kind(work, tokens, picked, {
                name: [dict(zip(SUBSCORE_NAMES, row)) for row in test["subscores"][:n][rows, index]]
                for name, index in chosen.items()}),
            "drivable_agreement": drivable_report(work, test, worlds, chosen, n),
            "fits": fits(args, work, checkpoint, sets, worlds, n) if args.fit_seeds else {}}


def fits(args, work: Path, checkpoint: str, sets: Dict, test_worlds: Dict[str, np.ndarray], n: int) -> Dict[str, Any]:
    """:func:`bench.self_scoring_analysis.fits_with_worlds` on the training scenes' own perception (PIE trained on
    those scenes, so it sees them better than the test scenes: the fits may trust the columns too much)."""
    train = sets["train"]
    m = len(train["epdms"]) if not args.scenes else min(args.scenes, len(train["epdms"]))
    kept = perception(work, args.label, checkpoint, args.preset, train, "train", args.dense_decode_radius,
                      args.lidar_velocity_search)
    train_worlds, _ = stored_worlds(work, args.label + "_train", "metric_cache_scorer_train_v2", train, kept,
                                    HEADS[args.boxes], args.threshold, m, ("perceived",), "self-scoring (fit scenes)",
                                    decode_tag(args.dense_decode_radius, args.lidar_velocity_search))
    return fits_with_worlds(train, sets["test"], train_worlds, test_worlds, n, args.fit_seeds)


def main(argv: List[str] = None) -> int:
    from bench.candidate_scorer_variants import work_folder_arguments, write_result

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    work_folder_arguments(parser)
    parser.add_argument("--boxes", choices=tuple(HEADS), default="dense",
                        help="whose boxes: the dense vehicle head (PIEConfig.dense_agent_head) or the agent head")
    parser.add_argument("--scenes", type=int, default=0, help="only the first N test scenes (0: all)")
    parser.add_argument("--fit-seeds", type=int, default=0, help="> 0: also refit the re-ranker with the perceived "
                        "worlds as columns on the training scenes (their perception too), this many seeds")
    parser.add_argument("--dense-decode-radius", type=float, default=None, metavar="M",
                        help="decode the dense head's boxes with this PIEConfig.dense_decode_radius_m (centre-distance "
                        "suppression, 0: the 3x3 max-pool) instead of the checkpoint's; no retraining")
    perception_arguments(parser)
    parser.add_argument("--out", default=str(ROOT / "bench" / "results" / "self_scoring.json"))
    args = parser.parse_args(argv)
    check_perception_arguments(args)
    if args.scenes < 0 or args.fit_seeds < 0:
        raise SystemExit(f"--scenes {args.scenes} and --fit-seeds {args.fit_seeds} must be >= 0")
    if args.dense_decode_radius is not None and not 0.0 <= args.dense_decode_radius < float("inf"):
        raise SystemExit(f"--dense-decode-radius {args.dense_decode_radius} must be a finite distance >= 0 (m)")
    if args.lidar_velocity_refine and args.fit_seeds:
        raise SystemExit(f"--lidar-velocity-refine {args.lidar_velocity_refine} excludes --fit-seeds (the training "
                         "scenes' feature cache lacks that frame)")
    write_result(evaluate(args), args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
