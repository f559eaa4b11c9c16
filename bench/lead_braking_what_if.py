"""How much of a planner's gap to the perfect selector is knowable from its inputs? The lead vehicle's what-if.

In the synthetic world a lead vehicle brakes with probability 1/2, 0.2-3 s after the current frame: nothing the
planner sees (cameras, LiDAR, ego history) tells the two futures apart, while the human log replay reacts to the one
that happens. This script writes every test log again with the *other* future of its lead
(:mod:`navsim_ext.synthetic.what_if`: same history frames, checked; logs without a lead unchanged), scores the same
candidate trajectories in that twin world and compares, per scene:

- ``oracle``: the best candidate in the future that happened (what ``--candidate-oracle`` reports);
- ``hedged_oracle``: the candidate with the best mean EPDMS over the two futures, scored in the one that happened -
  the best any selector over these candidates can do without knowing whether the lead brakes (both futures are
  equally likely, so this is the Bayes choice; one draw of the brake stands in for its distribution, and other
  unobservable futures - a pedestrian's decision to cross, say - are not separated, so it is still an upper bound);
- every pick of the candidate step (the head's, the re-rankers' of ``matrix.npz``) in both futures.

``oracle - hedged_oracle`` is what knowing the lead's future is worth; ``hedged_oracle - pick`` is the part of a
pick's gap its inputs could close.

    python bench/lead_braking_what_if.py --world /work/learn12/world --candidates /work/probe12/runs/candidates_t0

Prints a table and writes ``bench/results/lead_braking_what_if.json``. A rerun with the same ``--work`` keeps its
metric cache and per-candidate scores (resumes); remove the folder after changing the generator.
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any, Dict, List, Mapping

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

GROUPS = ("all", "lead_brakes", "lead_drives_on", "no_lead")  # the lead's future as it happened in the test log
_NOT_PICKS = ("tokens", "test_epdms", "scores", "off")  # arrays of a candidate step's matrix.npz that are no pick


def hedged_choice(actual: np.ndarray, twin: np.ndarray, lead: np.ndarray) -> np.ndarray:
    """(N,) index of the candidate with the best mean EPDMS over the two futures where the scene has a lead
    (``lead`` (N,) bool), the best in its only future elsewhere. actual, twin: (N, K) EPDMS."""
    return np.where(lead[:, None], 0.5 * (actual + twin), actual).argmax(axis=1)


def what_if_report(actual: np.ndarray, twin: np.ndarray, lead: np.ndarray, brakes: np.ndarray,
                   picks: Mapping[str, np.ndarray]) -> Dict[str, Any]:
    """Percent EPDMS per group (:data:`GROUPS`) of the oracle, the hedged oracle and each pick ((N,) candidate index)
    in the future that happened and in its twin; ``*_points_of_all``: a group's share of the all-scene mean.
    actual, twin: (N, K) EPDMS; lead: (N,) the scene has a lead vehicle; brakes: (N,) it brakes in the test log."""
    if actual.shape != twin.shape or lead.shape != (len(actual),) or brakes.shape != lead.shape:
        raise ValueError(f"what_if_report: shapes actual {actual.shape}, twin {twin.shape}, lead {lead.shape}, "
                         f"brakes {brakes.shape} do not match")
    if np.any(brakes & ~lead):
        raise ValueError("what_if_report: a scene without a lead vehicle is marked as one whose lead brakes")
    rows = np.arange(len(actual))
    choices = {"oracle": actual.argmax(axis=1), "hedged_oracle": hedged_choice(actual, twin, lead), **picks}
    masks = {"all": np.ones(len(actual), bool), "lead_brakes": brakes, "lead_drives_on": lead & ~brakes,
             "no_lead": ~lead}
    report: Dict[str, Any] = {}
    for group in GROUPS:
        mask = masks[group]
        entry: Dict[str, Any] = {"scenes": int(mask.sum())}
        if mask.any():
            for name, choice in choices.items():
                happened, other = actual[rows, choice][mask], twin[rows, choice][mask]
                entry[name] = {"epdms": round(100 * float(happened.mean()), 2),
                               "twin_epdms": round(100 * float(other.mean()), 2),
                               "points_of_all": round(100 * float(happened.sum()) / len(actual), 2)}
            entry["knowing_the_lead_is_worth"] = round(entry["oracle"]["epdms"] - entry["hedged_oracle"]["epdms"], 2)
            entry["knowable_gap"] = {name: round(entry["hedged_oracle"]["epdms"] - entry[name]["epdms"], 2)
                                     for name in picks}
        report[group] = entry
    return report


def _picks(candidates: Path, test: Mapping[str, np.ndarray]) -> Dict[str, np.ndarray]:
    """The head's pick and every pick array of the candidate step's ``matrix.npz`` (when there is one)."""
    picks = {"head": np.asarray(test["scores"]).argmax(axis=1)}
    matrix = candidates / "matrix.npz"
    if matrix.is_file():
        with np.load(matrix) as data:
            if [str(t) for t in data["tokens"]] != [str(t) for t in test["tokens"]]:
                raise ValueError(f"{matrix}: its tokens are not those of {candidates / 'test_set.npz'}")
            picks.update({k: data[k] for k in data.files if k not in _NOT_PICKS and data[k].ndim == 1})
    return picks


def _scene_rows(world: Path, tokens: List[str]) -> Dict[str, dict]:
    path = world / "metadata" / "scenes.csv"
    with open(path, newline="", encoding="utf-8") as handle:
        rows = {row["token"]: row for row in csv.DictReader(handle)}
    missing = [t for t in tokens if t not in rows]
    if missing:
        raise ValueError(f"{len(missing)} candidate token(s) are not scenes of {path}, e.g. {missing[0]}")
    return rows


def evaluate(args) -> Dict[str, Any]:
    from navsim_ext.evaluation import SceneSplit
    from navsim_ext.pdm.caching import cache_split
    from navsim_ext.synthetic.what_if import write_twin_world
    from pie_agent.candidate_selection import CandidateSet, score_candidates
    from pie_agent.pipeline import split_filter

    world, candidates, work = Path(args.world), Path(args.candidates), Path(args.work)
    test_path = candidates / args.set
    if not test_path.is_file():
        raise FileNotFoundError(f"{test_path} is missing: --candidates must be a candidate step's folder "
                                "(bench/learning.py --candidate-oracle: <out>/runs/candidates_t<k>, or its _train "
                                "folder with --set training_set.npz)")
    with np.load(test_path) as data:
        test = {k: data[k] for k in data.files}
    tokens = [str(t) for t in test["tokens"]]
    scenes = _scene_rows(world, tokens)
    picks = _picks(candidates, test) if args.set == "test_set.npz" else {"head": test["scores"].argmax(axis=1)}
    start = time.perf_counter()
    twin_root = work / "world"
    rows = write_twin_world(world, twin_root, [scenes[t]["log_name"] for t in tokens], lead_braking="flipped")
    twin_rows = {row["token"]: row for row in rows}
    written_s = time.perf_counter() - start
    os.environ["NUPLAN_MAPS_ROOT"] = str(twin_root / "maps")  # the same maps as the world's, written beside the logs
    split = SceneSplit(navsim_log_path=str(twin_root / "navsim_logs" / "synthetic"),
                       scene_filter=split_filter(world, args.split))
    worker = "sequential" if args.workers <= 1 else "process"
    built = cache_split(split, str(work / "metric_cache_v2"), worker=worker, num_workers=args.workers, version="v2")
    if built["failed"]:
        raise RuntimeError(f"metric caching of the what-if logs failed for {len(built['failed'])} scenes: "
                           f"{dict(list(built['failed'].items())[:3])}")
    found = CandidateSet(tokens=tokens, candidates=test["candidates"], scores=test["scores"],
                         off_drivable=test["off_drivable"], features=test["features"])
    twin = score_candidates(found, work / "candidates", str(work / "metric_cache_v2"), split, worker, args.workers,
                            resume=True)  # a rerun continues the per-candidate journals
    lead = np.array([bool(twin_rows[t]["lead_vehicle"]) for t in tokens])
    brakes = lead & ~np.array([bool(twin_rows[t]["lead_brake_planned"]) for t in tokens])  # the twin is flipped
    actual = np.asarray(test["epdms"], dtype=np.float64)
    report = what_if_report(actual, twin, lead, brakes, picks)
    np.savez(work / "what_if_scenes.npz", tokens=np.asarray(tokens), epdms=actual, twin_epdms=twin, lead=lead,
             brakes=brakes, hedged_choice=hedged_choice(actual, twin, lead), **picks)  # per scene, for a closer look
    return {"benchmark": "lead_braking_what_if",
            "machine": {"python": platform.python_version(), "processor": platform.processor(),
                        "cpus": os.cpu_count()},
            "world": str(world), "candidates": str(candidates), "set": args.set, "split": args.split,
            "scenes": len(tokens), "candidates_per_scene": int(actual.shape[1]),
            "scenes_with_a_lead": int(lead.sum()), "leads_braking_in_the_test_logs": int(brakes.sum()),
            # sanity: logs without a lead are written unchanged, so their candidates score the same in both
            "no_lead_scenes_scored_differently": int((np.abs(actual - twin).max(axis=1)[~lead] > 1e-9).sum()),
            "groups": report, "seconds": {"write_twin_logs": round(written_s, 1),
                                          "total": round(time.perf_counter() - start, 1)}}


def print_table(result: Mapping[str, Any]) -> None:
    groups = result["groups"]
    names = [k for k in groups["all"] if isinstance(groups["all"][k], dict) and "epdms" in groups["all"][k]]
    print(f"{'EPDMS (twin)':24s}" + "".join(f"{g + ' (' + str(groups[g]['scenes']) + ')':>26s}" for g in GROUPS))
    for name in names:
        cells = [f"{groups[g][name]['epdms']:6.2f} ({groups[g][name]['twin_epdms']:6.2f})" if name in groups[g] else "-"
                 for g in GROUPS]
        print(f"{name:24s}" + "".join(f"{c:>26s}" for c in cells))
    print("knowing the lead's future is worth " +
          ", ".join(f"{g} {groups[g].get('knowing_the_lead_is_worth', '-')}" for g in GROUPS))


def main(argv: List[str] = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--world", required=True, help="the synthetic world the candidates' test scenes come from")
    parser.add_argument("--candidates", required=True,
                        help="a candidate step's test folder (test_set.npz, optionally matrix.npz)")
    parser.add_argument("--work", default=None, help="twin logs, metric cache, scores; default <candidates>/what_if")
    parser.add_argument("--set", default="test_set.npz",
                        help="the scored set in --candidates: test_set.npz, or training_set.npz of a _train folder "
                             "(then only the head's pick is compared; the twin scores can relabel a re-ranker's fit)")
    parser.add_argument("--split", default="test",
                        help="the world's split file the candidates come from (synthetic_<split>.yaml): test / train")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", default=str(ROOT / "bench" / "results" / "lead_braking_what_if.json"))
    args = parser.parse_args(argv)
    args.work = args.work or str(Path(args.candidates) / "what_if")
    result = evaluate(args)
    print_table(result)
    Path(args.out).write_text(json.dumps(result, indent=1))
    print(f"-> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
