"""Bidirectional Mamba Fusion, BDM (PIE paper, "Bidirectional Mamba Fusion", Eq. 1-3 and its figure).

A drop-in replacement for one Transfuser ``GPT`` fusion block (one per backbone scale): it receives the
already pooled image grid (B, C, Hi, Wi) and LiDAR grid (B, C, Hl, Wl) -- 8x32 and 8x8 in Transfuser, LiDAR
already projected to the image width C -- and returns tensors of the same shapes.

    tokens  = [image; LiDAR] + pos                        (B, Ni+Nl, C)
    lidar_c = Branch_1(tokens)                            LiDAR-centric: the causal scan reads the image first
    image_c = Branch_2([LiDAR; image] + pos)              image-centric: the LiDAR first
    fused   = LayerNorm(lidar_c + image_c re-ordered to [image; LiDAR]),  split and reshaped back

Each branch is ``num_layers`` (paper: 2) pre-norm residual Mamba-2 layers, ``x <- x + Mamba2(LayerNorm(x))``
(mamba_ssm's ``Block`` "add -> norm -> mixer" form). The final shared LayerNorm plays the role of the GPT's
``ln_f`` so the fused map enters Transfuser's residual add at the scale the GPT output had.
``order="++"`` makes both branches LiDAR-centric (the paper's ablation row); ``"+-"`` is the BDM.

Positional information: a learned embedding (1, Ni+Nl, C) like the GPT's, added before both branches
(each token keeps its embedding in either order), initialised to zero as Transfuser does. The causal scan
alone only knows the 1-D scan position; the embedding tells it the 2-D cell and the modality. Its
Ni+Nl = 320 x C parameters are the ones the GPT had, which the parameter budget of the paper's table
keeps (pie-reference-facts section 7.3-7.4). ``pos_embedding=False`` removes it.
"""
from __future__ import annotations

from typing import Optional, Sequence, Tuple

import torch
import torch.nn as nn

from pie_agent.model.mamba2 import Mamba2

Tensor = torch.Tensor
_ORDERS = ("+-", "++")


class MambaResidualLayer(nn.Module):
    """x <- x + Mamba2(LayerNorm(x)); (B, L, d) -> (B, L, d)."""

    def __init__(self, d_model: int, **mamba_kwargs):
        super().__init__()
        self.norm = nn.LayerNorm(d_model)
        self.mixer = Mamba2(d_model, **mamba_kwargs)

    def forward(self, x: Tensor) -> Tensor:
        return x + self.mixer(self.norm(x))


class MambaBranch(nn.Sequential):
    """A stack of ``num_layers`` :class:`MambaResidualLayer`; (B, L, d) -> (B, L, d)."""

    def __init__(self, d_model: int, num_layers: int, **mamba_kwargs):
        super().__init__(*[MambaResidualLayer(d_model, **mamba_kwargs) for _ in range(num_layers)])


class BidirectionalMambaFusion(nn.Module):
    """forward(image_feat (B, C, Hi, Wi), lidar_feat (B, C, Hl, Wl)) -> (image_out, lidar_out), same shapes.

    ``image_hw`` / ``lidar_hw`` fix the token grid the positional embedding is learned for (Transfuser's
    pooled anchors 8x32 and 8x8); inputs of another size raise unless ``pos_embedding=False``.
    """

    def __init__(self, d_model: int, num_layers: int = 2, order: str = "+-", d_state: int = 128,
                 headdim: int = 64, expand: int = 2, d_conv: int = 4, ngroups: int = 1, chunk_size: int = 64,
                 image_hw: Sequence[int] = (8, 32), lidar_hw: Sequence[int] = (8, 8), pos_embedding: bool = True,
                 dropout: float = 0.0, backend: str = "auto"):
        super().__init__()
        if order not in _ORDERS:
            raise ValueError(f"fusion_bdm.py: order must be one of {_ORDERS}, got {order!r}")
        if num_layers < 1:
            raise ValueError(f"fusion_bdm.py: num_layers must be >= 1, got {num_layers}")
        self.d_model, self.num_layers, self.order = d_model, num_layers, order
        self.image_hw, self.lidar_hw = tuple(image_hw), tuple(lidar_hw)
        mamba_kwargs = dict(d_state=d_state, headdim=headdim, expand=expand, d_conv=d_conv, ngroups=ngroups,
                            chunk_size=chunk_size, backend=backend)
        self.lidar_centric = MambaBranch(d_model, num_layers, **mamba_kwargs)
        self.image_centric = MambaBranch(d_model, num_layers, **mamba_kwargs)  # LiDAR-centric too under "++"
        n_tokens = self.image_hw[0] * self.image_hw[1] + self.lidar_hw[0] * self.lidar_hw[1]
        self.pos_emb: Optional[nn.Parameter] = (
            nn.Parameter(torch.zeros(1, n_tokens, d_model)) if pos_embedding else None)
        self.drop = nn.Dropout(dropout)
        self.norm_out = nn.LayerNorm(d_model)

    def _check(self, image_feat: Tensor, lidar_feat: Tensor) -> None:
        for name, t in (("image_feat", image_feat), ("lidar_feat", lidar_feat)):
            if t.dim() != 4 or t.shape[1] != self.d_model:
                raise ValueError(f"fusion_bdm.py: {name} must be (B, {self.d_model}, H, W), got {tuple(t.shape)}")
        if image_feat.shape[0] != lidar_feat.shape[0]:
            raise ValueError(f"fusion_bdm.py: batch sizes differ: image {image_feat.shape[0]}, "
                             f"LiDAR {lidar_feat.shape[0]}")
        if self.pos_emb is not None and (tuple(image_feat.shape[2:]) != self.image_hw
                                         or tuple(lidar_feat.shape[2:]) != self.lidar_hw):
            raise ValueError(f"fusion_bdm.py: positional embedding was built for image {self.image_hw} and "
                             f"LiDAR {self.lidar_hw} grids, got {tuple(image_feat.shape[2:])} and "
                             f"{tuple(lidar_feat.shape[2:])} (pool the maps first, or pos_embedding=False)")

    def forward(self, image_feat: Tensor, lidar_feat: Tensor) -> Tuple[Tensor, Tensor]:
        self._check(image_feat, lidar_feat)
        batch, channels, hi, wi = image_feat.shape
        hl, wl = lidar_feat.shape[2:]
        n_image = hi * wi
        image_tokens = image_feat.flatten(2).transpose(1, 2)  # (B, Ni, C), row-major like the GPT
        lidar_tokens = lidar_feat.flatten(2).transpose(1, 2)  # (B, Nl, C)
        tokens = torch.cat([image_tokens, lidar_tokens], dim=1)
        if self.pos_emb is not None:
            tokens = tokens + self.pos_emb.to(tokens.dtype)
        tokens = self.drop(tokens)

        fused = self.lidar_centric(tokens)
        if self.order == "+-":
            reversed_tokens = torch.cat([tokens[:, n_image:], tokens[:, :n_image]], dim=1)  # [LiDAR; image]
            out = self.image_centric(reversed_tokens)
            fused = fused + torch.cat([out[:, -n_image:], out[:, :-n_image]], dim=1)  # back to [image; LiDAR]
        else:
            fused = fused + self.image_centric(tokens)
        fused = self.norm_out(fused)

        image_out = fused[:, :n_image].transpose(1, 2).reshape(batch, channels, hi, wi)
        lidar_out = fused[:, n_image:].transpose(1, 2).reshape(batch, channels, hl, wl)
        return image_out, lidar_out
