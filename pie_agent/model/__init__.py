"""PIE network blocks; see docs/pie_model.md for the block diagram and parameter table."""
from __future__ import annotations

from pie_agent.model.pie import FEATURE_KEYS, PIEModel

__all__ = ["PIEModel", "FEATURE_KEYS"]
