"""What the self-scoring rule needs from the map: bench/self_scoring.py's rule (the mean EPDMS of two worlds, the
objects at constant velocity and the leads braking) with each map-side term of its worlds removed, or replaced by
what PIE itself predicts, on an existing ``bench/learning.py --candidate-oracle`` work folder.

The rule scores every candidate with our PDM scorer in worlds of PIE's boxes - and the *true* map: DAC, DDC, TLC and
LK come from the map's polygons, lanes and lights, and EP from the progress along the map's route. An agent has no
map, so those five terms are what a self-scoring agent would have to predict. Per object source of the worlds file
(``--sources``; ``perceived_own_path``: PIE's boxes with the leads along the head's own pick), the rule is recomposed
from the worlds' sub-scores (EPDMS = NC * DAC * DDC * TLC * (5 EP + 5 TTC + 2 LK + 2 HC) / 14; checked against the
worlds' own score) and picks with:

- ``rule``: every term from the worlds (self_scoring.py's ``<source>_rule``);
- ``drop_<term>``: that term taken as 1 (the rule ignores it);
- ``pred_<term>``: that term replaced by the learned re-ranker's sub-score head (``candidate_scorer_subscores.pt``,
  sigmoid of its output: what PIE predicts from its own BEV, boxes and LiDAR columns, no map);
- ``pred_map``: DAC, DDC, TLC and LK predicted together; ``pred_map_ep``: and EP too - the rule with no map term
  left (its NC and TTC still come from worlds whose at-fault rules read the map's lanes);
- ``bev_dac``: DAC from PIE's BEV off-road verdict (the candidate set's ``off_drivable`` > 0, the drivable check's).

HC needs no map (the candidate and the ego history) and stays the worlds'. Every pick is scored by the candidate's
real EPDMS, paired against the full rule and against the 3-seed re-ranker ensemble the agent can load. The report
also gives how well each map-free DAC predictor ranks the candidates that really fail DAC (AUC).

    python bench/self_scoring.py --work /work/learn33 --threshold 0.3 --lidar-velocity-search 5 --lidar-velocity-refine 1
    python bench/map_side_rules.py --work /work/learn33 --threshold 0.3 --lidar-velocity-search 5 \\
        --lidar-velocity-refine 1 --out bench/results/map_side_rules.json
"""
from __future__ import annotations

import argparse
import platform
import sys
from pathlib import Path
from typing import Any, Dict, List, Mapping

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.perception_files import check_perception_arguments, decode_tag, perception_arguments  # noqa: E402
from bench.reranker_ceilings import WORLD_KEYS  # noqa: E402

MULTIPLICATIVE = ("no_at_fault_collisions", "drivable_area_compliance", "driving_direction_compliance",
                  "traffic_light_compliance")
WEIGHTED = ("ego_progress", "time_to_collision_within_bound", "lane_keeping", "history_comfort")
SHORT = {"dac": "drivable_area_compliance", "ddc": "driving_direction_compliance", "tlc": "traffic_light_compliance",
         "lk": "lane_keeping", "ep": "ego_progress"}  # the map-side terms, by their short names
MAP_TERMS = ("dac", "ddc", "tlc", "lk")


def compose_epdms(terms: Mapping[str, np.ndarray]) -> np.ndarray:
    """EPDMS from its eight sub-scores, each (N, K) (keys: :data:`MULTIPLICATIVE` + :data:`WEIGHTED`) -> (N, K):
    the product of the multiplicative terms times the weighted mean of EP, TTC, LK and HC with the scorer's weights
    (``PDMScorerConfig.weighted_metrics_array``; EC is not part of the scorer's score - which is why this is not
    :func:`pie_agent.candidate_scorer.composed_epdms`: the re-ranker's composition counts EC as 1)."""
    from navsim_ext.pdm.config import PDMScorerConfig

    weights = PDMScorerConfig().weighted_metrics_array[:4]
    product = np.prod([terms[name] for name in MULTIPLICATIVE], axis=0)
    weighted = sum(w * terms[name] for w, name in zip(weights, WEIGHTED)) / weights.sum()
    return product * weighted


def world_terms(world: np.ndarray) -> Dict[str, np.ndarray]:
    """A world's rows (N, K, len(WORLD_KEYS)) -> {sub-score name: (N, K)} for :func:`compose_epdms` (NaN as 0)."""
    return {name: np.nan_to_num(world[..., WORLD_KEYS.index(name)]) for name in MULTIPLICATIVE + WEIGHTED}


def rule_scores(cv: np.ndarray, lead: np.ndarray, replace: Mapping[str, np.ndarray]) -> np.ndarray:
    """The rule's score (N, K): the mean over the two worlds' rows (N, K, len(WORLD_KEYS)) of the EPDMS recomposed
    with the terms in ``replace`` (short name -> (N, K), the same in both worlds) instead of the worlds' own."""
    replaced = {SHORT[key]: value for key, value in replace.items()}
    return 0.5 * sum(compose_epdms({**world_terms(world), **replaced}) for world in (cv, lead))


def auc(score: np.ndarray, positive: np.ndarray) -> float:
    """The probability that a positive (e.g. a candidate that fails DAC) scores above a negative (ties count half),
    the Mann-Whitney AUC; NaN when either class is empty."""
    from scipy.stats import rankdata

    score, positive = np.ravel(score).astype(np.float64), np.ravel(positive).astype(bool)
    n_pos, n_neg = int(positive.sum()), int((~positive).sum())
    if not n_pos or not n_neg:
        return float("nan")
    ranks = rankdata(score)
    return float((ranks[positive].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg))


def rule_variants(cv: np.ndarray, lead: np.ndarray, predicted: Mapping[str, np.ndarray],
                  off_drivable: np.ndarray) -> Dict[str, np.ndarray]:
    """Variant name -> the rule's score (N, K) for one object source (module docstring's list); ``predicted``:
    short name -> the sub-score head's (N, K) prediction of that term."""
    ones = np.ones(cv.shape[:2])
    out = {"rule": rule_scores(cv, lead, {})}
    for key in MAP_TERMS:
        out[f"drop_{key}"] = rule_scores(cv, lead, {key: ones})
    for key in MAP_TERMS + ("ep",):
        out[f"pred_{key}"] = rule_scores(cv, lead, {key: predicted[key]})
    out["pred_map"] = rule_scores(cv, lead, {key: predicted[key] for key in MAP_TERMS})
    out["pred_map_ep"] = rule_scores(cv, lead, {key: predicted[key] for key in MAP_TERMS + ("ep",)})
    out["bev_dac"] = rule_scores(cv, lead, {"dac": (off_drivable <= 0).astype(np.float64)})
    return out


def predicted_subscores(path: Path, features: np.ndarray) -> Dict[str, np.ndarray]:
    """Short name -> (N, K) sigmoid of the sub-score head of the re-ranker file ``path`` for the map-side terms."""
    import torch

    from pie_agent.candidate_scorer import SUBSCORE_NAMES, load_scorer

    scorer = load_scorer(path)
    if getattr(scorer, "num_subscores", 0) < len(SUBSCORE_NAMES):
        raise SystemExit(f"{path}: no sub-score heads (refit it with --subscores)")
    with torch.no_grad():
        _, subscores = scorer.outputs(torch.as_tensor(features, dtype=torch.float32))
    values = subscores.sigmoid().numpy().astype(np.float64)
    return {key: values[..., SUBSCORE_NAMES.index(name)] for key, name in SHORT.items()}


def evaluate(args) -> Dict[str, Any]:
    import torch

    from bench.perception_files import HEADS
    from bench.self_scoring import worlds_path
    from navsim_ext.evaluation.compare import paired_score_difference
    from pie_agent.candidate_scorer import SUBSCORE_NAMES, load_scorer

    work = Path(args.work)
    scored = work / "runs" / f"candidates_{args.label}" / "test_set.npz"
    if not scored.is_file():  # self_scoring's worlds are made from this set: without it there are none to read
        raise SystemExit(f"{scored}: no scored test set - run bench/learning.py --candidate-oracle and "
                         "bench/self_scoring.py on that folder first")
    torch.set_num_threads(args.threads)
    with np.load(scored) as saved:  # the test set alone: the training scenes are not read here
        test = {key: saved[key] for key in saved.files}
    n = len(test["epdms"]) if not args.scenes else min(args.scenes, len(test["epdms"]))
    tag = decode_tag(None, args.lidar_velocity_search, args.lidar_velocity_refine)
    path = worlds_path(work, args.label, "metric_cache_v2", HEADS[args.boxes], args.threshold, n, tag)
    if not path.is_file():
        raise SystemExit(f"{path}: no stored worlds - run bench/self_scoring.py on {work} with the same --threshold, "
                         "--boxes, --scenes and LiDAR velocity options first")
    with np.load(path) as saved:
        if [str(t) for t in saved["tokens"]] != [str(t) for t in test["tokens"][:n]] or \
                not np.array_equal(saved["candidates"], test["candidates"][:n]):
            raise SystemExit(f"{path}: its scenes or candidates are not {work}'s scored test set (rerun self_scoring)")
        worlds = {key[6:]: saved[key] for key in saved.files if key.startswith("world_")}
    for source in args.sources:
        if f"{source}_cv" not in worlds:
            raise SystemExit(f"{path}: no worlds of source {source!r}; it has "
                             f"{sorted({k.rsplit('_', 1)[0] for k in worlds if k.endswith('_cv')})}")
    train_folder = work / "runs" / f"candidates_{args.label}_train"
    features = test["features"][:n]
    predicted = predicted_subscores(train_folder / "candidate_scorer_subscores.pt", features)
    with torch.no_grad():
        ensemble = load_scorer(train_folder / "candidate_scorer_ensemble.pt")(
            torch.as_tensor(features, dtype=torch.float32)).numpy()
    rows, epdms, scores = np.arange(n), test["epdms"][:n], test["scores"][:n]
    subscores, off = test["subscores"][:n], test["off_drivable"][:n]
    chosen = {"head": scores.argmax(axis=1), "ensemble": ensemble.argmax(axis=1), "oracle": epdms.argmax(axis=1)}
    worst = 0.0
    for source in args.sources:
        cv, lead = worlds[f"{source}_cv"], worlds[f"{source}_lead_brake"]
        for world in (cv, lead):  # the recomposition must be the scorer's own score
            own = np.nan_to_num(world[..., WORLD_KEYS.index("pdm_score")])
            worst = max(worst, float(np.abs(compose_epdms(world_terms(world)) - own).max()))
        for name, value in rule_variants(cv, lead, predicted, off).items():
            chosen[f"{source}_{name}"] = np.argmax(value + 1e-6 * scores, axis=1)  # ties: the head's score
    if worst > 1e-9:
        raise SystemExit(f"{path}: the recomposed EPDMS differs from the worlds' score by {worst:g}")
    tokens = [str(t) for t in test["tokens"][:n]]
    picked = {name: epdms[rows, index] for name, index in chosen.items()}

    def paired(a: np.ndarray, b: np.ndarray) -> Dict[str, float]:
        return paired_score_difference(dict(zip(tokens, a)), dict(zip(tokens, b)))

    shown = {key: SUBSCORE_NAMES.index(name) for key, name in (
        ("nc", "no_at_fault_collisions"), ("dac", "drivable_area_compliance"), ("ep", "ego_progress"))}
    report = {}
    for name, index in chosen.items():
        entry = {"test_epdms": round(100 * float(picked[name].mean()), 2),
                 **{key: round(100 * float(np.nanmean(subscores[rows, index, column])), 1)
                    for key, column in shown.items()}}
        source = next((s for s in args.sources if name.startswith(f"{s}_")), None)
        if source is not None:
            entry["minus_rule"] = paired(picked[name], picked[f"{source}_rule"])
            entry["minus_ensemble"] = paired(picked[name], picked["ensemble"])
        report[name] = entry
    dac_fails = subscores[..., shown["dac"]] < 1.0
    return {"benchmark": "map_side_rules", "machine": {"python": platform.python_version(),
                                                       "processor": platform.processor(), "torch_threads": args.threads},
            "work": str(work), "label": args.label, "worlds": str(path),
            "threshold": args.threshold, "boxes": args.boxes, "scenes": n, "sources": list(args.sources),
            "test_head_epdms": report["head"]["test_epdms"], "test_oracle_epdms": report["oracle"]["test_epdms"],
            "recomposition_max_error": worst, "picks": report,
            "dac_predictors": {"candidates_failing_dac": round(float(dac_fails.mean()), 4),
                               "auc_bev_off_drivable_count": round(auc(off, dac_fails), 4),
                               "auc_subscore_head": round(auc(-predicted["dac"], dac_fails), 4)}}


def main(argv: List[str] = None) -> int:
    from bench.candidate_scorer_variants import write_result

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--work", required=True, help="the --out folder of a bench/learning.py --candidate-oracle run "
                        "that bench/self_scoring.py has run on")
    parser.add_argument("--label", default="t0", help="which inference's candidates (t<start>)")
    parser.add_argument("--threads", type=int, default=2)
    perception_arguments(parser)
    parser.add_argument("--boxes", choices=("dense", "query"), default="dense", help="whose boxes the worlds hold")
    parser.add_argument("--sources", default="perceived_own_path,perceived,true",
                        help="comma-separated object sources of the worlds file to recompose")
    parser.add_argument("--scenes", type=int, default=0, help="only the first N test scenes (0: all), as in "
                        "the self_scoring run that wrote the worlds")
    parser.add_argument("--out", default=str(ROOT / "bench" / "results" / "map_side_rules.json"))
    args = parser.parse_args(argv)
    check_perception_arguments(args)
    args.sources = tuple(s for s in args.sources.split(",") if s)
    if not args.sources or args.scenes < 0:
        raise SystemExit(f"--sources {args.sources!r} must name at least one source, --scenes {args.scenes} >= 0")
    write_result(evaluate(args), args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
