"""Which way of fitting PIE's candidate re-ranker picks best? Refits on an existing ``bench/learning.py
--candidate-oracle`` work folder, no rescoring.

The learning benchmark scores every candidate of ``--scorer-scenes`` training scenes and of the test scenes and
fits one re-ranker (:mod:`pie_agent.candidate_scorer`). This script reads those scored sets back (the
``training_set.npz`` / ``test_set.npz`` the step writes, or - for a folder written before it did - the network's
features recomputed from the checkpoint and the sub-scores read from the per-candidate evaluation folders) and
compares fitting variants: listwise temperature, sub-score heads and what ranks (``selection``), width, an ensemble of seeds, and - when
the run had ``--scorer-world-scenes`` - how much of the scorer world's scenes it learns from (``world_fraction``:
0 = the PIE training scenes alone; the world's scenes follow them, as in the step) and - when it had
``--motion-lidar-frames-back`` - the same fits without the motion LiDAR columns (``no_motion``), and - with the
history comfort columns - the fits without them (``no_comfort``) and the pick gated on HC (``hc_gate``), and - with
the tracked-path columns (sets of session 17 on) - the fits without those (``no_tracked``). Each
variant is fitted with several seeds; reported per variant: the mean EPDMS of its pick on the test scenes (mean
over seeds, and the paired-bootstrap difference of the first seed against the head and against the default fit)
and a 5-fold cross-validation on the training scenes only (what one would use to choose, the test set not looked
at). With ``--pool-with`` (repeatable) the scored sets of other work folders over the same scenes - other networks
on the same world - join each scene's candidates, each candidate with its own network's features: whether a second
network's candidates and view help the pick (the head row stays the first network's).

    python bench/candidate_scorer_variants.py --work /work/learn9 --label t0

Prints a table and writes ``bench/results/candidate_scorer_variants.json``.
"""
from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path
from typing import Any, Dict, List

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pie_agent.candidate_scorer import PROFILE_NAMES  # noqa: E402  (after the path: run from a checkout)

VARIANTS: Dict[str, Dict[str, Any]] = {  # name -> fit_scorer keyword arguments; "listwise_t0.5" is the default fit
    "listwise_t0.5_no_lidar": {"without": "lidar"},  # what the LiDAR clearance adds
    "listwise_t0.5_no_edge": {"without": "edge"},  # what the margin to the predicted road edge adds
    # the 56 per-pose columns out (the summaries keep their extremes): fewer inputs, less to overfit on 1,000 scenes
    "listwise_t0.5_no_profiles": {"without": PROFILE_NAMES},
    "listwise_t0.5": {},
    "listwise_t0.1": {"temperature": 0.1},  # sharper targets: EP differences among safe candidates weigh more
    "listwise_t0.25": {"temperature": 0.25},
    "listwise_t1": {"temperature": 1.0},
    # which epoch a fit keeps: the best held-out pick over 100 scenes is a noisy count; the held-out loss is smooth,
    # "last" trains on every scene for a fixed number of epochs
    "listwise_t0.5_select_loss": {"epoch_selection": "loss"},
    "listwise_t0.5_select_last": {"epoch_selection": "last"},
    "listwise_t0.5_select_last_e100": {"epoch_selection": "last", "epochs": 100},
    "listwise_t2": {"temperature": 2.0},
    "listwise_t0.5_h128": {"hidden": 128},
    "listwise_t0.5_ensemble3": {"members": 3},  # three seeds ranking together (fit_ensemble)
    "subscores_rank_listwise": {"subscores": True, "selection": "listwise"},
    "subscores_rank_composed": {"subscores": True, "selection": "subscores"},
    "subscores_rank_sum": {"subscores": True, "selection": "sum"},
    "subscores_rank_sum_w3": {"subscores": True, "selection": "sum", "subscore_weight": 3.0},
    "subscores_rank_sum_t1": {"subscores": True, "selection": "sum", "temperature": 1.0},
}
WORLD_VARIANTS: Dict[str, Dict[str, Any]] = {  # only with a scorer world: the re-ranker's data, not its fit
    "listwise_t0.5_world_0": {"world_fraction": 0.0},
    "listwise_t0.5_world_1/3": {"world_fraction": 1 / 3},
    "listwise_t0.5_world_2/3": {"world_fraction": 2 / 3},
}
COMFORT_VARIANTS: Dict[str, Dict[str, Any]] = {  # only with the history comfort columns (sets of session 15 on)
    "listwise_t0.5_no_comfort": {"without": ("hc_",)},  # what the exact history comfort adds
    "listwise_t0.5_no_comfort_ensemble3": {"without": ("hc_",), "members": 3},
    "listwise_t0.5_hc_gate": {"hc_gate": True},  # the default fit, first among the HC-passing candidates
    "listwise_t0.5_ensemble3_hc_gate": {"members": 3, "hc_gate": True},
    "listwise_t0.5_no_profiles_hc_gate": {"without": PROFILE_NAMES, "hc_gate": True},
}
TRACKED_VARIANTS: Dict[str, Dict[str, Any]] = {  # only with the tracked-path columns (pie_agent.tracked_path)
    "listwise_t0.5_no_tracked": {"without": ("tracked_",)},  # what judging the driven path adds
    "listwise_t0.5_no_tracked_hc_gate": {"without": ("tracked_",), "hc_gate": True},
}
MOTION_VARIANTS: Dict[str, Dict[str, Any]] = {  # only with the motion LiDAR features (--motion-lidar-frames-back)
    "listwise_t0.5_no_motion": {"without": ("static_", "moving_")},  # what the earlier frame adds
    "listwise_t0.5_no_motion_ensemble3": {"without": ("static_", "moving_"), "members": 3},
}
DEFAULT = "listwise_t0.5"


def load_sets(work: Path, label: str, checkpoint: str, preset: str) -> Dict[str, Dict[str, np.ndarray]]:
    """{"train": ..., "test": ...} each with features (N, K, F), epdms (N, K), subscores (N, K, M), scores (N, K)."""
    from pie_agent.candidate_scorer import LAYOUTS

    layouts = tuple(len(names) for names in LAYOUTS)
    sets = {}
    for name, folder, file in (("train", work / "runs" / f"candidates_{label}_train", "training_set.npz"),
                               ("test", work / "runs" / f"candidates_{label}", "test_set.npz")):
        if (folder / file).is_file():
            with np.load(folder / file) as saved:
                sets[name] = {key: saved[key] for key in saved.files}
    world = work / "runs" / f"candidates_{label}_scorer_world" / "scorer_world_set.npz"
    if len(sets) != 2 or any(s["features"].shape[-1] not in layouts for s in sets.values()) or \
            sets["train"]["features"].shape[-1] != sets["test"]["features"].shape[-1]:
        sets = recompute_sets(work, label, checkpoint, preset)
    if world.is_file():
        with np.load(world) as saved:
            sets["scorer_world"] = {key: saved[key] for key in saved.files}
        width, expected = sets["scorer_world"]["features"].shape[-1], sets["train"]["features"].shape[-1]
        if width != expected:
            raise ValueError(f"{world} holds {width} features, the training set {expected}: rerun "
                             "bench/learning.py's candidate_selection step")
    return sets


def recompute_sets(work: Path, label: str, checkpoint: str, preset: str) -> Dict[str, Dict[str, np.ndarray]]:
    """The sets of a work folder the step wrote before it kept them (or with another feature layout): features
    recomputed from the checkpoint in this version's layout, with the ego-history columns (the candidates must come
    out as the scored ones: checked), EPDMS and sub-scores read from the evaluation folders; written as the step's
    ``training_set.npz`` / ``test_set.npz``."""
    from hydra.utils import instantiate

    from navsim_ext.compat import SceneLoader
    from navsim_ext.training.dataset import CacheOnlyDataset
    from pie_agent.agent import PIEAgent, stored_config
    from pie_agent.candidate_scorer import SUBSCORE_NAMES
    from pie_agent.candidate_selection import candidate_metrics, collect_candidates, collect_from_cache
    from pie_agent.cli.fit_candidate_scorer import _TokenSubset
    from pie_agent.pipeline import TRAINED, split_filter
    from pie_agent.pipeline_selection import save_set

    runs, world = work / "runs", work / "world"
    # the checkpoint's own config when it carries one: overrides such as ground_projection change the network
    config = stored_config(checkpoint) or {"preset": preset}
    config.update(anchor_path=str(runs / "anchors.npz"), inference_start_timestep=int(label.lstrip("t")))
    agent = PIEAgent(config=config, checkpoint_path=checkpoint)
    agent.initialize()
    sets = {}
    for name, folder in (("train", runs / f"candidates_{label}_train"), ("test", runs / f"candidates_{label}")):
        with np.load(folder / "candidate_00.npz") as saved:
            tokens = [str(t) for t in saved["tokens"]]
        k = len(list(folder.glob("candidate_[0-9][0-9].npz")))
        if name == "train":
            cache = CacheOnlyDataset(runs / f"cache_{TRAINED['pie']}", agent.get_feature_builders(), [],
                                     show_progress=False)
            found = collect_from_cache(agent.model, _TokenSubset(cache, tokens), seed=0, comfort=True)
        else:
            loader = SceneLoader(world / "navsim_logs" / "synthetic", world / "sensor_blobs" / "synthetic",
                                 instantiate(split_filter(world, "test")), sensor_config=agent.get_sensor_config())
            found = collect_candidates(agent, loader, tokens, seed=0, comfort=True)
        for index in range(k):
            with np.load(folder / f"candidate_{index:02d}.npz") as saved:
                if not np.allclose(saved["poses"], found.candidates[:, index], atol=1e-4):
                    raise ValueError(f"{folder}: candidate {index} recomputed from {checkpoint} differs from the "
                                     "scored one: not the checkpoint (or inference) this folder was scored with")
        metrics = candidate_metrics(folder, tokens, k, ("score",) + SUBSCORE_NAMES)
        sets[name] = save_set(folder / ("training_set.npz" if name == "train" else "test_set.npz"), found,
                              metrics[..., 0], metrics[..., 1:])  # what the step writes now: the next run loads it
    return sets


PER_CANDIDATE = ("candidates", "scores", "off_drivable", "features", "epdms", "subscores")  # (N, K, ...) arrays


def pool_sets(named_sets: List[tuple]) -> Dict[str, Dict[str, np.ndarray]]:
    """[(work folder, :func:`load_sets` result), ...] of runs that scored the same scenes (other networks, same world)
    -> one set per split whose candidates are all of theirs side by side (K = the sum), each candidate keeping its
    own network's features; ``head_candidates`` = the first folder's K, whose head the report keeps."""
    (first_work, first), rest = named_sets[0], named_sets[1:]
    for work, sets in named_sets:
        if "scorer_world" in sets:
            raise ValueError(f"--pool-with: {work} has a scorer world; pooling runs with one is not supported")
    for work, sets in rest:
        for split in ("train", "test"):
            if list(sets[split]["tokens"]) != list(first[split]["tokens"]):
                raise ValueError(f"--pool-with {work}: its {split} scenes are not those of {first_work} (same world, "
                                 "same --scorer-scenes needed)")
            if sets[split]["features"].shape[-1] != first[split]["features"].shape[-1]:
                raise ValueError(f"--pool-with {work}: {sets[split]['features'].shape[-1]} features per candidate, "
                                 f"{first_work} has {first[split]['features'].shape[-1]}")
    pooled = {}
    for split in ("train", "test"):
        parts = [sets[split] for _, sets in named_sets]
        pooled[split] = {**first[split], **{key: np.concatenate([part[key] for part in parts], axis=1)
                                            for key in PER_CANDIDATE if key in first[split]}}
        pooled[split]["head_candidates"] = first[split]["epdms"].shape[1]
    return pooled


def columns(options: Dict[str, Any], num_features: int) -> np.ndarray:
    """Indices of the features a variant uses of a set with ``num_features`` (its layout,
    ``candidate_scorer.feature_layout``): all but those whose name starts with its ``without`` prefix(es)."""
    from pie_agent.candidate_scorer import feature_layout

    prefix = options.get("without") or ()
    prefixes = (prefix,) if isinstance(prefix, str) else tuple(prefix)
    return np.array([i for i, name in enumerate(feature_layout(num_features)) if not name.startswith(prefixes)])


def variant_rows(options: Dict[str, Any], rows: np.ndarray, training_scenes: int, total: int) -> np.ndarray:
    """The fit rows a variant keeps: all, or with ``world_fraction`` the training scenes (the first
    ``training_scenes``) plus that leading fraction of the scorer world's (the rest)."""
    fraction = options.get("world_fraction")
    if fraction is None:
        return rows
    keep = training_scenes + int(round(fraction * (total - training_scenes)))
    return rows[rows < keep]


def fit(data: Dict[str, np.ndarray], rows: np.ndarray, options: Dict[str, Any], seed: int):
    from pie_agent.candidate_scorer import fit_ensemble, fit_scorer

    options = dict(options)
    rows = variant_rows(options, np.asarray(rows), data["training_scenes"], len(data["epdms"]))
    options.pop("world_fraction", None)
    options.pop("hc_gate", None)  # a rule at the pick, not a fit option
    members = options.pop("members", 1)
    subscores = data["subscores"][rows] if options.pop("subscores", False) else None
    features = data["features"][rows][..., columns(options, data["features"].shape[-1])]
    options.pop("without", None)
    if members > 1:  # seeds seed * members ... : the ensembles of two bench seeds share no member
        return fit_ensemble(features, data["epdms"][rows], members=members, seed=seed * members,
                            subscores=subscores, **options).scorer
    return fit_scorer(features, data["epdms"][rows], seed=seed, subscores=subscores, **options).scorer


def pick(scorer, features: np.ndarray, kept: np.ndarray, gate: bool) -> np.ndarray:
    """(N,) index the scorer ranks first from the ``kept`` columns of (N, K, F) ``features``; with ``gate`` first
    among the HC-passing candidates, read from the full features (a variant may drop columns, never the verdict)."""
    import torch

    from pie_agent.candidate_comfort import gate_on_comfort

    with torch.no_grad():
        scores = scorer.eval()(torch.as_tensor(features[..., kept], dtype=torch.float32))
    if gate:
        scores = gate_on_comfort(scores, torch.as_tensor(features, dtype=torch.float32))
    return scores.argmax(dim=-1).numpy()


def work_folder_arguments(parser: argparse.ArgumentParser) -> None:
    """The options naming a learning-bench work folder's scored sets (shared with bench/reranker_ceilings.py)."""
    parser.add_argument("--work", required=True, help="the --out folder of a bench/learning.py --candidate-oracle run")
    parser.add_argument("--label", default="t0", help="which inference's candidates (t<start>)")
    parser.add_argument("--checkpoint", default=None,
                        help="default: <work>/runs/pie_agent_small/run/checkpoints/last.ckpt")
    parser.add_argument("--preset", default="small")
    parser.add_argument("--threads", type=int, default=2)


def default_checkpoint(work) -> str:
    """The checkpoint a learning-bench work folder's PIE step leaves: ``<work>/runs/pie_agent_small/run/...``."""
    return str(Path(work) / "runs" / "pie_agent_small" / "run" / "checkpoints" / "last.ckpt")


def scored_sets(args) -> tuple:
    """(checkpoint path, :func:`load_sets` of ``args.work``) with torch limited to ``args.threads``."""
    import torch

    torch.set_num_threads(args.threads)
    checkpoint = args.checkpoint or default_checkpoint(args.work)
    return checkpoint, load_sets(Path(args.work), args.label, checkpoint, args.preset)


def write_result(result: Dict[str, Any], out: str) -> None:
    """The JSON result and the one line that says where it went."""
    Path(out).write_text(json.dumps(result, indent=1))
    print(f"head {result['test_head_epdms']}  oracle {result['test_oracle_epdms']}  -> {out}")


def evaluate(args) -> Dict[str, Any]:
    from navsim_ext.evaluation.compare import paired_score_difference
    from pie_agent.candidate_scorer import cross_validated_pick_epdms, feature_layout
    from pie_agent.pipeline_selection import stack_sets

    checkpoint, sets = scored_sets(args)
    if args.pool_with:
        sets = pool_sets([(args.work, sets)] + [(work, load_sets(Path(work), args.label, default_checkpoint(work),
                                                                 args.preset)) for work in args.pool_with])
    train, test = sets["train"], sets["test"]
    training_scenes = len(train["epdms"])
    variants = dict(VARIANTS)
    if "scorer_world" in sets:  # the world's scenes after the training scenes, as the step fits them
        train = stack_sets(train, sets["scorer_world"])
        variants.update(WORLD_VARIANTS)
    layout = feature_layout(test["features"].shape[-1])
    if any(name.startswith(("static_", "moving_")) for name in layout):
        variants.update(MOTION_VARIANTS)
    if any(name.startswith("hc_") for name in layout):
        variants.update(COMFORT_VARIANTS)
    if any(name.startswith("tracked_") for name in layout):
        variants.update(TRACKED_VARIANTS)
    train["training_scenes"] = training_scenes
    if args.variants:
        unknown = sorted(set(args.variants) - set(variants))
        if unknown:
            raise SystemExit(f"--variants {unknown}: not among {sorted(variants)}")
        variants = {name: variants[name] for name in variants if name in args.variants or name == DEFAULT}
    tokens = [str(t) for t in test["tokens"]]
    rows_test, width = np.arange(len(tokens)), test["features"].shape[-1]
    own = test.get("head_candidates", test["epdms"].shape[1])  # pooled: the first network's head, over its own K
    head = test["epdms"][rows_test, test["scores"][:, :own].argmax(axis=1)]
    results: Dict[str, Any] = {}
    first_picks: Dict[str, np.ndarray] = {}
    for name, options in variants.items():
        start = time.perf_counter()
        test_scores, cv_scores = [], []
        gate = bool(options.get("hc_gate"))
        for seed in range(args.seeds):
            scorer = fit(train, np.arange(len(train["epdms"])), options, seed)
            picked = test["epdms"][rows_test, pick(scorer, test["features"], columns(options, width), gate)]
            test_scores.append(100 * float(picked.mean()))
            if seed == 0:
                first_picks[name] = picked
            cv_scores.append(cross_validated_pick_epdms(
                train["epdms"], lambda rest, fold: pick(fit(train, rest, options, seed), train["features"][fold],
                                                        columns(options, width), gate), folds=args.folds, seed=0))
        results[name] = {"options": options, "test_epdms_mean": round(float(np.mean(test_scores)), 2),
                         "test_epdms_per_seed": [round(v, 2) for v in test_scores],
                         "train_cv_epdms_mean": round(float(np.mean(cv_scores)), 2),
                         "train_cv_epdms_per_seed": [round(v, 2) for v in cv_scores],
                         "minus_head_seed0": paired_score_difference(dict(zip(tokens, first_picks[name])),
                                                                     dict(zip(tokens, head)), seed=0),
                         "seconds": round(time.perf_counter() - start, 1)}
        print(f"{name:28s} test {results[name]['test_epdms_mean']:6.2f}  cv {results[name]['train_cv_epdms_mean']:6.2f}"
              f"  ({results[name]['seconds']:.0f} s)", flush=True)
    for name in variants:
        results[name]["minus_default_seed0"] = paired_score_difference(
            dict(zip(tokens, first_picks[name])), dict(zip(tokens, first_picks[DEFAULT])), seed=0)
    return {"benchmark": "candidate_scorer_variants", "machine": {"python": platform.python_version(),
                                                                 "processor": platform.processor(),
                                                                 "torch_threads": args.threads},
            "work": str(args.work), "label": args.label, "checkpoint": checkpoint,
            "train_scenes": training_scenes, "scorer_world_scenes": int(len(train["epdms"]) - training_scenes),
            "test_scenes": len(tokens),
            "candidates": int(test["epdms"].shape[1]), "seeds": args.seeds, "folds": args.folds,
            "test_head_epdms": round(100 * float(head.mean()), 2),
            "test_oracle_epdms": round(100 * float(test["epdms"].max(axis=1).mean()), 2),
            "pooled_with": list(args.pool_with or []),
            "train_head_epdms": round(100 * float(train["epdms"][np.arange(len(train["epdms"])),
                                                                 train["scores"][:, :own].argmax(axis=1)].mean()), 2),
            "train_oracle_epdms": round(100 * float(train["epdms"].max(axis=1).mean()), 2),
            "variants": results}


def main(argv: List[str] = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    work_folder_arguments(parser)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--folds", type=int, default=5)
    parser.add_argument("--variants", type=lambda text: [v for v in text.split(",") if v], default=None,
                        help="comma-separated variant names to fit (the default fit always runs); default: all")
    parser.add_argument("--pool-with", action="append", default=None, metavar="WORK",
                        help="another work folder that scored the same scenes (another network): its candidates join "
                             "each scene's, with their own features (repeatable)")
    parser.add_argument("--out", default=str(ROOT / "bench" / "results" / "candidate_scorer_variants.json"))
    args = parser.parse_args(argv)
    if args.seeds < 1 or args.folds < 2:
        raise SystemExit(f"--seeds {args.seeds} / --folds {args.folds}: need at least 1 seed and 2 folds")
    write_result(evaluate(args), args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
