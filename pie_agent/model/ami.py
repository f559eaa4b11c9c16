"""Action-Motion Interaction (paper Sec. III-C, Fig. 4): one cross-attention applied twice, first with the ego
action feature as key/value, then with the agents' velocity (motion) features as key/value.

``shared=False`` gives the "Unshared" row of the paper's Table V: two separate attentions.
"""
from __future__ import annotations

import torch
from torch import nn


class CrossAttentionBlock(nn.Module):
    """Post-norm residual cross-attention: q <- LayerNorm(q + Dropout(MHA(q, kv, kv)))."""

    def __init__(self, d_model: int, num_heads: int, dropout: float = 0.0) -> None:
        super().__init__()
        self.attention = nn.MultiheadAttention(d_model, num_heads, dropout=dropout, batch_first=True)
        self.dropout = nn.Dropout(dropout)
        self.norm = nn.LayerNorm(d_model)

    def forward(self, queries: torch.Tensor, keyval: torch.Tensor) -> torch.Tensor:
        """queries (B, Q, D), keyval (B, M, D) -> (B, Q, D)."""
        attended = self.attention(queries, keyval, keyval, need_weights=False)[0]
        return self.norm(queries + self.dropout(attended))


class ActionMotionInteraction(nn.Module):
    """Planning queries (B, Q, D) attend to the action feature (B, 1, D), then to velocity features (B, N, D)."""

    def __init__(self, d_model: int, num_heads: int, shared: bool = True, dropout: float = 0.0) -> None:
        super().__init__()
        self.shared = shared
        self.action_attention = CrossAttentionBlock(d_model, num_heads, dropout)
        # Shared: the same weights serve both passes (registered once, so the state dict has no duplicates).
        self.motion_attention = None if shared else CrossAttentionBlock(d_model, num_heads, dropout)

    def forward(self, queries: torch.Tensor, action_feature: torch.Tensor,
                velocity_features: torch.Tensor) -> torch.Tensor:
        if action_feature.dim() == 2:
            action_feature = action_feature.unsqueeze(1)
        queries = self.action_attention(queries, action_feature)
        motion = self.action_attention if self.motion_attention is None else self.motion_attention
        return motion(queries, velocity_features)


__all__ = ["ActionMotionInteraction", "CrossAttentionBlock"]
