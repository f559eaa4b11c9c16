"""Pipeline step behind ``bench/learning.py --candidate-oracle``: every PIE candidate scored on the test split, and
a learned re-ranker (:mod:`pie_agent.candidate_scorer`) trained on scored candidates of training scenes.

Per inference (the paper's t = 8 and each ``--inference-starts`` value): candidates of ``scorer_scenes`` training
scenes from the feature cache -> a v2 metric cache of those scenes (built once) -> every candidate scored -> the
re-ranker fitted on them, once on EPDMS alone (``learned``) and once also on the sub-scores, ranking by the two
added (``learned_subscores``) -> the test candidates (scene loader) scored the same way -> one report with the
head's pick, the rules of :mod:`pie_agent.candidate_selection`, the learned picks and the oracle. The features,
EPDMS and sub-scores of both sets are kept (``training_set.npz`` / ``test_set.npz``) for refits without rescoring.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Dict

import numpy as np

from pie_agent.pipeline import PipelineConfig, TRAINED, scoring_pool, split_filter, test_loader, test_split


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


def candidate_selection_step(cfg: PipelineConfig, agents: Dict[str, Any], scorer_scenes: int,
                             resume: bool) -> Dict[str, Any]:
    """``agents``: label (e.g. ``t8``) -> initialised PIEAgent. Returns label -> report (percent EPDMS) with the
    re-ranker's training summary and the path of its file (``PIEConfig.candidate_scorer_path``)."""
    from navsim_ext.pdm.caching import cache_split
    from navsim_ext.training.dataset import CacheOnlyDataset
    from pie_agent.candidate_scorer import FEATURE_NAMES, SUBSCORE_NAMES, choose, fit_scorer, save_scorer
    from pie_agent.candidate_selection import candidate_metrics, collect_candidates, collect_from_cache, \
        score_candidates, selection_report

    first = next(iter(agents.values()))
    builders = (first.get_feature_builders(), first.get_target_builders())
    cache = CacheOnlyDataset(cfg.work / f"cache_{TRAINED['pie']}", *builders, show_progress=False)
    logs = cache.log_names[:: max(1, len(cache.log_names) // scorer_scenes)][:scorer_scenes]  # spread over logs
    train = CacheOnlyDataset(cfg.work / f"cache_{TRAINED['pie']}", *builders, show_progress=False, log_names=logs)
    split = training_split(cfg, train.tokens)
    train_cache = cfg.work / "metric_cache_scorer_train_v2"
    worker = scoring_pool(cfg, len(train.tokens))
    built = cache_split(split, str(train_cache), worker=worker, num_workers=cfg.workers, version="v2")
    if built["failed"]:
        raise RuntimeError(f"metric caching of the scorer's training scenes failed for {len(built['failed'])} "
                           f"scenes: {dict(list(built['failed'].items())[:3])}")
    loader, report = None, {}
    for label, agent in agents.items():
        found = collect_from_cache(agent.model, train, seed=cfg.seed)
        epdms = score_candidates(found, cfg.work / f"candidates_{label}_train", str(train_cache), split, worker,
                                 cfg.workers, resume)
        train_work, test_work = cfg.work / f"candidates_{label}_train", cfg.work / f"candidates_{label}"
        subscores = candidate_metrics(train_work, found.tokens, epdms.shape[1], SUBSCORE_NAMES)
        save_set(train_work / "training_set.npz", found, epdms, subscores)
        fit = fit_scorer(found.features, epdms, seed=cfg.seed)
        with_heads = fit_scorer(found.features, epdms, seed=cfg.seed, subscores=subscores, selection="sum")
        scorer_path = save_scorer(fit.scorer, train_work / "candidate_scorer.pt", inference=label, scenes=len(epdms))
        heads_path = save_scorer(with_heads.scorer, train_work / "candidate_scorer_subscores.pt", inference=label,
                                 scenes=len(epdms))
        loader = loader or test_loader(cfg, agent.get_sensor_config())
        test = collect_candidates(agent, loader, loader.tokens, seed=cfg.seed)
        test_epdms = score_candidates(test, test_work, str(cfg.work / "metric_cache_v2"), test_split(cfg),
                                      scoring_pool(cfg, cfg.test_scenes), cfg.workers, resume)
        save_set(test_work / "test_set.npz", test, test_epdms,
                 candidate_metrics(test_work, test.tokens, test_epdms.shape[1], SUBSCORE_NAMES))
        learned, learned_heads = choose(fit.scorer, test.features), choose(with_heads.scorer, test.features)
        report[label] = {
            **selection_report(test_epdms, test.scores, test.off_drivable,
                               picks={"learned": learned, "learned_subscores": learned_heads}),
            "learned_on_training_scenes": {
                "scenes": len(epdms), "oracle": round(100 * float(epdms.max(axis=1).mean()), 2),
                "head": round(100 * float(epdms[np.arange(len(epdms)), found.scores.argmax(axis=1)].mean()), 2),
                "held_out_pick_best": max(fit.history["val_pick_epdms"], default=None),
                "held_out_pick_best_subscores": max(with_heads.history["val_pick_epdms"], default=None),
                "epochs": len(fit.history["train_loss"]), "features": list(FEATURE_NAMES), "path": scorer_path,
                "path_subscores": heads_path}}
        np.savez(test_work / "matrix.npz", test_epdms=test_epdms, learned=learned, learned_subscores=learned_heads,
                 scores=test.scores, off=test.off_drivable, tokens=np.asarray(test.tokens))
    return report


__all__ = ["candidate_selection_step", "training_split", "save_set"]
