"""Self-contained, vectorised re-implementation of the NAVSIM PDM scorer (v2 EPDMS and v1.1 PDMS).

Public API: :func:`load_metric_cache`, :class:`MetricCacheLoader`, :func:`pdm_score`, :func:`pdm_score_batch`,
:func:`two_frame_extended_comfort`, :func:`one_stage_score`, :class:`PDMScorerConfig` (v2), :class:`PDMScorerConfigV1`.
See docs/pdm_scorer.md.
"""
from __future__ import annotations

from navsim_ext.pdm.cache import MetricCache, MetricCacheLoader, load_metric_cache, save_metric_cache
from navsim_ext.pdm.config import PDMScorerConfig, PDMScorerConfigV1
from navsim_ext.pdm.metrics.extended_comfort import two_frame_extended_comfort
from navsim_ext.pdm.official_reader import UnsafePickleError
from navsim_ext.pdm.scorer import (V1_KEYS, V2_KEYS, infer_start_adjacent_mapping, one_stage_score, one_stage_scores,
                                   pdm_score, pdm_score_batch, score_proposals, score_simulated)

__all__ = ["MetricCache", "MetricCacheLoader", "load_metric_cache", "save_metric_cache", "PDMScorerConfig",
           "PDMScorerConfigV1", "two_frame_extended_comfort", "UnsafePickleError", "V1_KEYS", "V2_KEYS",
           "infer_start_adjacent_mapping", "one_stage_score", "one_stage_scores", "pdm_score", "pdm_score_batch",
           "score_proposals", "score_simulated"]
