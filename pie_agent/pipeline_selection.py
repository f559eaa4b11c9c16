"""Pipeline step behind ``bench/learning.py --candidate-oracle``: every PIE candidate scored on the test split, and
a learned re-ranker (:mod:`pie_agent.candidate_scorer`) trained on scored candidates of training scenes.

Per inference (the paper's t = 8 and each ``--inference-starts`` value): candidates of ``scorer_scenes`` training
scenes from the feature cache -> a v2 metric cache of those scenes (built once) -> every candidate scored -> the
re-ranker fitted on them -> the test candidates (scene loader) scored the same way -> one report with the head's
pick, the rules of :mod:`pie_agent.candidate_selection`, the learned pick and the oracle.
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


def candidate_selection_step(cfg: PipelineConfig, agents: Dict[str, Any], scorer_scenes: int,
                             resume: bool) -> Dict[str, Any]:
    """``agents``: label (e.g. ``t8``) -> initialised PIEAgent. Returns label -> report (percent EPDMS) with the
    re-ranker's training summary and the path of its file (``PIEConfig.candidate_scorer_path``)."""
    from navsim_ext.pdm.caching import cache_split
    from navsim_ext.training.dataset import CacheOnlyDataset
    from pie_agent.candidate_scorer import FEATURE_NAMES, choose, fit_scorer, save_scorer
    from pie_agent.candidate_selection import collect_candidates, collect_from_cache, score_candidates, \
        selection_report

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
        fit = fit_scorer(found.features, epdms, seed=cfg.seed)
        scorer_path = save_scorer(fit.scorer, cfg.work / f"candidates_{label}_train" / "candidate_scorer.pt",
                                  inference=label, scenes=len(epdms))
        loader = loader or test_loader(cfg, agent.get_sensor_config())
        test = collect_candidates(agent, loader, loader.tokens, seed=cfg.seed)
        test_epdms = score_candidates(test, cfg.work / f"candidates_{label}", str(cfg.work / "metric_cache_v2"),
                                      test_split(cfg), scoring_pool(cfg, cfg.test_scenes), cfg.workers, resume)
        learned = choose(fit.scorer, test.features)
        report[label] = {
            **selection_report(test_epdms, test.scores, test.off_drivable, picks={"learned": learned}),
            "learned_on_training_scenes": {
                "scenes": len(epdms), "oracle": round(100 * float(epdms.max(axis=1).mean()), 2),
                "head": round(100 * float(epdms[np.arange(len(epdms)), found.scores.argmax(axis=1)].mean()), 2),
                "held_out_pick_best": max(fit.history["val_pick_epdms"], default=None),
                "epochs": len(fit.history["train_loss"]), "features": list(FEATURE_NAMES), "path": scorer_path}}
        np.savez(cfg.work / f"candidates_{label}" / "matrix.npz", test_epdms=test_epdms, learned=learned,
                 scores=test.scores, off=test.off_drivable, tokens=np.asarray(test.tokens))
    return report


__all__ = ["candidate_selection_step", "training_split"]
