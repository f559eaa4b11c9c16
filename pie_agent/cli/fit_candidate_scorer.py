"""Fit PIE's learned candidate re-ranker (``pie_agent.candidate_scorer``; not in the paper) on your own data.

Needs a trained PIE checkpoint, its feature cache (``pie-navsim-cache`` / NAVSIM's ``run_dataset_caching.py``,
the training scenes) and a v2 metric cache of (some of) those scenes (``pie-navsim-metric-caching`` or NAVSIM's
``run_metric_caching.py``). Every candidate of up to ``--scenes`` cached scenes is scored with our PDM scorer,
the re-ranker is fitted on the scores and written to ``--out``; use it with
``+agent.config.candidate_scorer_path=<out>`` (and the same ``inference_start_timestep``). ``--subscores`` also
fits heads for the EPDMS sub-scores and ranks by them and the listwise logit together. ``--motion-lidar-frames-back
N`` adds the motion LiDAR features (cache built with ``agent.config.motion_lidar_frames_back=N``; the agent then
needs the same setting).

    python -m pie_agent.cli.fit_candidate_scorer --checkpoint exp/pie/checkpoints/last.ckpt \
        --feature-cache exp/training_cache --metric-cache exp/metric_cache_train --inference-start 0 \
        --scenes 1000 --work exp/scorer --out exp/scorer/candidate_scorer.pt

Scoring resumes: rerunning with the same ``--work`` continues each candidate's journal.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import List, Optional

import numpy as np
import torch

from pie_agent.candidate_scorer import EPOCH_SELECTIONS, SELECTIONS


class _TokenSubset(torch.utils.data.Dataset):
    """Some tokens of a cache dataset, keeping the ``tokens`` attribute the candidate collector reads."""

    def __init__(self, dataset, tokens: List[str]):
        index = {token: i for i, token in enumerate(dataset.tokens)}
        self.dataset, self.tokens, self._rows = dataset, list(tokens), [index[t] for t in tokens]

    def __len__(self) -> int:
        return len(self._rows)

    def __getitem__(self, i: int):
        return self.dataset[self._rows[i]]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", required=True, help="PIE Lightning checkpoint or state dict")
    parser.add_argument("--config", default=None, help="PIEConfig YAML (default: stored in the checkpoint)")
    parser.add_argument("--preset", default="small", help="PIEConfig preset when neither --config nor a stored one")
    parser.add_argument("--anchors", default=None, help="anchor .npz (overrides the config's anchor_path)")
    parser.add_argument("--feature-cache", required=True, help="PIE feature cache of the training scenes")
    parser.add_argument("--metric-cache", required=True, help="v2 metric cache of (some of) those scenes")
    parser.add_argument("--inference-start", type=int, default=None,
                        help="PIEConfig.inference_start_timestep the re-ranker is fitted for (default: the config's)")
    parser.add_argument("--scenes", type=int, default=1000, help="at most this many scenes (spread over the cache)")
    parser.add_argument("--temperature", type=float, default=0.5, help="listwise target softmax(EPDMS / T)")
    parser.add_argument("--subscores", action="store_true",
                        help="also fit the sub-score heads (NC, DAC, DDC, TLC, EP, TTC, LK, HC; binary cross-entropy)")
    parser.add_argument("--selection", choices=SELECTIONS, default=None,
                        help="what ranks the candidates: listwise logit, composed sub-scores, or both added "
                             "(default: sum with --subscores, else listwise)")
    parser.add_argument("--motion-lidar-frames-back", type=int, default=None, metavar="N",
                        help="also fit on the motion LiDAR features (the LiDAR N frames back; pie_agent.lidar_motion): "
                             "the feature cache must be built with agent.config.motion_lidar_frames_back=N")
    parser.add_argument("--no-ego-history", "--no-comfort", dest="no_comfort", action="store_true",
                        help="leave out the columns read from the ego history: the tracked path "
                             "(pie_agent.tracked_path) and the exact history comfort (pie_agent.candidate_comfort); "
                             "a feature cache written before the ego_history_feature key needs this or a rebuild")
    parser.add_argument("--epochs", type=int, default=300)
    parser.add_argument("--epoch-selection", choices=EPOCH_SELECTIONS, default="pick",
                        help="which epoch a fit keeps: best held-out pick (default), lowest held-out listwise loss, "
                             "or the last epoch of a fit on every scene (candidate_scorer.fit_scorer)")
    parser.add_argument("--cv-folds", type=int, default=5,
                        help="also estimate the pick on unseen scenes by this many-fold cross-validation over the "
                             "scored scenes (as many extra fits; 0 skips it)")
    parser.add_argument("--members", type=int, default=1,
                        help="fit this many seeds (--seed, --seed + 1, ...) that rank together: one ensemble file")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=1, help="scoring processes (1 = sequential)")
    parser.add_argument("--work", required=True, help="folder of the per-candidate trajectories and scores")
    parser.add_argument("--out", required=True, help="the re-ranker file to write")
    return parser


def main(argv: Optional[List[str]] = None) -> int:
    args = build_parser().parse_args(argv)
    from navsim_ext.evaluation.backend import PDMBackend
    from navsim_ext.training.dataset import CacheOnlyDataset
    from pie_agent.agent import PIEAgent
    from pie_agent.candidate_scorer import (SUBSCORE_NAMES, choose, cross_validated_pick_epdms, fit_ensemble,
                                            fit_scorer, save_scorer)
    from pie_agent.candidate_comfort import EGO_HISTORY_KEY
    from pie_agent.candidate_selection import candidate_metrics, collect_from_cache, score_candidates
    from pie_agent.cli.visualize import choose_config

    if args.scenes < 2:
        raise SystemExit(f"--scenes {args.scenes}: need at least 2 scenes to fit and hold out")
    if args.members < 1:
        raise SystemExit(f"--members {args.members}: need at least 1")
    if args.cv_folds and not 2 <= args.cv_folds <= args.scenes:
        raise SystemExit(f"--cv-folds {args.cv_folds}: 0 (skip) or between 2 and --scenes ({args.scenes})")
    selection = args.selection or ("sum" if args.subscores else "listwise")
    if selection != "listwise" and not args.subscores:
        raise SystemExit(f"--selection {selection} ranks by predicted sub-scores: add --subscores")
    values = choose_config(args)
    if args.inference_start is not None:
        values["inference_start_timestep"] = args.inference_start
    if args.motion_lidar_frames_back is not None:
        values["motion_lidar_frames_back"] = args.motion_lidar_frames_back
    agent = PIEAgent(config=values, checkpoint_path=args.checkpoint)
    agent.initialize()
    if not agent.config.diffusion_head:
        raise SystemExit(f"{args.checkpoint}: the re-ranker needs the diffusion head's candidates")
    cached = CacheOnlyDataset(args.feature_cache, agent.get_feature_builders(), [], show_progress=False)
    if not cached.tokens:
        name = agent.get_feature_builders()[0].get_unique_name()
        raise SystemExit(f"{args.feature_cache}: no cached scene with the features {name}" + (
            f" (the motion LiDAR needs a cache built with agent.config.motion_lidar_frames_back="
            f"{agent.config.motion_lidar_frames_back})" if agent.config.motion_lidar_frames_back else ""))
    scored = PDMBackend("v2").cache_index(args.metric_cache)
    tokens = sorted(t for t in cached.tokens if t in scored)
    if len(tokens) < 2:
        raise SystemExit(f"only {len(tokens)} token(s) are in both {args.feature_cache} and {args.metric_cache}")
    tokens = tokens[:: max(1, len(tokens) // args.scenes)][: args.scenes]
    print(f"fitting on {len(tokens)} scenes (of {len(cached.tokens)} cached, {len(scored)} in the metric cache)",
          file=sys.stderr)
    comfort = not args.no_comfort
    if comfort and EGO_HISTORY_KEY not in cached[cached.tokens.index(tokens[0])][0]:
        raise SystemExit(f"{args.feature_cache}: the cached features lack {EGO_HISTORY_KEY!r} (written before the "
                         "history comfort columns): rebuild the cache, or pass --no-ego-history")
    found = collect_from_cache(agent.model, _TokenSubset(cached, tokens), seed=args.seed, comfort=comfort)
    worker = "process" if args.workers > 1 else "sequential"
    epdms = score_candidates(found, Path(args.work), args.metric_cache, None, worker, args.workers, resume=True)
    subscores = (candidate_metrics(Path(args.work), found.tokens, epdms.shape[1], SUBSCORE_NAMES)
                 if args.subscores else None)
    options = dict(epochs=args.epochs, temperature=args.temperature, seed=args.seed, selection=selection,
                   epoch_selection=args.epoch_selection)

    def fit_on(rows: np.ndarray):
        part = dict(options, subscores=None if subscores is None else subscores[rows])
        return (fit_scorer(found.features[rows], epdms[rows], **part) if args.members == 1 else
                fit_ensemble(found.features[rows], epdms[rows], members=args.members, **part))

    rows = np.arange(len(epdms))
    fit = fit_on(rows)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    save_scorer(fit.scorer, args.out, inference_start_timestep=agent.config.inference_start_timestep,
                scenes=len(tokens), checkpoint=str(args.checkpoint))
    folds = min(args.cv_folds, len(epdms))  # fewer scored scenes than asked for: one scene per fold
    cv_pick = None if not folds else cross_validated_pick_epdms(
        epdms, lambda rest, fold: choose(fit_on(rest).scorer, found.features[fold]), folds=folds, seed=args.seed)
    summary = {"scenes": len(tokens), "head_epdms": round(100 * float(epdms[rows, found.scores.argmax(1)].mean()), 2),
               "oracle_epdms": round(100 * float(epdms.max(axis=1).mean()), 2),
               # the epoch-selection criterion itself (best of the epochs on the held-out tenth): optimistic
               "held_out_pick_epdms": (max(fit.history["val_pick_epdms"], default=None) if args.members == 1
                                       else fit.history["val_pick_epdms"]),  # per member for an ensemble
               # each scene picked by a fit that did not see it: the estimate to expect on new scenes
               "cv_pick_epdms": cv_pick, "cv_folds": folds, "epoch_selection": args.epoch_selection,
               "members": args.members, "selection": selection,
               "out": str(args.out)}
    print(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
