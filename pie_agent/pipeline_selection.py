"""Pipeline step behind ``bench/learning.py --candidate-oracle``: every PIE candidate scored on the test split, and
a learned re-ranker (:mod:`pie_agent.candidate_scorer`) trained on scored candidates of training scenes - and,
with ``scorer_world_scenes``, of a second synthetic world PIE never trained on (:func:`generate_scorer_world`).

Per inference (by default the paper's t = 8 and each ``--inference-starts`` value): candidates of
``scorer_scenes`` training scenes from the feature cache -> a v2 metric cache of those scenes (built once) -> every
candidate scored -> the
re-ranker fitted on them, once on EPDMS alone (``learned``), once also on the sub-scores, ranking by the two
added (``learned_subscores``), and as an ensemble of :data:`ENSEMBLE_MEMBERS` seeds (``learned_ensemble``; its
members alone: ``learned_fit_seeds``, :func:`fit_seed_report`) -> the
test candidates (scene loader) scored the same way -> one report with the head's pick, the rules of
:mod:`pie_agent.candidate_selection`, the learned picks and the oracle. With ``motion_lidar_frames_back`` the
agents read an earlier LiDAR frame (:mod:`pie_agent.lidar_motion`), the training scenes come through a scene
loader (the cache lacks that frame) and ``learned_without_motion`` refits the same candidates without the motion
columns. The features,
EPDMS and sub-scores of every set are kept (``training_set.npz`` / ``scorer_world_set.npz`` / ``test_set.npz``) for
refits without rescoring.

Why a second world: the re-ranker's pick on held-out scenes keeps improving with the number of scored scenes it
learns from (learn10, t = 0: ~83.5 EPDMS from 1,000 random training scenes, ~86 from 2,000), and the training split
is all PIE trained on. Scenes of a world generated with another seed (same maps and generator, other logs and
tokens) cost only generation and scoring, and PIE's perception errs on them as on the test split, not as on scenes
it has fitted.
"""
from __future__ import annotations

import csv
import dataclasses
from pathlib import Path
from typing import Any, Dict, Optional

import numpy as np

from pie_agent.pipeline import PipelineConfig, TRAINED, scoring_pool, split_filter, test_loader, test_split

SCORER_WORLD_SEED_OFFSET = 1  # the scorer world's generator seed is the main world's + 1: other logs, same maps
ENSEMBLE_MEMBERS = 3  # seeds of the ``learned_ensemble`` pick (session 11: +0.8 test / +1.0 CV over one fit)


def fit_seed_report(ensemble, features: np.ndarray, epdms: np.ndarray, first_seed: int) -> Dict[str, Any]:
    """A :class:`pie_agent.candidate_scorer.ScorerEnsemble`'s members picking alone: (N, K, F) test features and
    (N, K) EPDMS in [0, 1] -> each member's mean EPDMS (percent; member i was fitted with seed ``first_seed + i``,
    member 0 is the step's single ``learned`` fit), their mean and range - the fit-seed noise of the ``learned`` row,
    at no extra fitting (sessions 17-18: ~2 points between seeds on the same candidates)."""
    from pie_agent.candidate_scorer import pick_epdms

    epdms = np.asarray(epdms, dtype=np.float64)
    if epdms.ndim != 2 or features.shape[:2] != epdms.shape:
        raise ValueError(f"fit_seed_report: features {features.shape} and epdms {epdms.shape} must share (N, K)")
    scores = [pick_epdms(member, features, epdms) for member in ensemble.members]
    return {"seeds": [first_seed + i for i in range(len(scores))], "epdms": scores,
            "mean": round(float(np.mean(scores)), 2), "range": round(max(scores) - min(scores), 2)}


def scorer_world_root(cfg: PipelineConfig) -> Path:
    """Where :func:`generate_scorer_world` writes: ``<out>/scorer_world``, beside the main ``<out>/world``."""
    return Path(cfg.out).resolve() / "scorer_world"


def _world_tokens(root: Path) -> set:
    path = root / "metadata" / "scenes.csv"
    if not path.is_file():
        raise FileNotFoundError(f"{path} is missing: the world at {root} is incomplete (rerun with --fresh)")
    with open(path, newline="", encoding="utf-8") as handle:
        return {row["token"] for row in csv.DictReader(handle)}


def generate_scorer_world(cfg: PipelineConfig) -> Dict[str, Any]:
    """The re-ranker's extra scenes: ``cfg.scorer_world_scenes`` scenes of the same generator, maps, image size and
    sensor frames as the main world, seed ``cfg.seed + SCORER_WORLD_SEED_OFFSET``, all in its ``train`` split.
    ValueError if a scene token is also one of the main world's (it would leak test scenes into the fit)."""
    from navsim_ext.synthetic.cameras import parse_image_size
    from navsim_ext.synthetic.generator import GeneratorConfig, generate

    if cfg.scorer_world_scenes < 1:
        raise ValueError(f"generate_scorer_world: scorer_world_scenes is {cfg.scorer_world_scenes}, need >= 1")
    root = scorer_world_root(cfg)
    generate(GeneratorConfig(out_dir=str(root), num_scenes=cfg.scorer_world_scenes,
                             seed=cfg.seed + SCORER_WORLD_SEED_OFFSET, image_size=parse_image_size(cfg.image_size),
                             test_logs=0, sensor_frames=cfg.sensor_frames), workers=cfg.workers, progress=True)
    tokens = _world_tokens(root)
    shared = tokens & _world_tokens(cfg.root)
    if shared:
        raise ValueError(f"scorer world {root} shares {len(shared)} scene token(s) with the main world {cfg.root}, "
                         f"e.g. {sorted(shared)[0]}: its scenes would not be new")
    return {"root": str(root), "scenes": len(tokens), "seed": cfg.seed + SCORER_WORLD_SEED_OFFSET}


def scorer_world_loader(cfg: PipelineConfig, sensor_config):
    """SceneLoader over every scene of the scorer world."""
    from hydra.utils import instantiate

    from navsim_ext.compat import SceneLoader

    root = scorer_world_root(cfg)
    return SceneLoader(root / "navsim_logs" / "synthetic", root / "sensor_blobs" / "synthetic",
                       instantiate(split_filter(root, "train")), sensor_config=sensor_config)


def scorer_world_split(cfg: PipelineConfig) -> Any:
    from navsim_ext.evaluation import SceneSplit

    root = scorer_world_root(cfg)
    return SceneSplit(navsim_log_path=str(root / "navsim_logs" / "synthetic"), scene_filter=split_filter(root, "train"))


def training_loader(cfg: PipelineConfig, tokens, sensor_config):
    """SceneLoader over the given training tokens (for inputs the feature cache lacks, e.g. the motion LiDAR)."""
    from hydra.utils import instantiate

    from navsim_ext.compat import SceneLoader

    scene_filter = instantiate({**split_filter(cfg.root, "train"), "tokens": list(tokens)})
    return SceneLoader(cfg.root / "navsim_logs" / "synthetic", cfg.root / "sensor_blobs" / "synthetic", scene_filter,
                       sensor_config=sensor_config)


def training_split(cfg: PipelineConfig, tokens) -> Any:
    """SceneSplit of the given training tokens (the train split's filter narrowed to them)."""
    from navsim_ext.evaluation import SceneSplit

    scene_filter = {**split_filter(cfg.root, "train"), "tokens": list(tokens)}
    return SceneSplit(navsim_log_path=str(cfg.root / "navsim_logs" / "synthetic"), scene_filter=scene_filter)


def save_set(path: Path, found, epdms: np.ndarray, subscores: np.ndarray) -> Dict[str, np.ndarray]:
    """One scored candidate set as ``.npz``: tokens, candidates, head scores, features (N, K, F), EPDMS (N, K) and
    sub-scores (N, K, len(SUBSCORE_NAMES)) - what :func:`pie_agent.candidate_scorer.fit_scorer` takes. Returns
    the arrays written."""
    arrays = {"tokens": np.asarray(found.tokens), "candidates": found.candidates, "scores": found.scores,
              "off_drivable": found.off_drivable, "features": found.features, "epdms": epdms, "subscores": subscores}
    np.savez(path, **arrays)
    return arrays


def stack_sets(*sets: Dict[str, np.ndarray]) -> Dict[str, np.ndarray]:
    """Scored sets of :func:`save_set` (same K and feature layout) -> one, scenes in the given order."""
    return {key: np.concatenate([one[key] for one in sets]) for key in sets[0]}


def _set_summary(arrays: Dict[str, np.ndarray]) -> Dict[str, Any]:
    epdms = arrays["epdms"]
    return {"scenes": len(epdms), "oracle": round(100 * float(epdms.max(axis=1).mean()), 2),
            "head": round(100 * float(epdms[np.arange(len(epdms)), arrays["scores"].argmax(axis=1)].mean()), 2)}


def without_motion(features: np.ndarray) -> np.ndarray:
    """(..., F) features of a motion layout (``MOTION_FEATURE_NAMES`` + ``EGO_HISTORY_NAMES``) -> the same
    without the motion columns: ``FEATURE_NAMES`` + ``EGO_HISTORY_NAMES``."""
    from pie_agent.candidate_scorer import EGO_HISTORY_NAMES, FEATURE_NAMES

    return np.concatenate([features[..., :len(FEATURE_NAMES)], features[..., -len(EGO_HISTORY_NAMES):]], axis=-1)


def candidate_selection_step(cfg: PipelineConfig, agents: Dict[str, Any], scorer_scenes: int,
                             resume: bool) -> Dict[str, Any]:
    """``agents``: label (e.g. ``t8``) -> initialised PIEAgent. Returns label -> report (percent EPDMS) with the
    re-ranker's training summary and the path of its file (``PIEConfig.candidate_scorer_path``). With
    ``cfg.scorer_world_scenes`` the scorer world (written by :func:`generate_scorer_world`) is scored too and its
    scenes follow the training scenes in the fit - so the fit's held-out tenth (the last scenes) is scorer-world
    scenes, which PIE has not trained on either."""
    from navsim_ext.training.dataset import CacheOnlyDataset
    from pie_agent.candidate_comfort import EGO_HISTORY_KEY
    from pie_agent.features import PIEFeatureBuilder
    from pie_agent.candidate_scorer import EGO_HISTORY_NAMES, FEATURE_NAMES, SUBSCORE_NAMES, choose, feature_layout, \
        fit_ensemble, fit_scorer, save_scorer
    from pie_agent.candidate_selection import candidate_metrics, collect_candidates, collect_from_cache, \
        score_candidates, selection_report

    first = next(iter(agents.values()))
    # PIE's training cache, written without the motion LiDAR (the builder's name says which inputs a cache holds)
    builders = ([PIEFeatureBuilder(dataclasses.replace(first.config, motion_lidar_frames_back=0))],
                first.get_target_builders())
    cache = CacheOnlyDataset(cfg.work / f"cache_{TRAINED['pie']}", *builders, show_progress=False)
    if not cache.tokens:
        raise FileNotFoundError(f"{cfg.work / ('cache_' + TRAINED['pie'])}: no cached training scene of "
                                f"{builders[0][0].get_unique_name()}")
    logs = cache.log_names[:: max(1, len(cache.log_names) // scorer_scenes)][:scorer_scenes]  # spread over logs
    train = CacheOnlyDataset(cfg.work / f"cache_{TRAINED['pie']}", *builders, show_progress=False, log_names=logs)
    split = training_split(cfg, train.tokens)
    train_cache = cfg.work / "metric_cache_scorer_train_v2"
    worker = scoring_pool(cfg, len(train.tokens))
    _build_metric_cache(split, train_cache, worker, cfg.workers, "the scorer's training scenes")
    world_loader, world_cache = None, cfg.work / "metric_cache_scorer_world_v2"
    if cfg.scorer_world_scenes:
        world_loader, world_split = scorer_world_loader(cfg, first.get_sensor_config()), scorer_world_split(cfg)
        world_worker = scoring_pool(cfg, len(world_loader.tokens))
        _build_metric_cache(world_split, world_cache, world_worker, cfg.workers, "the scorer world")
    motion = bool(cfg.motion_lidar_frames_back)
    # the feature cache holds the current frame only: with the motion LiDAR the scenes are read again, and so they
    # are when the cache predates the ego history (the comfort columns need it; the network does not)
    scene_pass = motion or EGO_HISTORY_KEY not in train[0][0]
    train_loader = training_loader(cfg, train.tokens, first.get_sensor_config()) if scene_pass else None
    loader, report = None, {}
    for label, agent in agents.items():
        found = collect_candidates(agent, train_loader, train.tokens, seed=cfg.seed, comfort=True) if scene_pass \
            else collect_from_cache(agent.model, train, seed=cfg.seed, comfort=True)
        epdms = score_candidates(found, cfg.work / f"candidates_{label}_train", str(train_cache), split, worker,
                                 cfg.workers, resume)
        train_work, test_work = cfg.work / f"candidates_{label}_train", cfg.work / f"candidates_{label}"
        subscores = candidate_metrics(train_work, found.tokens, epdms.shape[1], SUBSCORE_NAMES)
        fit_set = save_set(train_work / "training_set.npz", found, epdms, subscores)
        world_set: Optional[Dict[str, np.ndarray]] = None
        if world_loader is not None:
            world_work = cfg.work / f"candidates_{label}_scorer_world"
            extra = collect_candidates(agent, world_loader, world_loader.tokens, seed=cfg.seed, comfort=True)
            extra_epdms = score_candidates(extra, world_work, str(world_cache), world_split, world_worker,
                                           cfg.workers, resume)
            world_set = save_set(world_work / "scorer_world_set.npz", extra, extra_epdms,
                                 candidate_metrics(world_work, extra.tokens, extra_epdms.shape[1], SUBSCORE_NAMES))
            fit_set = stack_sets(fit_set, world_set)
        fit = fit_scorer(fit_set["features"], fit_set["epdms"], seed=cfg.seed)
        with_heads = fit_scorer(fit_set["features"], fit_set["epdms"], seed=cfg.seed, subscores=fit_set["subscores"],
                                selection="sum")
        ensemble = fit_ensemble(fit_set["features"], fit_set["epdms"], members=ENSEMBLE_MEMBERS, seed=cfg.seed)
        scenes = len(fit_set["epdms"])
        scorer_path = save_scorer(fit.scorer, train_work / "candidate_scorer.pt", inference=label, scenes=scenes)
        heads_path = save_scorer(with_heads.scorer, train_work / "candidate_scorer_subscores.pt", inference=label,
                                 scenes=scenes)
        save_scorer(ensemble.scorer, train_work / "candidate_scorer_ensemble.pt", inference=label, scenes=scenes)
        # the same candidates without the motion / the ego-history columns (tracked path + comfort): what the
        # earlier frame / the history adds
        base = fit_scorer(without_motion(fit_set["features"]), fit_set["epdms"], seed=cfg.seed) if motion else None
        plain = fit_scorer(fit_set["features"][..., :-len(EGO_HISTORY_NAMES)], fit_set["epdms"], seed=cfg.seed)
        loader = loader or test_loader(cfg, agent.get_sensor_config())
        test = collect_candidates(agent, loader, loader.tokens, seed=cfg.seed, comfort=True)
        test_epdms = score_candidates(test, test_work, str(cfg.work / "metric_cache_v2"), test_split(cfg),
                                      scoring_pool(cfg, cfg.test_scenes), cfg.workers, resume)
        save_set(test_work / "test_set.npz", test, test_epdms,
                 candidate_metrics(test_work, test.tokens, test_epdms.shape[1], SUBSCORE_NAMES))
        learned, learned_heads = choose(fit.scorer, test.features), choose(with_heads.scorer, test.features)
        picks = {"learned": learned, "learned_subscores": learned_heads,
                 "learned_ensemble": choose(ensemble.scorer, test.features)}
        picks["learned_without_ego_history"] = choose(plain.scorer, test.features[..., :-len(EGO_HISTORY_NAMES)])
        # HC is exact for the agent: the same scorers, picking first among the candidates that pass it
        picks["learned_hc_gate"] = choose(fit.scorer, test.features, hc_gate=True)
        picks["learned_ensemble_hc_gate"] = choose(ensemble.scorer, test.features, hc_gate=True)
        if base is not None:
            picks["learned_without_motion"] = choose(base.scorer, without_motion(test.features))
        report[label] = {
            **selection_report(test_epdms, test.scores, test.off_drivable, picks=picks),
            "learned_on_training_scenes": {
                **_set_summary(fit_set),
                "held_out_pick_best": max(fit.history["val_pick_epdms"], default=None),
                "held_out_pick_best_subscores": max(with_heads.history["val_pick_epdms"], default=None),
                "epochs": len(fit.history["train_loss"]), "features": list(feature_layout(fit_set["features"].shape[-1])),
                "path": scorer_path,
                "path_subscores": heads_path, "candidates_from": "scenes" if scene_pass else "feature cache",
                **({"training_split": _set_summary({"epdms": epdms, "scores": found.scores}),
                    "scorer_world": _set_summary(world_set)} if world_set is not None else {})}}
        report[label]["learned_fit_seeds"] = fit_seed_report(ensemble.scorer, test.features, test_epdms, cfg.seed)
        np.savez(test_work / "matrix.npz", test_epdms=test_epdms, **picks, scores=test.scores, off=test.off_drivable,
                 tokens=np.asarray(test.tokens))
    return report


def run_candidate_selection(cfg: PipelineConfig, core: Dict[str, Any], runner, starts,
                            scorer_scenes: int) -> Dict[str, Any]:
    """Steps ``scorer_world`` (only with ``cfg.scorer_world_scenes``) and ``candidate_selection`` of
    ``bench/learning.py`` (``runner``: its :class:`pie_agent.pipeline_steps.StepRunner`, ``core``: its core outputs)
    for the PIE checkpoint with each inference start in ``starts`` (the bench's default: the paper's and each
    ``--inference-starts`` value; ``--candidate-starts`` narrows it, the expensive part): every candidate of every test
    scene scored, the head's pick against a perfect selector and a learned re-ranker."""
    from pie_agent.agent import PIEAgent
    from pie_agent.candidate_scorer import EGO_HISTORY_NAMES, FEATURE_NAMES
    from pie_agent.config import PIEConfig
    from pie_agent.pipeline import pie_agent_config

    if not starts:
        raise ValueError("run_candidate_selection: no inference start to analyse")
    inferences = {f"t{k}": k for k in starts}
    motion = cfg.reranker_agent_overrides()

    def run(resume: bool) -> Dict[str, Any]:
        agents = {}
        for label, start in inferences.items():
            agents[label] = PIEAgent(config=pie_agent_config(cfg, core["anchors"]["path"],
                                                             inference_start_timestep=start, **motion),
                                     checkpoint_path=core["training"]["pie"]["checkpoint"])
            agents[label].initialize()
        return candidate_selection_step(cfg, agents, scorer_scenes, resume)

    parts = ("", "_train") + (("_scorer_world",) if cfg.scorer_world_scenes else ())
    owned = [cfg.work / f"candidates_{label}{part}" for label in inferences for part in parts]
    settings = {"inferences": inferences, "scorer_scenes": scorer_scenes,
                "scorer_features": len(FEATURE_NAMES) + len(EGO_HISTORY_NAMES)}  # + tracked path, comfort (session 17)
    settings.update(motion)  # only when set: earlier work folders keep their keys
    upstream = ["train_pie", "metric_caches"]
    if cfg.scorer_world_scenes:  # only then in the key: earlier work folders keep theirs
        world = {k: getattr(cfg, k) for k in ("scorer_world_scenes", "seed", "image_size", "sensor_frames")}
        runner.run("scorer_world", world, [], [scorer_world_root(cfg), cfg.work / "metric_cache_scorer_world_v2"],
                   lambda resume: generate_scorer_world(cfg),
                   title=f"scorer world: {cfg.scorer_world_scenes} more scenes for the re-ranker (seed + 1)")
        settings["scorer_world_scenes"] = cfg.scorer_world_scenes
        upstream.append("scorer_world")
    return runner.run("candidate_selection", settings, upstream, owned, run,
                      title="every PIE candidate scored: head, rules, learned re-ranker, perfect selector")


def _build_metric_cache(split, path: Path, worker: str, workers: int, what: str) -> None:
    """v2 metric cache of a split (existing files kept: a resume continues); RuntimeError naming failed scenes."""
    from navsim_ext.pdm.caching import cache_split

    built = cache_split(split, str(path), worker=worker, num_workers=workers, version="v2")
    if built["failed"]:
        raise RuntimeError(f"metric caching of {what} failed for {len(built['failed'])} scenes: "
                           f"{dict(list(built['failed'].items())[:3])}")


__all__ = ["candidate_selection_step", "run_candidate_selection", "training_split", "training_loader", "save_set", "stack_sets",
           "generate_scorer_world", "scorer_world_root", "scorer_world_loader", "scorer_world_split",
           "SCORER_WORLD_SEED_OFFSET"]
