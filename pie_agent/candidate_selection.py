"""How much EPDMS PIE's choice among its own candidates leaves on the table.

The truncated-diffusion head refines K anchors into K candidates and outputs the highest-scoring one. Scoring
*every* candidate of every test scene with the PDM scorer separates the two halves of the planner:

* ``oracle`` - the mean over scenes of the best candidate's EPDMS: what a perfect selector would reach with these
  candidates (the ceiling of any re-ranking; it uses the scorer, i.e. privileged information, so it is a bound,
  not a planner);
* ``head`` - the head's own pick; ``candidate_mean`` - a random pick;
* ``drivable`` / ``drivable_top<k>`` - the check of :mod:`pie_agent.model.drivable_check` over all candidates /
  over the ``k`` best-scoring ones only (uses only the network's own BEV prediction: a planner).

:func:`collect_candidates` runs the agent over a scene loader, :func:`score_candidates` writes one trajectories file
per candidate index and scores each (EPDMS, v2; :func:`candidate_metrics` reads the sub-scores back),
:func:`selection_report` evaluates the rules from the matrix.
"""
from __future__ import annotations

import contextlib
import io
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Sequence

import numpy as np
import torch

from pie_agent.candidate_comfort import EGO_HISTORY_KEY
from pie_agent.candidate_scorer import candidate_features
from pie_agent.features import PREVIOUS_LIDAR_KEY
from pie_agent.model.drivable_check import off_drivable_counts

KEPT = "kept/"  # prefix of the kept predictions inside the per-sample parts


@dataclass
class CandidateSet:
    tokens: List[str]
    candidates: np.ndarray  # (N, K, P, 3) poses in each scene's ego frame
    scores: np.ndarray  # (N, K) the head's classification scores
    off_drivable: np.ndarray  # (N, K) footprint points the BEV head calls non-drivable
    features: np.ndarray  # (N, K, F) pie_agent.candidate_scorer.candidate_features (F: one of its LAYOUTS: with
    # the motion LiDAR and / or the ego-history columns: tracked path, history comfort)
    kept: Dict[str, np.ndarray] = field(default_factory=dict)  # prediction key -> (N, ...): the collectors' ``keep``


def _history(features: Dict[str, Any], key: str, comfort: bool) -> Optional[torch.Tensor]:
    if not comfort:
        return None
    if key not in features:
        raise KeyError(f"candidate features with history comfort: the features lack {EGO_HISTORY_KEY!r} (a feature "
                       "cache written before it: rebuild the cache)")
    return torch.as_tensor(features[key])


def _batch_arrays(pred: Dict[str, torch.Tensor], status: torch.Tensor, lidar: torch.Tensor, config,
                  previous_lidar: Optional[torch.Tensor] = None,
                  ego_history: Optional[torch.Tensor] = None) -> Dict[str, np.ndarray]:
    """Batched predictions -> the CandidateSet arrays of those samples (motion features with ``previous_lidar`` when
    ``config.motion_lidar_frames_back`` asks for them: the network may read the frame without the re-ranker;
    ego-history columns - tracked path and history comfort - with ``ego_history``)."""
    if not config.motion_lidar_frames_back:
        previous_lidar = None
    off = off_drivable_counts(pred["trajectory_candidates"], pred["bev_semantic_map"], config.bev_radius,
                              config.drivable_check_threshold)
    return {"candidates": pred["trajectory_candidates"].double().cpu().numpy(),
            "scores": pred["trajectory_scores"].float().cpu().numpy(), "off_drivable": off.cpu().numpy(),
            "features": candidate_features(pred, status, lidar, config.bev_radius, config.drivable_check_threshold,
                                           previous_lidar=previous_lidar, ego_history=ego_history).numpy()}


def _kept(pred: Dict[str, Any], keep: Sequence[str], as_batch: Callable[[Any], np.ndarray]) -> Dict[str, np.ndarray]:
    """The ``keep`` predictions of one sample or batch as (B, ...) arrays under :data:`KEPT` keys."""
    missing = [key for key in keep if key not in pred]
    if missing:
        raise KeyError(f"keep={list(keep)}: the network predicts no {missing} (it has "
                       f"{sorted(k for k in pred if not k.startswith('feature/'))})")
    return {KEPT + key: as_batch(pred[key]) for key in keep}


def _candidate_set(tokens: Sequence[str], parts: List[Dict[str, np.ndarray]]) -> CandidateSet:
    arrays = {key: np.concatenate([part[key] for part in parts]) for key in parts[0]}
    kept = {key[len(KEPT):]: arrays.pop(key) for key in list(arrays) if key.startswith(KEPT)}
    return CandidateSet(list(tokens), **arrays, kept=kept)


def collect_candidates(agent, loader, tokens: Sequence[str], seed: int = 0, progress: bool = True,
                       comfort: bool = False, keep: Sequence[str] = ()) -> CandidateSet:
    """Every candidate, score, drivable-check count and scorer feature of ``agent`` (a
    :class:`pie_agent.agent.PIEAgent` with the diffusion head) for each token of a scene ``loader``; the diffusion
    noise is seeded once for the whole pass. With ``motion_lidar_frames_back`` > 0 in the agent's config the
    features include the motion LiDAR ones (the loader must hold that frame's LiDAR); with ``comfort`` the history
    comfort columns (:mod:`pie_agent.candidate_comfort`) last. ``keep``: prediction keys (e.g. the dense head's
    ``dense_agent_states``) also returned, stacked, in ``CandidateSet.kept`` - the same pass, so the same noise."""
    from tqdm import tqdm

    if not agent.config.diffusion_head:
        raise ValueError("collect_candidates: the agent has no candidates (diffusion_head=False)")
    if not tokens:
        raise ValueError("collect_candidates: no tokens")
    torch.manual_seed(seed)
    parts = []
    for token in tqdm(tokens, desc="candidates", unit="scene", disable=not progress):
        pred = agent.predict(loader.get_agent_input_from_token(token))
        batch = {key: torch.from_numpy(value)[None] for key, value in pred.items()}
        parts.append(_batch_arrays(batch, batch["feature/status_feature"], batch["feature/lidar_feature"],
                                   agent.config, batch.get(f"feature/{PREVIOUS_LIDAR_KEY}"),
                                   _history(batch, f"feature/{EGO_HISTORY_KEY}", comfort)))
        parts[-1].update(_kept(pred, keep, lambda value: value[None]))
    return _candidate_set(tokens, parts)


@torch.no_grad()
def collect_from_cache(model, dataset, batch_size: int = 16, seed: int = 0, progress: bool = True,
                       comfort: bool = False, keep: Sequence[str] = ()) -> CandidateSet:
    """The same from a feature cache (:class:`navsim_ext.training.dataset.CacheOnlyDataset`: ``tokens`` and
    (features, targets) items), in batches: no sensor decoding, for the thousands of training scenes; ``keep`` as
    in :func:`collect_candidates`."""
    from torch.utils.data import DataLoader
    from tqdm import tqdm

    if not model.config.diffusion_head:
        raise ValueError("collect_from_cache: the model has no candidates (diffusion_head=False)")
    if not len(dataset):
        raise ValueError("collect_from_cache: empty dataset")
    was_training = model.training
    model.eval()
    torch.manual_seed(seed)
    parts = []
    try:
        for features, _ in tqdm(DataLoader(dataset, batch_size=batch_size, shuffle=False), desc="candidates",
                                unit="batch", disable=not progress):
            if model.config.motion_lidar_frames_back and PREVIOUS_LIDAR_KEY not in features:
                raise KeyError(f"collect_from_cache: motion_lidar_frames_back="
                               f"{model.config.motion_lidar_frames_back} and the cache has no {PREVIOUS_LIDAR_KEY!r} "
                               "(build it with the same motion_lidar_frames_back)")
            pred = model(features)
            parts.append(_batch_arrays(pred, features["status_feature"], features["lidar_feature"],
                                       model.config, features.get(PREVIOUS_LIDAR_KEY),
                                       _history(features, EGO_HISTORY_KEY, comfort)))
            parts[-1].update(_kept(pred, keep, lambda value: value.float().cpu().numpy()))
    finally:
        model.train(was_training)
    return _candidate_set(dataset.tokens, parts)


def score_candidates(candidates: CandidateSet, work: Path, metric_cache: str, split, worker: str = "sequential",
                     num_workers: int = 1, resume: bool = False) -> np.ndarray:
    """(N, K) EPDMS of every candidate: one trajectories file and one v2 evaluation folder per candidate index
    under ``work`` (a resume continues each folder's journal). A token the scorer marks invalid is an error."""
    from navsim_ext.evaluation import PDMBackend, TrajectoryFileSource, run_evaluation

    work = Path(work)
    work.mkdir(parents=True, exist_ok=True)
    k = candidates.scores.shape[1]
    for index in range(k):
        path = work / f"candidate_{index:02d}.npz"
        np.savez(path, tokens=np.asarray(candidates.tokens), poses=candidates.candidates[:, index],
                 interval_length=0.5)
        with contextlib.redirect_stdout(io.StringIO()):  # the per-run breakdown tables, not wanted 20 times
            run_evaluation(TrajectoryFileSource(str(path)), metric_cache_path=metric_cache,
                           output_dir=str(work / f"score_candidate_{index:02d}"), version="v2", split=split,
                           worker=worker, num_workers=num_workers, resume=resume, backend=PDMBackend("v2"),
                           show_progress=False)
    return candidate_metrics(work, candidates.tokens, k)[..., 0]


def candidate_metrics(work: Path, tokens: Sequence[str], num_candidates: int,
                      metrics: Sequence[str] = ("score",)) -> np.ndarray:
    """(N, K, M) values of ``metrics`` (per-token CSV columns, e.g. ``score`` = EPDMS and
    :data:`pie_agent.candidate_scorer.SUBSCORE_NAMES`) of candidates :func:`score_candidates` has scored under
    ``work``; NaN where a metric does not apply. A token the scorer marks invalid is an error."""
    from navsim_ext.synthetic.scene_breakdown import read_token_scores

    values = np.full((len(tokens), num_candidates, len(metrics)), np.nan)
    for index in range(num_candidates):
        folder = Path(work) / f"score_candidate_{index:02d}"
        per_token = read_token_scores(folder, metrics=tuple(metrics))
        missing = [t for t in tokens if t not in per_token]
        if missing:
            raise ValueError(f"candidate {index}: {len(missing)} token(s) not validly scored, "
                             f"e.g. {missing[0]} (see {folder})")
        values[:, index] = [[per_token[t][m] for m in metrics] for t in tokens]
    return values


Rule = Callable[[np.ndarray, np.ndarray], np.ndarray]  # (scores (N, K), off (N, K)) -> chosen index (N,)


def _drivable_top(k: int) -> Rule:
    def rule(scores: np.ndarray, off: np.ndarray) -> np.ndarray:
        allowed = np.zeros_like(scores, dtype=bool)
        np.put_along_axis(allowed, np.argsort(-scores, axis=1)[:, :k], True, axis=1)
        off = np.where(allowed, off, np.iinfo(np.int64).max)
        fewest = off == off.min(axis=1, keepdims=True)
        return np.where(fewest, scores, -np.inf).argmax(axis=1)
    return rule


RULES: Dict[str, Rule] = {
    "head": lambda scores, off: scores.argmax(axis=1),
    "drivable": _drivable_top(10 ** 9),
    "drivable_top3": _drivable_top(3),
    "drivable_top5": _drivable_top(5),
}


def selection_report(epdms: np.ndarray, scores: np.ndarray, off: np.ndarray,
                     picks: Optional[Dict[str, np.ndarray]] = None) -> Dict[str, Any]:
    """(N, K) per-candidate EPDMS in [0, 1], head scores and off-drivable counts -> mean EPDMS (percent) of
    ``oracle``, ``candidate_mean``, every rule of :data:`RULES` and every ``picks`` entry (name -> (N,) chosen
    index, e.g. a learned scorer's), and how often the head's pick is the best."""
    epdms, scores, off = np.asarray(epdms, dtype=np.float64), np.asarray(scores), np.asarray(off, dtype=np.int64)
    if epdms.shape != scores.shape or off.shape != scores.shape or epdms.ndim != 2 or len(epdms) == 0:
        raise ValueError(f"selection_report: epdms {epdms.shape}, scores {scores.shape}, off {off.shape} must be "
                         "the same non-empty (N, K)")
    rows = np.arange(len(epdms))
    report: Dict[str, Any] = {"scenes": len(epdms), "candidates": epdms.shape[1],
                              "oracle": round(100 * float(epdms.max(axis=1).mean()), 2),
                              "candidate_mean": round(100 * float(epdms.mean()), 2)}
    for name, rule in RULES.items():
        report[name] = round(100 * float(epdms[rows, rule(scores, off)].mean()), 2)
    for name, chosen in (picks or {}).items():
        report[name] = round(100 * float(epdms[rows, np.asarray(chosen, dtype=np.int64)].mean()), 2)
    head = RULES["head"](scores, off)
    report["head_is_best"] = round(float((epdms[rows, head] >= epdms.max(axis=1) - 1e-9).mean()), 4)
    report["scenes_with_a_perfect_candidate"] = round(float((epdms.max(axis=1) >= 1.0 - 1e-9).mean()), 4)
    return report


__all__ = ["CandidateSet", "collect_candidates", "collect_from_cache", "score_candidates", "candidate_metrics",
           "selection_report", "RULES"]
