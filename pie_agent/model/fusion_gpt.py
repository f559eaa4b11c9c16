"""Transfuser's GPT fusion block (Chitta et al., TransFuser, PAMI 2022; navsim ``transfuser_backbone.GPT``).

Image and LiDAR anchor grids of the same width C are flattened to tokens in the order [image; LiDAR],
given a learned positional embedding, passed through ``n_layer`` pre-LayerNorm transformer blocks and a
final LayerNorm, and split back. Parameters: 24*C^2 + 348*C for 8x32 + 8x8 anchors and 2 layers.
"""
from __future__ import annotations

from typing import Tuple

import torch
import torch.nn.functional as F
from torch import nn


class SelfAttention(nn.Module):
    """Multi-head self-attention with separate key/query/value projections (Transfuser's layout)."""

    def __init__(self, dim: int, num_heads: int, attn_pdrop: float, resid_pdrop: float) -> None:
        super().__init__()
        if dim % num_heads != 0:
            raise ValueError(f"GPT width {dim} is not divisible by {num_heads} heads")
        self.key = nn.Linear(dim, dim)
        self.query = nn.Linear(dim, dim)
        self.value = nn.Linear(dim, dim)
        self.proj = nn.Linear(dim, dim)
        self.resid_drop = nn.Dropout(resid_pdrop)
        self.attn_pdrop = attn_pdrop
        self.num_heads = num_heads

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x: (B, T, C) -> (B, T, C)."""
        b, t, c = x.shape

        def heads(proj: nn.Linear) -> torch.Tensor:
            return proj(x).view(b, t, self.num_heads, c // self.num_heads).transpose(1, 2)

        drop = self.attn_pdrop if self.training else 0.0
        y = F.scaled_dot_product_attention(heads(self.query), heads(self.key), heads(self.value), dropout_p=drop)
        return self.resid_drop(self.proj(y.transpose(1, 2).reshape(b, t, c)))


class Block(nn.Module):
    """Pre-LN transformer block: x + attn(LN(x)), then x + MLP(LN(x)) with a ReLU MLP of width exp*C."""

    def __init__(self, dim: int, num_heads: int, block_exp: int, attn_pdrop: float, resid_pdrop: float) -> None:
        super().__init__()
        self.ln1 = nn.LayerNorm(dim)
        self.ln2 = nn.LayerNorm(dim)
        self.attn = SelfAttention(dim, num_heads, attn_pdrop, resid_pdrop)
        self.mlp = nn.Sequential(
            nn.Linear(dim, block_exp * dim), nn.ReLU(inplace=True), nn.Linear(block_exp * dim, dim),
            nn.Dropout(resid_pdrop),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x + self.attn(self.ln1(x))
        return x + self.mlp(self.ln2(x))


class GPT(nn.Module):
    """Token fusion of an image grid (B, C, Hi, Wi) and a LiDAR grid (B, C, Hl, Wl); returns both, same shapes."""

    def __init__(self, dim: int, image_grid: Tuple[int, int], lidar_grid: Tuple[int, int], n_layer: int = 2,
                 n_head: int = 4, block_exp: int = 4, embd_pdrop: float = 0.1, attn_pdrop: float = 0.1,
                 resid_pdrop: float = 0.1) -> None:
        super().__init__()
        self.dim = dim
        self.image_grid = tuple(image_grid)
        self.lidar_grid = tuple(lidar_grid)
        num_tokens = image_grid[0] * image_grid[1] + lidar_grid[0] * lidar_grid[1]
        self.pos_emb = nn.Parameter(torch.zeros(1, num_tokens, dim))
        self.drop = nn.Dropout(embd_pdrop)
        self.blocks = nn.Sequential(*[Block(dim, n_head, block_exp, attn_pdrop, resid_pdrop) for _ in range(n_layer)])
        self.ln_f = nn.LayerNorm(dim)
        self.apply(self._init_weights)

    @staticmethod
    def _init_weights(module: nn.Module) -> None:
        if isinstance(module, nn.Linear):
            nn.init.normal_(module.weight, mean=0.0, std=0.02)
            if module.bias is not None:
                nn.init.zeros_(module.bias)
        elif isinstance(module, nn.LayerNorm):
            nn.init.ones_(module.weight)
            nn.init.zeros_(module.bias)

    def forward(self, image: torch.Tensor, lidar: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        if tuple(image.shape[2:]) != self.image_grid or tuple(lidar.shape[2:]) != self.lidar_grid:
            raise ValueError(f"GPT expects grids {self.image_grid}/{self.lidar_grid}, "
                             f"got {tuple(image.shape[2:])}/{tuple(lidar.shape[2:])}")
        b, c = image.shape[:2]
        tokens = torch.cat([image.flatten(2).transpose(1, 2), lidar.flatten(2).transpose(1, 2)], dim=1)
        x = self.ln_f(self.blocks(self.drop(self.pos_emb + tokens)))
        n_img = image.shape[2] * image.shape[3]
        image_out = x[:, :n_img].transpose(1, 2).reshape(b, c, *self.image_grid)
        lidar_out = x[:, n_img:].transpose(1, 2).reshape(b, c, *self.lidar_grid)
        return image_out, lidar_out


__all__ = ["GPT"]
