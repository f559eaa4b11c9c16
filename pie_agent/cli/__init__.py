"""Command-line tools of the PIE agent: ``cluster_anchors`` (anchor sets) and ``visualize`` (prediction PNGs)."""
from __future__ import annotations
