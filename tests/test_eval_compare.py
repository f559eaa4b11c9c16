"""Paired bootstrap of the per-scene score difference of two agents."""
from __future__ import annotations

import math

import numpy as np
import pytest

from navsim_ext.evaluation.compare import paired_score_difference


def test_interval_covers_the_mean_gap_and_shrinks_with_more_scenes():
    rng = np.random.default_rng(0)
    widths = []
    for n in (50, 800):
        base = rng.random(n)
        a = {f"t{i}": float(v) for i, v in enumerate(base)}
        b = {f"t{i}": float(v - 0.03 + 0.2 * rng.standard_normal()) for i, v in enumerate(base)}
        out = paired_score_difference(a, b, resamples=2000)
        assert out["scenes"] == n and out["low"] <= out["mean_difference"] <= out["high"]
        expected = 100 * np.mean([a[t] - b[t] for t in a])
        assert math.isclose(out["mean_difference"], round(expected, 2))
        widths.append(out["high"] - out["low"])
    assert widths[1] < widths[0] / 2  # ~1/sqrt(n): 4x narrower for 16x the scenes
    assert out["low"] > 0  # 3 points of true gap, 800 scenes, noise 20: clearly positive


def test_only_shared_finite_tokens_count_and_a_constant_gap_is_exact():
    a = {"x": 1.0, "y": 0.5, "z": 0.0, "w": float("nan")}
    b = {"x": 0.75, "y": 0.25, "z": -0.25, "only_b": 1.0}
    out = paired_score_difference(a, b)
    assert out == {"mean_difference": 25.0, "low": 25.0, "high": 25.0, "confidence": 0.95, "scenes": 3}


def test_bad_inputs():
    with pytest.raises(ValueError, match="need at least 2"):
        paired_score_difference({"x": 1.0}, {"x": 0.0, "y": 1.0})
    with pytest.raises(ValueError, match="confidence"):
        paired_score_difference({"x": 1.0, "y": 0.0}, {"x": 0.0, "y": 1.0}, confidence=95)
