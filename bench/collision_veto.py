"""The collision veto (:mod:`pie_agent.collision_veto`, ``PIEConfig.collision_veto``) on an existing
``bench/learning.py --candidate-oracle`` work folder: each ranker's pick with and without the veto, scored by the
candidates' real EPDMS.

The veto reads only what the agent has - PIE's dense boxes (sigmoid >= ``--threshold``) and velocities, the ego
status - no map: every candidate driven as the scorer drives it, the boxes moved at their velocity and, with the
leads along the head's own pick braking at ``--lead-brake`` m/s^2, NAVSIM's at-fault rules on each contact, the
lateral rule's map half replaced by ``lateral_at_fault``. Rankers: the head, the learned re-ranker the agent loads
(``candidate_scorer.pt``: the bench's fit), each member of the 3-seed ensemble fit alone (their mean is the number to
quote: one fit moves by ~2 points with its seed) and the ensemble. Variants: constant velocity only, + the braking
leads, side contacts counted or not.

``bench/self_scoring.py``'s ``learned_nc_gate_perceived_own_path`` is the same gate judged by the scorer on the true
map; where that script's worlds file of the same perception exists, the report gives how often the two verdicts
agree per candidate (the map-free approximation's price).

``--true-vehicles`` (privileged, a diagnosis) replaces PIE's boxes by the log's frame-0 vehicle agents at their true
boxes and velocities (:func:`bench.self_scoring.vehicles_in_ego_frame`: what a perfect dense head would output), so
the same hypotheses run on perfect perception of the present: what better boxes could still give the veto.

``--known-failures`` (privileged, a diagnosis) adds vetoes that know each candidate's real multiplicative failures
(its sub-scores from the scoring: NC, DAC, DDC, TLC, alone and combined, and the map's three added to the box veto),
and, for comparison, the map side the agent could know: PIE's own BEV off-road verdict (the candidate set's
``off_drivable``, ``PIEConfig.drivable_check``'s) alone and added to the box veto.

    python bench/collision_veto.py --work /work/learn29 --threshold 0.3 --out bench/results/collision_veto.json
"""
from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path
from typing import Any, Dict, List, Optional

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.perception_files import check_perception_arguments, decode_tag, detections, perception, \
    perception_arguments  # noqa: E402
from bench.self_scoring import NC, vehicles_in_ego_frame, worlds_path  # noqa: E402

# name -> (lead brake, side contacts at fault); lead brake None: --lead-brake
VARIANTS = {"cv": (0.0, True), "cv_lead_brake": (None, True), "cv_lead_brake_no_lateral": (None, False)}


def history_row(cache) -> np.ndarray:
    """(1, 7) ego history of the current frame alone in its own rear-axle frame: all the veto's simulation reads
    (:func:`navsim_ext.pdm.ego_comfort.simulate_candidates` starts from the last row)."""
    return np.concatenate([np.zeros(3), cache.ego_state[3:7]])[None]


def vetoes(work: Path, scored: Dict[str, np.ndarray], kept: Optional[Dict[str, np.ndarray]], threshold: float,
           lead_brake: float, n: int) -> Dict[str, np.ndarray]:
    """(N, K) bool per :data:`VARIANTS` name: the candidate collides with PIE's boxes (one simulation per scene);
    ``kept`` None: with the log's true frame-0 vehicles instead (privileged)."""
    from tqdm import tqdm

    from bench.reranker_ceilings import metric_cache_paths
    from navsim_ext.pdm.cache import load_metric_cache
    from navsim_ext.pdm.ego_comfort import simulate_candidates
    from pie_agent.collision_veto import colliding_candidates

    tokens = [str(t) for t in scored["tokens"][:n]]
    paths = metric_cache_paths(work, tokens, ("metric_cache_v2",))
    out = {name: np.zeros(scored["epdms"][:n].shape, dtype=bool) for name in VARIANTS}
    for i, token in enumerate(tqdm(tokens, desc="collision veto", unit="scene")):
        cache = load_metric_cache(paths[token])
        candidates, history = scored["candidates"][i], history_row(cache)
        simulated = simulate_candidates(candidates, history)
        states, velocities = vehicles_in_ego_frame(cache) if kept is None else detections(kept, i, "dense_", threshold)
        head_path = candidates[int(scored["scores"][i].argmax())]
        for name, (brake, lateral) in VARIANTS.items():
            out[name][i] = colliding_candidates(candidates, history, states, velocities, head_path,
                                                lead_brake if brake is None else brake, lateral, simulated=simulated)
    return out


MULTIPLICATIVE = {"nc": "no_at_fault_collisions", "dac": "drivable_area_compliance",
                  "ddc": "driving_direction_compliance", "tlc": "traffic_light_compliance"}


def real_failures(subscores: np.ndarray) -> Dict[str, np.ndarray]:
    """(N, K) bool per :data:`MULTIPLICATIVE` short name: the candidate really fails that metric (``subscores``
    (N, K, 8) in SUBSCORE_NAMES order, from the scoring)."""
    from pie_agent.candidate_scorer import SUBSCORE_NAMES

    return {short: subscores[..., SUBSCORE_NAMES.index(name)] < 1.0 for short, name in MULTIPLICATIVE.items()}


def known_failure_vetoes(scored: Dict[str, np.ndarray], box_veto: np.ndarray, fails: Dict[str, np.ndarray],
                         n: int) -> Dict[str, np.ndarray]:
    """(N, K) bool per name: vetoes that know the candidates' real multiplicative failures (privileged; ``fails``:
    :func:`real_failures` of the first ``n`` scenes), and PIE's BEV off-road verdict, each alone and with
    ``box_veto`` (the ``cv_lead_brake`` variant)."""
    if "off_drivable" not in scored:
        raise SystemExit("the scored test set has no off_drivable (the BEV's off-road verdict): rerun the candidate "
                         "step of bench/learning.py --candidate-oracle to rewrite runs/candidates_<label>/test_set.npz")
    known_map = fails["dac"] | fails["ddc"] | fails["tlc"]
    off_road = np.asarray(scored["off_drivable"][:n]) > 0.5
    return {"known_nc": fails["nc"], "known_dac": fails["dac"], "known_nc_dac": fails["nc"] | fails["dac"],
            "known_multiplicative": fails["nc"] | known_map, "cv_lead_brake+known_dac": box_veto | fails["dac"],
            "cv_lead_brake+known_dac_ddc_tlc": box_veto | known_map, "bev_off_drivable": off_road,
            "cv_lead_brake+bev_off_drivable": box_veto | off_road}


def precision_recall(veto: np.ndarray, fails: Dict[str, np.ndarray]) -> Dict[str, List[float]]:
    """[precision, recall] of a (N, K) veto against the candidates' real NC failures and against any real
    multiplicative failure (``fails``: :func:`real_failures`)."""
    truth = {"nc": fails["nc"], "multiplicative": np.any(list(fails.values()), axis=0)}
    return {name: [round(float((veto & wrong).sum() / max(int(veto.sum()), 1)), 4),
                   round(float((veto & wrong).sum() / max(int(wrong.sum()), 1)), 4)] for name, wrong in truth.items()}


def rankers(work: Path, label: str, scored: Dict[str, np.ndarray], n: int) -> Dict[str, np.ndarray]:
    """(N, K) scores per ranker: the head, the bench's fit, each ensemble member alone, the ensemble."""
    import torch

    from pie_agent.candidate_scorer import load_scorer

    folder = work / "runs" / f"candidates_{label}_train"
    features = torch.as_tensor(scored["features"][:n], dtype=torch.float32)
    out = {"head": np.asarray(scored["scores"][:n], dtype=np.float64)}
    with torch.no_grad():
        out["learned"] = load_scorer(folder / "candidate_scorer.pt").eval()(features).numpy()
        ensemble_path = folder / "candidate_scorer_ensemble.pt"
        if ensemble_path.is_file():
            ensemble = load_scorer(ensemble_path).eval()
            for j, member in enumerate(ensemble.members):
                out[f"learned_fit{j}"] = member(features).numpy()
            out["learned_ensemble"] = ensemble(features).numpy()
    return out


def scorer_agreement(work: Path, args, vetoed: Dict[str, np.ndarray], n: int) -> Dict[str, Any]:
    """Per candidate, how often the map-free verdict of each variant equals the scorer's on the true map
    (``bench/self_scoring.py``'s own-path worlds of the same perception), where that file exists."""
    tag = decode_tag(None, args.lidar_velocity_search, args.lidar_velocity_refine)
    path = worlds_path(work, args.label, "metric_cache_v2", "dense_", args.threshold, n, tag)
    if not path.is_file():
        return {"worlds": str(path), "missing": True}
    with np.load(path) as saved:
        cv = np.nan_to_num(saved["world_perceived_cv"][..., NC], nan=1.0) < 1.0
        lead = np.nan_to_num(saved["world_perceived_own_path_lead_brake"][..., NC], nan=1.0) < 1.0
    truth = {"cv": cv, "cv_lead_brake": cv | lead, "cv_lead_brake_no_lateral": cv | lead}
    return {"worlds": str(path), **{name: {"agree": round(float((vetoed[name] == truth[name]).mean()), 4),
                                           "map_free_only": int((vetoed[name] & ~truth[name]).sum()),
                                           "scorer_only": int((~vetoed[name] & truth[name]).sum())}
                                    for name in VARIANTS}}


def evaluate(args) -> Dict[str, Any]:
    from bench.candidate_scorer_variants import scored_sets
    from navsim_ext.evaluation.compare import paired_score_difference
    from pie_agent.candidate_scorer import SUBSCORE_NAMES
    from pie_agent.collision_veto import veto_scores

    checkpoint, sets = scored_sets(args)
    test, work = sets["test"], Path(args.work)
    n = len(test["epdms"]) if not args.scenes else min(args.scenes, len(test["epdms"]))
    kept = None if args.true_vehicles else perception(work, args.label, checkpoint, args.preset, test,
                                                      lidar_search=args.lidar_velocity_search,
                                                      refine=args.lidar_velocity_refine)
    if kept is not None and "dense_agent_states" not in kept:
        raise SystemExit(f"{checkpoint}: no dense head's boxes (dense_agent_head=false): the veto reads them")
    started = time.perf_counter()
    vetoed = vetoes(work, test, kept, args.threshold, args.lead_brake, n)
    seconds = round(time.perf_counter() - started, 1)
    fails = real_failures(test["subscores"][:n])
    if args.known_failures:
        vetoed.update(known_failure_vetoes(test, vetoed["cv_lead_brake"], fails, n))
    tokens, rows, epdms = [str(t) for t in test["tokens"][:n]], np.arange(n), test["epdms"][:n]
    nc = test["subscores"][:n][..., SUBSCORE_NAMES.index("no_at_fault_collisions")]
    ep = test["subscores"][:n][..., SUBSCORE_NAMES.index("ego_progress")]
    report: Dict[str, Any] = {}
    for ranker, scores in rankers(work, args.label, test, n).items():
        plain = scores.argmax(axis=1)
        entry = {"test_epdms": round(100 * float(epdms[rows, plain].mean()), 2),
                 "nc": round(100 * float(nc[rows, plain].mean()), 1),
                 "ep": round(100 * float(ep[rows, plain].mean()), 1)}
        for name, veto in vetoed.items():
            pick = veto_scores(scores, veto).argmax(axis=1)
            entry[name] = {"test_epdms": round(100 * float(epdms[rows, pick].mean()), 2),
                           "nc": round(100 * float(nc[rows, pick].mean()), 1),
                           "ep": round(100 * float(ep[rows, pick].mean()), 1),
                           "scenes_changed": int((pick != plain).sum()),
                           "minus_plain": paired_score_difference(dict(zip(tokens, epdms[rows, pick])),
                                                                  dict(zip(tokens, epdms[rows, plain])))}
        report[ranker] = entry
        print(f"{ranker:18s} {entry['test_epdms']:6.2f}  " + "  ".join(
            f"{name} {entry[name]['test_epdms']:6.2f} ({entry[name]['scenes_changed']})" for name in vetoed),
            flush=True)
    fits = [key for key in report if key.startswith("learned_fit")]
    if fits:
        report["learned_fit_mean"] = {"test_epdms": round(float(np.mean([report[k]["test_epdms"] for k in fits])), 2),
                                      **{name: round(float(np.mean([report[k][name]["test_epdms"] for k in fits])), 2)
                                         for name in vetoed}}
    machine = {"python": platform.python_version(), "processor": platform.processor(), "torch_threads": args.threads}
    return {"benchmark": "collision_veto", "machine": machine,
            "work": str(args.work), "label": args.label, "checkpoint": checkpoint, "threshold": args.threshold,
            "lead_brake": args.lead_brake, "dense_velocity_lidar_search_m": args.lidar_velocity_search,
            "dense_velocity_lidar_refine_frames_back": args.lidar_velocity_refine, "test_scenes": n,
            "boxes": "true_vehicles (privileged)" if args.true_vehicles else "pie_dense",
            "veto_seconds": seconds, "vetoed_share": {name: round(float(v.mean()), 4) for name, v in vetoed.items()},
            "all_vetoed_scenes": {name: int(v.all(axis=1).sum()) for name, v in vetoed.items()},
            "precision_recall": {name: precision_recall(v, fails) for name, v in vetoed.items()},
            "test_head_epdms": report["head"]["test_epdms"],
            "test_oracle_epdms": round(100 * float(epdms.max(axis=1).mean()), 2), "picks": report,
            "scorer_agreement": {"skipped": "--true-vehicles"} if args.true_vehicles
            else scorer_agreement(work, args, vetoed, n)}


def main(argv: List[str] = None) -> int:
    from bench.candidate_scorer_variants import work_folder_arguments, write_result

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    work_folder_arguments(parser)
    perception_arguments(parser)
    parser.add_argument("--lead-brake", type=float, default=3.0, metavar="A",
                        help="m/s^2 the leads along the head's pick brake at in the second hypothesis")
    parser.add_argument("--true-vehicles", action="store_true",
                        help="privileged diagnosis: the log's frame-0 vehicles at their true boxes and velocities "
                        "instead of PIE's boxes")
    parser.add_argument("--known-failures", action="store_true",
                        help="privileged diagnosis: add vetoes that know the candidates' real NC / DAC / DDC / TLC "
                        "failures, and PIE's BEV off-road verdict for comparison")
    parser.add_argument("--scenes", type=int, default=0, help="only the first N test scenes (0: all)")
    parser.add_argument("--out", default=str(ROOT / "bench" / "results" / "collision_veto.json"))
    args = parser.parse_args(argv)
    check_perception_arguments(args)
    if args.true_vehicles and (args.lidar_velocity_search is not None or args.lidar_velocity_refine):
        raise SystemExit("--true-vehicles takes the log's true velocities: --lidar-velocity-search / "
                         "--lidar-velocity-refine choose PIE's boxes' and cannot go with it")
    if not (np.isfinite(args.lead_brake) and args.lead_brake > 0.0) or args.scenes < 0:
        raise SystemExit(f"--lead-brake {args.lead_brake} must be a finite deceleration > 0, --scenes {args.scenes} "
                         ">= 0")
    write_result(evaluate(args), args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
