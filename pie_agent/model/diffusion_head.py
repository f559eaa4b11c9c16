"""Truncated-diffusion trajectory decoder of DiffusionDrive (Liao et al., CVPR 2025), written from its description.

Anchors (B, K, P, 2) are normalised to [-1, 1], noised with a DDIM schedule truncated to small timesteps
(training t ~ U{0..49}; inference starts at t = 8 and denoises in 2 steps, timesteps 10 -> 0), encoded as
mode queries, and refined by ``layers`` decoder layers that each predict a per-mode score and a pose offset.
The output trajectory is the mode with the highest score of the last layer.
"""
from __future__ import annotations

import math
from typing import Callable, Dict, List, Optional, Tuple

import torch
import torch.nn.functional as F
from torch import nn

# DiffusionDrive's per-axis normalisation ranges (metres): x in [-1.2, 55.7], y in [-20, 26].
_X_OFFSET, _X_RANGE, _Y_OFFSET, _Y_RANGE = 1.2, 56.9, 20.0, 46.0


def normalize_xy(xy: torch.Tensor) -> torch.Tensor:
    """Metric (..., 2) -> [-1, 1] (DiffusionDrive ``norm_odo``)."""
    return torch.stack([2 * (xy[..., 0] + _X_OFFSET) / _X_RANGE - 1, 2 * (xy[..., 1] + _Y_OFFSET) / _Y_RANGE - 1], -1)


def denormalize_xy(xy: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`normalize_xy`."""
    return torch.stack([(xy[..., 0] + 1) / 2 * _X_RANGE - _X_OFFSET, (xy[..., 1] + 1) / 2 * _Y_RANGE - _Y_OFFSET], -1)


class DDIMSchedule(nn.Module):
    """DDIM with the "scaled_linear" beta schedule (beta from 1e-4 to 0.02 in sqrt space), eta = 0,
    ``prediction_type="sample"`` (the network predicts x0), x0 clipped to [-1, 1], alpha_bar(-1) = 1."""

    def __init__(self, num_train_timesteps: int = 1000, beta_start: float = 1e-4, beta_end: float = 0.02) -> None:
        super().__init__()
        betas = torch.linspace(beta_start ** 0.5, beta_end ** 0.5, num_train_timesteps, dtype=torch.float64) ** 2
        self.register_buffer("alphas_cumprod", torch.cumprod(1.0 - betas, dim=0).float(), persistent=False)

    def add_noise(self, x0: torch.Tensor, noise: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """q(x_t | x0) = sqrt(a_t) x0 + sqrt(1 - a_t) eps; x0, noise (B, ...), t (B,) long."""
        a = self.alphas_cumprod[t].view(-1, *([1] * (x0.dim() - 1)))
        return a.sqrt() * x0 + (1 - a).sqrt() * noise

    def step(self, x0_pred: torch.Tensor, t: int, sample: torch.Tensor, prev_t: int) -> torch.Tensor:
        """Deterministic DDIM update x_t -> x_{prev_t} given the predicted clean sample."""
        a_t = self.alphas_cumprod[t]
        a_prev = self.alphas_cumprod[prev_t] if prev_t >= 0 else torch.ones_like(a_t)
        eps = (sample - a_t.sqrt() * x0_pred) / (1 - a_t).sqrt()  # from the unclipped x0, as diffusers does
        return a_prev.sqrt() * x0_pred.clamp(-1, 1) + (1 - a_prev).sqrt() * eps


def sine_embed_points(points: torch.Tensor, num_feats: int = 64) -> torch.Tensor:
    """(..., 2) metric (x, y) -> (..., num_feats): num_feats/2 sin/cos features of y*2pi then of x*2pi."""
    half = num_feats // 2
    dim_t = 10000 ** (2 * (torch.arange(half, device=points.device) // 2).float() / half)

    def encode(value: torch.Tensor) -> torch.Tensor:
        phase = value[..., None] * (2 * math.pi) / dim_t
        return torch.stack([phase[..., 0::2].sin(), phase[..., 1::2].cos()], dim=-1).flatten(-2)

    return torch.cat([encode(points[..., 1]), encode(points[..., 0])], dim=-1)


def timestep_embedding(t: torch.Tensor, dim: int) -> torch.Tensor:
    """Transformer sinusoidal embedding of integer timesteps (B,) -> (B, dim)."""
    half = dim // 2
    freqs = torch.exp(-math.log(10000) * torch.arange(half, device=t.device).float() / (half - 1))
    phase = t.float()[:, None] * freqs[None]
    return torch.cat([phase.sin(), phase.cos()], dim=-1)


class GridSampleBEVAttention(nn.Module):
    """Each mode query gathers BEV features at its P waypoints (bilinear) and mixes them with softmax weights."""

    def __init__(self, d_model: int, num_points: int, bev_radius: float = 32.0, dropout: float = 0.1) -> None:
        super().__init__()
        self.value_proj = nn.Sequential(nn.Conv2d(d_model, d_model, 3, padding=1), nn.ReLU(inplace=True))
        self.attention_weights = nn.Linear(d_model, num_points)
        self.output_proj = nn.Linear(d_model, d_model)
        self.dropout = nn.Dropout(dropout)
        self.bev_radius = bev_radius
        nn.init.zeros_(self.attention_weights.weight)
        nn.init.zeros_(self.attention_weights.bias)
        nn.init.xavier_uniform_(self.output_proj.weight)
        nn.init.zeros_(self.output_proj.bias)

    def forward(self, queries: torch.Tensor, points: torch.Tensor, value: torch.Tensor) -> torch.Tensor:
        """queries (B, K, D), points (B, K, P, 2) metric, value = value_proj(bev) (B, D, H, W) -> (B, K, D)."""
        # BEV rows run along x, columns along y: grid_sample wants (column, row) in [-1, 1].
        grid = torch.stack([points[..., 1], points[..., 0]], dim=-1) / self.bev_radius
        sampled = F.grid_sample(value, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
        weights = self.attention_weights(queries).softmax(-1).unsqueeze(1)  # (B, 1, K, P)
        out = self.output_proj((weights * sampled).sum(-1).transpose(1, 2))
        return queries + self.dropout(out)


class DiffusionDecoderLayer(nn.Module):
    """BEV grid-sample attention, agent and ego cross-attention, FFN, FiLM by the timestep, cls + reg heads."""

    def __init__(self, d_model: int, d_ffn: int, num_heads: int, num_poses: int, dropout: float = 0.0,
                 bev_radius: float = 32.0, residual_dropout: float = 0.1) -> None:
        super().__init__()
        self.num_poses = num_poses
        self.cross_bev_attention = GridSampleBEVAttention(d_model, num_poses, bev_radius, residual_dropout)
        self.cross_agent_attention = nn.MultiheadAttention(d_model, num_heads, dropout=dropout, batch_first=True)
        self.cross_ego_attention = nn.MultiheadAttention(d_model, num_heads, dropout=dropout, batch_first=True)
        self.ffn = nn.Sequential(nn.Linear(d_model, d_ffn), nn.ReLU(inplace=True), nn.Linear(d_ffn, d_model))
        self.norm1, self.norm2, self.norm3 = nn.LayerNorm(d_model), nn.LayerNorm(d_model), nn.LayerNorm(d_model)
        self.dropout1, self.dropout2 = nn.Dropout(residual_dropout), nn.Dropout(residual_dropout)
        self.time_modulation = nn.Sequential(nn.Mish(), nn.Linear(d_model, 2 * d_model))
        layers: List[nn.Module] = []
        for _ in range(2):
            layers += [nn.Linear(d_model, d_model), nn.ReLU(inplace=True), nn.LayerNorm(d_model)]
        self.cls_branch = nn.Sequential(*layers, nn.Linear(d_model, 1))
        nn.init.constant_(self.cls_branch[-1].bias, -math.log(99.0))  # prior probability 0.01
        self.reg_branch = nn.Sequential(nn.Linear(d_model, d_model), nn.ReLU(inplace=True),
                                        nn.Linear(d_model, d_model), nn.ReLU(inplace=True),
                                        nn.Linear(d_model, num_poses * 3))

    def forward(self, feature: torch.Tensor, points: torch.Tensor, bev_value: torch.Tensor, agents: torch.Tensor,
                ego: torch.Tensor, time_embed: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        """feature (B, K, D), points (B, K, P, 2) -> poses (B, K, P, 3), scores (B, K)."""
        q = self.cross_bev_attention(feature, points, bev_value)
        q = self.norm1(q + self.dropout1(self.cross_agent_attention(q, agents, agents, need_weights=False)[0]))
        q = self.norm2(q + self.dropout2(self.cross_ego_attention(q, ego, ego, need_weights=False)[0]))
        q = self.norm3(self.ffn(q))  # DiffusionDrive has no residual around this FFN
        scale, shift = self.time_modulation(time_embed).chunk(2, dim=-1)
        q = q * (1 + scale) + shift
        b, k = q.shape[:2]
        offsets = self.reg_branch(q).view(b, k, self.num_poses, 3)
        poses = torch.cat([offsets[..., :2] + points, offsets[..., 2:].tanh() * math.pi], dim=-1)
        return poses, self.cls_branch(q).squeeze(-1)


class TruncatedDiffusionHead(nn.Module):
    """Anchors -> K scored trajectories. ``refine_queries`` (e.g. Action-Motion Interaction) may rewrite the
    mode queries before the decoder layers."""

    def __init__(self, d_model: int, d_ffn: int, num_heads: int, num_poses: int = 8, num_layers: int = 2,
                 num_train_timesteps: int = 1000, train_max_timestep: int = 50, inference_start_timestep: int = 8,
                 inference_steps: int = 2, inference_step_ratio: int = 10, dropout: float = 0.0,
                 bev_radius: float = 32.0, residual_dropout: float = 0.1) -> None:
        super().__init__()
        self.num_poses = num_poses
        self.schedule = DDIMSchedule(num_train_timesteps)
        self.train_max_timestep = train_max_timestep
        self.inference_start_timestep = inference_start_timestep
        self.inference_timesteps = [i * inference_step_ratio for i in reversed(range(inference_steps))]
        self.d_model = d_model
        self.plan_anchor_encoder = nn.Sequential(nn.Linear(num_poses * 64, d_model), nn.ReLU(inplace=True),
                                                 nn.LayerNorm(d_model), nn.Linear(d_model, d_model))
        self.time_mlp = nn.Sequential(nn.Linear(d_model, 4 * d_model), nn.Mish(), nn.Linear(4 * d_model, d_model))
        self.layers = nn.ModuleList([DiffusionDecoderLayer(d_model, d_ffn, num_heads, num_poses, dropout, bev_radius,
                                                           residual_dropout) for _ in range(num_layers)])

    def _decode(self, points: torch.Tensor, t: torch.Tensor, bev_values: List[torch.Tensor], agents: torch.Tensor,
                ego: torch.Tensor, refine: Optional[Callable[[torch.Tensor], torch.Tensor]]):
        b, k = points.shape[:2]
        feature = self.plan_anchor_encoder(sine_embed_points(points).flatten(-2))
        if refine is not None:
            feature = refine(feature)
        time_embed = self.time_mlp(timestep_embedding(t, self.d_model)).view(b, 1, -1)
        poses_list, scores_list = [], []
        for layer, value in zip(self.layers, bev_values):
            poses, scores = layer(feature, points, value, agents, ego, time_embed)
            poses_list.append(poses)
            scores_list.append(scores)
            points = poses[..., :2].detach()  # next layer refines from this layer's waypoints; same query feature
        return poses_list, scores_list

    def forward(self, anchors: torch.Tensor, bev_feature: torch.Tensor, agents: torch.Tensor, ego: torch.Tensor,
                refine_queries: Optional[Callable[[torch.Tensor], torch.Tensor]] = None) -> Dict[str, torch.Tensor]:
        """anchors (B, K, P, 2), bev_feature (B, D, H, W), agents (B, N, D), ego (B, 1, D) -> dict with
        ``trajectory`` (B, P, 3), ``trajectory_candidates`` (B, K, P, 3), ``trajectory_scores`` (B, K) and, in
        training, every layer's ``diffusion_poses_<i>`` / ``diffusion_scores_<i>`` for the loss."""
        b = anchors.shape[0]
        # value_proj depends only on the BEV map: compute once per layer, reuse across denoising steps.
        bev_values = [layer.cross_bev_attention.value_proj(bev_feature) for layer in self.layers]
        x0 = normalize_xy(anchors)
        if self.training:
            t = torch.randint(0, self.train_max_timestep, (b,), device=anchors.device)
            noisy = self.schedule.add_noise(x0, torch.randn_like(x0), t).clamp(-1, 1)
            poses_list, scores_list = self._decode(denormalize_xy(noisy), t, bev_values, agents, ego, refine_queries)
        else:
            t0 = torch.full((b,), self.inference_start_timestep, dtype=torch.long, device=anchors.device)
            sample = self.schedule.add_noise(x0, torch.randn_like(x0), t0)
            steps = self.inference_timesteps
            for index, k in enumerate(steps):
                t = torch.full((b,), k, dtype=torch.long, device=anchors.device)
                points = denormalize_xy(sample.clamp(-1, 1))
                poses_list, scores_list = self._decode(points, t, bev_values, agents, ego, refine_queries)
                if index + 1 < len(steps):  # the last DDIM update would not be used
                    sample = self.schedule.step(normalize_xy(poses_list[-1][..., :2]), k, sample, k - 1)
        poses, scores = poses_list[-1], scores_list[-1]
        best = scores.argmax(dim=-1)
        out = {"trajectory": poses[torch.arange(b, device=poses.device), best],
               "trajectory_candidates": poses, "trajectory_scores": scores, "trajectory_mode": best}
        if self.training:
            for index, (p, s) in enumerate(zip(poses_list, scores_list)):
                out[f"diffusion_poses_{index}"] = p
                out[f"diffusion_scores_{index}"] = s
        return out


__all__ = ["TruncatedDiffusionHead", "DiffusionDecoderLayer", "DDIMSchedule", "normalize_xy", "denormalize_xy",
           "sine_embed_points", "timestep_embedding"]
