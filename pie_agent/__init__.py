"""pie_agent: the PIE planner (Bidirectional Mamba Fusion, Reasoning-Enhanced Decoder,
action-driven anchor selection, truncated diffusion head, Action-Motion Interaction) as a NAVSIM agent.

``from pie_agent import PIEConfig, PIEModel``; the model (and torch) is imported on first use only.
"""
from __future__ import annotations

from pie_agent.config import PIEConfig

__all__ = ["PIEConfig", "PIEModel"]


def __getattr__(name: str):
    if name == "PIEModel":
        from pie_agent.model.pie import PIEModel

        return PIEModel
    raise AttributeError(f"module 'pie_agent' has no attribute {name!r}")
