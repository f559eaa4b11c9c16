"""Reasoning-Enhanced Decoder (paper Sec. III-B, Fig. 3) and the plain Transformer decoder it replaces.

One decoder layer = a first stage over the learned queries and, when velocity prediction / AMI is on, a
second stage:

* first stage, RED: queries -> Mamba-2 -> MoE -> cross-attention to the encoder tokens (each a post-norm
  residual); the agent queries leaving it are the *box features*. Plain (Transfuser): ``nn.TransformerDecoderLayer``
  (self-attention, cross-attention, FFN).
* second stage: the encoder tokens pass a self-attention layer (chained across decoder layers), and the queries
  cross-attend to them a second time; the agent queries leaving it are the *velocity (motion) features*, the
  trajectory and action queries the trajectory / action features.
"""
from __future__ import annotations

from typing import Dict

import torch
from torch import nn

from pie_agent.config import PIEConfig
from pie_agent.model.ami import CrossAttentionBlock
from pie_agent.model.mamba2 import Mamba2
from pie_agent.model.moe import MoE


class REDLayer(nn.Module):
    """First stage of a RED layer: queries (B, Q, D), memory (B, M, D) -> queries (B, Q, D)."""

    def __init__(self, d_model: int, num_heads: int, num_experts: int, moe_hidden_dim: int, top_k: int,
                 mamba_d_state: int = 128, mamba_expand: int = 2, mamba_headdim: int = 64, mamba_d_conv: int = 4,
                 mamba_chunk_size: int = 64, dropout: float = 0.0) -> None:
        super().__init__()
        self.mamba = Mamba2(d_model, d_state=mamba_d_state, d_conv=mamba_d_conv, expand=mamba_expand,
                            headdim=mamba_headdim, chunk_size=mamba_chunk_size)
        self.moe = MoE(d_model, num_experts=num_experts, hidden_dim=moe_hidden_dim, top_k=top_k)
        self.cross_attention = nn.MultiheadAttention(d_model, num_heads, dropout=dropout, batch_first=True)
        self.norm1, self.norm2, self.norm3 = nn.LayerNorm(d_model), nn.LayerNorm(d_model), nn.LayerNorm(d_model)
        self.dropout = nn.Dropout(dropout)

    def forward(self, queries: torch.Tensor, memory: torch.Tensor) -> torch.Tensor:
        # The scan is causal: run it over the reversed query list so the planning queries (stored first)
        # come last and read every agent query before them.
        scanned = self.mamba(queries.flip(1)).flip(1)
        queries = self.norm1(queries + scanned)
        queries = self.norm2(queries + self.moe(queries))
        attended = self.cross_attention(queries, memory, memory, need_weights=False)[0]
        return self.norm3(queries + self.dropout(attended))


class VelocityStage(nn.Module):
    """Second stage: tokens <- SelfAttentionLayer(tokens); queries <- CrossAttention(queries, tokens)."""

    def __init__(self, d_model: int, num_heads: int, d_ffn: int, dropout: float = 0.0) -> None:
        super().__init__()
        self.encoder = nn.TransformerEncoderLayer(d_model, num_heads, d_ffn, dropout=dropout, batch_first=True)
        self.cross_attention = CrossAttentionBlock(d_model, num_heads, dropout)

    def forward(self, queries: torch.Tensor, tokens: torch.Tensor):
        tokens = self.encoder(tokens)
        return self.cross_attention(queries, tokens), tokens


def build_first_stage(config: PIEConfig) -> nn.Module:
    if config.use_red:
        return REDLayer(config.d_model, config.num_heads, config.num_experts, config.moe_hidden_dim, config.top_k,
                        config.red_mamba_d_state, config.red_mamba_expand, config.red_mamba_headdim,
                        config.mamba_d_conv, config.mamba_chunk_size, config.decoder_dropout)
    return nn.TransformerDecoderLayer(config.d_model, config.num_heads, config.d_ffn,
                                      dropout=config.decoder_dropout, batch_first=True)


class PlanningDecoder(nn.Module):
    """``num_decoder_layers`` layers; returns ``box_features`` (first-stage output of the last layer) and
    ``output`` (the last layer's output: second-stage output when present) both (B, Q, D)."""

    def __init__(self, config: PIEConfig) -> None:
        super().__init__()
        self.layers = nn.ModuleList([build_first_stage(config) for _ in range(config.num_decoder_layers)])
        self.stages = None
        if config.use_second_stage:
            self.stages = nn.ModuleList([VelocityStage(config.d_model, config.num_heads, config.d_ffn,
                                                       config.decoder_dropout)
                                         for _ in range(config.num_decoder_layers)])

    def forward(self, queries: torch.Tensor, memory: torch.Tensor) -> Dict[str, torch.Tensor]:
        tokens = memory
        box_features = queries
        for index, layer in enumerate(self.layers):
            queries = layer(queries, memory)
            box_features = queries
            if self.stages is not None:
                queries, tokens = self.stages[index](queries, tokens)
        return {"box_features": box_features, "output": queries}


__all__ = ["REDLayer", "VelocityStage", "PlanningDecoder", "build_first_stage"]
