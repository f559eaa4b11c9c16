"""Does a learned failure model pick better than the collision veto? A per-candidate gate fitted on the training
scenes of an existing ``bench/learning.py --candidate-oracle`` work folder, no retraining, no rescoring.

The veto (:mod:`pie_agent.collision_veto`) says yes or no per candidate and is right about 45 % of the times it says
yes. Everything it computes is graded, though: how soon the contact comes, how sure PIE is of the box, whether it
needs a braking lead or a side contact. This script hands all of it to a model and lets the training scenes, whose
every candidate the scorer has judged, say how to use it:

- **contact columns** (:func:`contact_columns`): for PIE's dense boxes at the confidences :data:`THRESHOLDS`, under
  each :data:`BRAKES` hypothesis (0: constant velocity; b: the leads along the head's pick braking at b m/s^2), with
  and without side contacts, the first at-fault contact (:func:`pie_agent.collision_veto.contact_times`) as an
  urgency ``1 - t / 4.1 s`` (0: none) and a flag; then the number of boxes and of leads at each confidence;
- **the gate**: a two-layer MLP, binary cross-entropy against the candidate's real NC < 1, reading those columns and
  the re-ranker's own features, ``--gate-seeds`` fits averaged (:func:`gate_probability`);
- **the pick**: the veto first (threshold 0.5, leads braking at 3 m/s^2: the agent's), then the re-ranker
  ensemble's log-probability plus ``lambda * log(1 - p)``; ``lambda`` is chosen by a ``--folds``-fold
  cross-validation on the training scenes (each fold's ensemble and gate fitted on the other folds) and then used
  on the test scenes with the folder's own ensemble (``candidate_scorer_ensemble.pt``); lambda 0 is the veto alone;
- **the columns as re-ranker inputs**: the ensemble refitted with the contact columns appended, against a refit
  without them with the same seeds, each with and without the veto.

    python bench/failure_gate.py --work /work/learn29 --out bench/results/failure_gate_height_bands.json
"""
from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path
from typing import Any, Callable, Dict, List

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.collision_veto import history_row  # noqa: E402  (after the path: run from a checkout)
from bench.perception_files import detections, perception  # noqa: E402

THRESHOLDS = (0.3, 0.5, 0.7)  # sigmoid(logit) of the dense boxes each group of columns believes in
BRAKES = (0.0, 1.5, 3.0, 5.0)  # m/s^2 of the leads; 0 = constant velocity only
HORIZON = 4.1  # s: a contact later than the scorer's last state cannot happen; urgency 0
VETO = (THRESHOLDS.index(0.5), BRAKES.index(3.0))  # the agent's veto: boxes at 0.5, leads braking at 3 m/s^2
LAMBDAS = (0.0, 0.25, 0.5, 1.0, 2.0, 4.0)


def contact_columns(work: Path, scored: Dict[str, np.ndarray], kept: Dict[str, np.ndarray]) -> Dict[str, np.ndarray]:
    """``times`` (N, K, len(THRESHOLDS), len(BRAKES), 2) seconds of the first at-fault contact (inf: none; last
    axis: side contacts counted, not counted), ``boxes`` and ``leads`` (N, len(THRESHOLDS)) counts; one LQR +
    bicycle simulation per scene."""
    from tqdm import tqdm

    from bench.reranker_ceilings import metric_cache_paths
    from navsim_ext.pdm.cache import load_metric_cache
    from navsim_ext.pdm.ego_comfort import simulate_candidates
    from pie_agent.collision_veto import contact_times, own_path_leads

    tokens = [str(t) for t in scored["tokens"]]
    paths = metric_cache_paths(work, tokens, ("metric_cache_v2", "metric_cache_scorer_train_v2"))
    n, k = scored["epdms"].shape
    times = np.full((n, k, len(THRESHOLDS), len(BRAKES), 2), np.inf)
    boxes, leads = np.zeros((n, len(THRESHOLDS))), np.zeros((n, len(THRESHOLDS)))
    for i, token in enumerate(tqdm(tokens, desc="contact columns", unit="scene", mininterval=5)):
        candidates, history = scored["candidates"][i], history_row(load_metric_cache(paths[token]))
        simulated = simulate_candidates(candidates, history)
        head_path = candidates[int(scored["scores"][i].argmax())]
        for a, threshold in enumerate(THRESHOLDS):
            states, velocities = detections(kept, i, "dense_", threshold)
            boxes[i, a], leads[i, a] = len(states), own_path_leads(states, head_path).sum()
            for side, lateral in enumerate((True, False)):
                times[i, :, a, :, side] = contact_times(candidates, history, states, velocities, head_path, BRAKES,
                                                        lateral, simulated=simulated).T
    return {"times": times, "boxes": boxes, "leads": leads}


def column_matrix(contacts: Dict[str, np.ndarray]) -> np.ndarray:
    """:func:`contact_columns` -> (N, K, C) float32 model inputs: urgencies, flags, box and lead counts."""
    times = contacts["times"]
    n, k = times.shape[:2]
    found = np.isfinite(times)
    urgency = np.where(found, 1.0 - np.minimum(times, HORIZON) / HORIZON, 0.0)
    counts = np.concatenate([contacts["boxes"] / 10.0, contacts["leads"]], axis=1)
    return np.concatenate([urgency.reshape(n, k, -1), found.reshape(n, k, -1),
                           np.repeat(counts[:, None], k, axis=1)], axis=-1).astype(np.float32)


def vetoed(contacts: Dict[str, np.ndarray]) -> np.ndarray:
    """(N, K) bool: the agent's veto (:data:`VETO`, side contacts counted) from the same columns."""
    return np.isfinite(contacts["times"][:, :, VETO[0], [0, VETO[1]], 0]).any(axis=-1)


def fit_gate(x: np.ndarray, failed: np.ndarray, seed: int, epochs: int = 300, hidden: int = 64
             ) -> Callable[[np.ndarray], np.ndarray]:
    """A two-layer MLP on standardised (N, K, C) inputs against (N, K) bool failures, full-batch AdamW ->
    a function (M, K, C) -> (M, K) failure probabilities."""
    import torch

    torch.manual_seed(seed)
    flat = torch.from_numpy(x.reshape(-1, x.shape[-1]))
    target = torch.from_numpy(failed.reshape(-1).astype(np.float32))
    mean, scale = flat.mean(dim=0), flat.std(dim=0) + 1e-3
    net = torch.nn.Sequential(torch.nn.Linear(flat.shape[1], hidden), torch.nn.ReLU(), torch.nn.Linear(hidden, hidden),
                              torch.nn.ReLU(), torch.nn.Linear(hidden, 1))
    optimizer = torch.optim.AdamW(net.parameters(), lr=3e-3, weight_decay=1e-4)
    for _ in range(epochs):
        loss = torch.nn.functional.binary_cross_entropy_with_logits(net((flat - mean) / scale)[:, 0], target)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()

    def probability(z: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            logits = net((torch.from_numpy(z.reshape(-1, z.shape[-1])) - mean) / scale)[:, 0]
        return logits.sigmoid().numpy().reshape(z.shape[:-1])
    return probability


def gate_probability(x: np.ndarray, failed: np.ndarray, z: np.ndarray, seeds: int, epochs: int) -> np.ndarray:
    """The mean failure probability of ``z`` over ``seeds`` :func:`fit_gate` fits on ``x``."""
    return np.mean([fit_gate(x, failed, seed, epochs)(z) for seed in range(seeds)], axis=0)


def gated_pick(rank: np.ndarray, veto: np.ndarray, probability: np.ndarray, lam: float) -> np.ndarray:
    """(M,) the pick of each scene: the veto first, then rank + ``lam`` * log(1 - p)."""
    from pie_agent.collision_veto import veto_scores

    safe = np.log1p(-np.minimum(probability, 1.0 - 1e-6))
    return veto_scores(rank + lam * safe, veto).argmax(axis=1)


def gated_picks(rank: np.ndarray, veto: np.ndarray, probability: np.ndarray, epdms: np.ndarray) -> Dict[str, float]:
    """Mean EPDMS (percent) of :func:`gated_pick` per ``lambda`` of :data:`LAMBDAS` and of the plain ranking
    (``no_veto``)."""
    rows = np.arange(len(rank))
    out = {f"{lam:g}": 100 * float(epdms[rows, gated_pick(rank, veto, probability, lam)].mean()) for lam in LAMBDAS}
    return {**out, "no_veto": 100 * float(epdms[rows, rank.argmax(axis=1)].mean())}


def ensemble_rank(features_train, epdms_train, features, members: int, seed: int, epochs: int) -> np.ndarray:
    """(M, K) log-probabilities of a :func:`pie_agent.candidate_scorer.fit_ensemble` fit on the training part."""
    import torch

    from pie_agent.candidate_scorer import fit_ensemble

    ensemble = fit_ensemble(features_train, epdms_train, members=members, seed=seed, epochs=epochs).scorer
    with torch.no_grad():
        return ensemble(torch.from_numpy(np.asarray(features, dtype=np.float32))).numpy()


def auc(score: np.ndarray, positive: np.ndarray) -> float:
    """Area under the ROC curve of ``score`` for the bool ``positive`` (ties count half)."""
    from scipy.stats import rankdata

    score, positive = np.ravel(score), np.ravel(positive).astype(bool)
    ranks, hits = rankdata(score), positive.sum()
    return float((ranks[positive].sum() - hits * (hits + 1) / 2) / max(hits * (~positive).sum(), 1))


def against_nc(veto: np.ndarray, failed: np.ndarray) -> Dict[str, float]:
    caught = float((veto & failed).sum())
    return {"vetoed_share": round(float(veto.mean()), 4), "nc_failure_share": round(float(failed.mean()), 4),
            "recall": round(caught / max(failed.sum(), 1), 3), "precision": round(caught / max(veto.sum(), 1), 3)}


def evaluate(args) -> Dict[str, Any]:
    from bench.candidate_scorer_variants import scored_sets
    from bench.collision_veto import rankers
    from navsim_ext.evaluation.compare import paired_score_difference
    from pie_agent.candidate_scorer import SUBSCORE_NAMES

    started = time.perf_counter()
    checkpoint, sets = scored_sets(args)
    work, nc = Path(args.work), SUBSCORE_NAMES.index("no_at_fault_collisions")
    data = {}
    for split in ("train", "test"):
        scored = sets[split]
        contacts = contact_columns(work, scored, perception(work, args.label, checkpoint, args.preset, scored, split))
        data[split] = {"columns": column_matrix(contacts), "veto": vetoed(contacts),
                       "failed": scored["subscores"][..., nc] < 1.0, "features": scored["features"],
                       "epdms": scored["epdms"]}
        data[split]["x"] = np.concatenate([data[split]["columns"], scored["features"]], axis=-1)
    train, test = data["train"], data["test"]
    fits = {"epochs": args.fit_epochs, "members": args.members}
    # lambda by cross-validation on the training scenes: fold ensembles and gates never see the fold they rank
    folds = np.random.default_rng(0).permutation(np.arange(len(train["epdms"])) % args.folds)
    cv_sums: Dict[str, float] = {}
    for fold in range(args.folds):
        fit, held = folds != fold, folds == fold
        rank = ensemble_rank(train["features"][fit], train["epdms"][fit], train["features"][held], args.members, 0,
                             args.fit_epochs)
        probability = gate_probability(train["x"][fit], train["failed"][fit], train["x"][held], args.gate_seeds,
                                       args.fit_epochs)
        for key, value in gated_picks(rank, train["veto"][held], probability, train["epdms"][held]).items():
            cv_sums[key] = cv_sums.get(key, 0.0) + value * held.sum()
    cv = {key: round(float(value) / len(folds), 2) for key, value in cv_sums.items()}
    chosen = max((f"{lam:g}" for lam in LAMBDAS), key=lambda key: cv[key])
    rank = rankers(work, args.label, sets["test"], len(test["epdms"]))["learned_ensemble"]  # the agent's ensemble
    probability = gate_probability(train["x"], train["failed"], test["x"], args.gate_seeds, args.fit_epochs)
    picks = gated_picks(rank, test["veto"], probability, test["epdms"])
    tokens, rows = [str(t) for t in sets["test"]["tokens"]], np.arange(len(rank))

    def per_scene(lam: float) -> Dict[str, float]:
        return dict(zip(tokens, test["epdms"][rows, gated_pick(rank, test["veto"], probability, lam)]))
    refit = {}
    for name, extra in (("without_columns", False), ("with_columns", True)):
        x_train, x_test = (train["x"], test["x"]) if extra else (train["features"], test["features"])
        refit[name] = []
        for seed in (0, 10):
            fitted = ensemble_rank(x_train, train["epdms"], x_test, args.members, seed, args.fit_epochs)
            vetoed_pick = gated_pick(fitted, test["veto"], np.zeros_like(fitted), 0.0)
            refit[name].append({"0": round(100 * float(test["epdms"][rows, vetoed_pick].mean()), 2),
                                "no_veto": round(100 * float(test["epdms"][rows, fitted.argmax(axis=1)].mean()), 2)})
    machine = {"python": platform.python_version(), "processor": platform.processor(), "torch_threads": args.threads}
    return {"benchmark": "failure_gate", "machine": machine, "work": str(work), "label": args.label,
            "checkpoint": checkpoint, "thresholds": THRESHOLDS, "brakes": BRAKES, "lambdas": LAMBDAS,
            "folds": args.folds, "gate_seeds": args.gate_seeds, "fits": fits,
            "columns": int(train["columns"].shape[-1]), "train_scenes": len(train["epdms"]),
            "test_scenes": len(test["epdms"]),
            "veto_against_nc": {split: against_nc(data[split]["veto"], data[split]["failed"]) for split in data},
            "test_auc": {"veto": round(auc(test["veto"], test["failed"]), 3),
                         "gate": round(auc(probability, test["failed"]), 3)},
            "cv_pick_epdms": cv, "chosen_lambda": float(chosen),
            "test_pick_epdms": {key: round(value, 2) for key, value in picks.items()},
            "test_chosen": round(picks[chosen], 2), "test_veto_only": round(picks["0"], 2),
            "chosen_minus_veto_only": paired_score_difference(per_scene(float(chosen)), per_scene(0.0)),
            "refit_ensemble": refit, "seconds": round(time.perf_counter() - started, 1),
            "test_head_epdms": round(100 * float(test["epdms"][rows, sets["test"]["scores"].argmax(axis=1)].mean()), 2),
            "test_oracle_epdms": round(100 * float(test["epdms"].max(axis=1).mean()), 2)}


def main(argv: List[str] = None) -> int:
    from bench.candidate_scorer_variants import work_folder_arguments, write_result

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    work_folder_arguments(parser)
    parser.add_argument("--folds", type=int, default=5, help="cross-validation folds over the training scenes")
    parser.add_argument("--gate-seeds", type=int, default=3, help="gate fits averaged")
    parser.add_argument("--members", type=int, default=3, help="re-ranker ensemble members of each refit")
    parser.add_argument("--fit-epochs", type=int, default=300, help="full-batch epochs of every gate and re-ranker fit")
    parser.add_argument("--out", default=str(ROOT / "bench" / "results" / "failure_gate.json"))
    args = parser.parse_args(argv)
    if args.folds < 2 or args.gate_seeds < 1 or args.members < 1 or args.fit_epochs < 1:
        raise SystemExit(f"--folds {args.folds} must be >= 2, --gate-seeds {args.gate_seeds}, --members "
                         f"{args.members} and --fit-epochs {args.fit_epochs} >= 1")
    result = evaluate(args)
    print(f"veto alone {result['test_veto_only']}  gate (lambda {result['chosen_lambda']:g} by CV) "
          f"{result['test_chosen']}  CV {result['cv_pick_epdms']}")
    write_result(result, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
