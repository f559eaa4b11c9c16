"""Feature and target builders (``navsim.planning.training.abstract_feature_target_builder``, v1 = v2).

A builder's unique name is the stem of its cache file, so two builders of one agent must not share it. Each
returned tensor must have a fixed shape and dtype across samples (they are batched by default collate).
"""
from __future__ import annotations

import abc
from typing import Dict

import torch

from navsim_ext.common.scene import AgentInput, Scene


class AbstractFeatureBuilder(abc.ABC):
    """Turns an ``AgentInput`` (no ground truth) into named feature tensors."""

    @abc.abstractmethod
    def get_unique_name(self) -> str:
        """Cache file stem of this builder's output."""

    @abc.abstractmethod
    def compute_features(self, agent_input: AgentInput) -> Dict[str, torch.Tensor]:
        """Named, unbatched feature tensors of one sample."""


class AbstractTargetBuilder(abc.ABC):
    """Turns a full ``Scene`` (annotations, map, future frames) into named target tensors."""

    @abc.abstractmethod
    def get_unique_name(self) -> str:
        """Cache file stem of this builder's output."""

    @abc.abstractmethod
    def compute_targets(self, scene: Scene) -> Dict[str, torch.Tensor]:
        """Named, unbatched target tensors of one sample."""
