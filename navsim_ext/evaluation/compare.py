"""Is agent A better than agent B on these scenes? A paired bootstrap over the scored tokens.

EPDMS / PDMS of a split is the mean of per-scene scores, so two agents scored on the same scenes differ by the
mean of their per-scene differences. Resampling the scenes (with replacement, the same draw for both agents)
gives a confidence interval of that difference: it says how much of a gap the choice of test scenes alone could
produce. It does not cover training noise (another seed of the same recipe); that needs more training runs.
"""
from __future__ import annotations

import math
from typing import Dict, Mapping

import numpy as np
from scipy import stats


def paired_score_difference(scores_a: Mapping[str, float], scores_b: Mapping[str, float], confidence: float = 0.95,
                            resamples: int = 10_000, seed: int = 0) -> Dict[str, float]:
    """``{token: score}`` of agents A and B -> mean of (A - B) over the tokens both scored, in points (x100), with
    a BCa bootstrap ``confidence`` interval (``low``, ``high``) and the number of ``scenes`` used.

    Tokens with a non-finite score in either agent are left out. ValueError when fewer than two tokens remain
    or ``confidence`` is not in (0, 1)."""
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence={confidence}: must be in (0, 1)")
    tokens = sorted(t for t in set(scores_a) & set(scores_b)
                    if math.isfinite(scores_a[t]) and math.isfinite(scores_b[t]))
    if len(tokens) < 2:
        raise ValueError(f"paired_score_difference: {len(tokens)} token(s) scored by both agents, need at least 2")
    differences = 100.0 * (np.array([scores_a[t] for t in tokens]) - np.array([scores_b[t] for t in tokens]))
    mean = float(differences.mean())
    if np.ptp(differences) == 0.0:  # identical per-scene gaps: the bootstrap distribution is a point
        low = high = mean
    else:
        result = stats.bootstrap((differences,), np.mean, confidence_level=confidence, n_resamples=resamples,
                                 method="BCa", random_state=np.random.default_rng(seed))
        low, high = float(result.confidence_interval.low), float(result.confidence_interval.high)
    return {"mean_difference": round(mean, 2), "low": round(low, 2), "high": round(high, 2),
            "confidence": confidence, "scenes": len(tokens)}


__all__ = ["paired_score_difference"]
