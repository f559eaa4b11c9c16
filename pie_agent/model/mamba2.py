"""Mamba-2 block (Dao & Gu 2024) in pure PyTorch, state-dict compatible with ``mamba_ssm.Mamba2``.

Layout (mamba_ssm's non-fused reference path, ``rmsnorm=True, norm_before_gate=False``):
``in_proj`` -> split [z, x, B, C, dt] -> causal depthwise conv1d over xBC -> SiLU -> SSD scan
(:mod:`pie_agent.model.ssd`, scalar-times-identity A per head, D skip) -> ``norm(y * SiLU(z))`` -> ``out_proj``.

Parameters (E = expand * d_model, H = E / headdim, G = ngroups, N = d_state, conv_dim = E + 2GN), names and
shapes identical to mamba_ssm so a state dict loads either way:
``in_proj.weight (2E+2GN+H, d_model)``, ``conv1d.weight (conv_dim, 1, d_conv)``, ``conv1d.bias (conv_dim,)``,
``dt_bias (H,)``, ``A_log (H,)``, ``D (H,)``, ``norm.weight (E,)``, ``out_proj.weight (d_model, E)``.

Backends: ``"torch"`` (chunked SSD, any device), ``"cuda"`` (mamba_ssm's fused Triton kernel; needs CUDA
tensors and an installed ``mamba_ssm``), ``"auto"`` (cuda when both are available, else torch).
"""
from __future__ import annotations

import math
from typing import Optional, Tuple

import torch
import torch.nn as nn
import torch.nn.functional as F

from pie_agent.model.ssd import ssd_chunked, ssd_step

Tensor = torch.Tensor
_BACKENDS = ("auto", "torch", "cuda")
_HAS_RMS_NORM = hasattr(F, "rms_norm")
_CUDA_KERNEL = []  # memo: [] = not tried yet, [None] = unavailable, [fn] = mamba_split_conv1d_scan_combined


def cuda_kernel():
    """mamba_ssm's fused conv + SSD + gated-norm + out_proj kernel, or None when it cannot be imported."""
    if not _CUDA_KERNEL:
        try:
            from mamba_ssm.ops.triton.ssd_combined import mamba_split_conv1d_scan_combined
        except Exception:  # ImportError, or a broken CUDA/Triton install raising at import time
            mamba_split_conv1d_scan_combined = None
        _CUDA_KERNEL.append(mamba_split_conv1d_scan_combined)
    return _CUDA_KERNEL[0]


class RMSNormGated(nn.Module):
    """Gated RMSNorm of mamba_ssm (``layernorm_gated.RMSNorm``), no bias.

    ``norm_before_gate=False``: out = RMSNorm(x * SiLU(z)) * weight; ``True``: RMSNorm(x) * weight * SiLU(z).
    The mean square is taken over groups of ``group_size`` channels (default: all), in float32 at least.
    x, z (..., hidden_size) -> (..., hidden_size).
    """

    def __init__(self, hidden_size: int, eps: float = 1e-5, norm_before_gate: bool = False,
                 group_size: Optional[int] = None, device=None, dtype=None):
        super().__init__()
        group_size = hidden_size if group_size is None else group_size
        if hidden_size % group_size != 0:
            raise ValueError(f"mamba2.py: RMSNormGated hidden_size={hidden_size} is not a multiple of "
                             f"group_size={group_size}")
        self.eps, self.norm_before_gate, self.group_size = eps, norm_before_gate, group_size
        self.weight = nn.Parameter(torch.ones(hidden_size, device=device, dtype=dtype))

    def forward(self, x: Tensor, z: Optional[Tensor] = None) -> Tensor:
        out_dtype = x.dtype
        compute = torch.promote_types(x.dtype, torch.float32)
        x = x.to(compute)
        if z is not None and not self.norm_before_gate:
            x = x * F.silu(z.to(compute))
        grouped = x.reshape(*x.shape[:-1], -1, self.group_size)
        weight = self.weight.to(compute)
        if _HAS_RMS_NORM and grouped.shape[-2] == 1:  # torch >= 2.4: fewer passes, weight included
            out = F.rms_norm(x, (self.group_size,), weight=weight, eps=self.eps)
        else:
            grouped = grouped * torch.rsqrt(grouped.square().mean(dim=-1, keepdim=True) + self.eps)
            out = grouped.reshape(x.shape) * weight
        if z is not None and self.norm_before_gate:
            out = out * F.silu(z.to(compute))
        return out.to(out_dtype)


class Mamba2(nn.Module):
    """Mamba-2 mixer: (B, L, d_model) -> (B, L, d_model), causal in L.

    Defaults follow mamba_ssm except ``chunk_size`` (64 suits the 320-token BDM sequences and CPUs).
    ``dt`` is initialised log-uniformly in [dt_min, dt_max] (floored at dt_init_floor) with ``dt_bias`` its
    inverse softplus, A ~ U(A_init_range) with ``A_log = log A``, D = 1 -- as mamba_ssm does.
    """

    def __init__(self, d_model: int, d_state: int = 128, d_conv: int = 4, expand: int = 2, headdim: int = 64,
                 ngroups: int = 1, chunk_size: int = 64, A_init_range: Tuple[float, float] = (1.0, 16.0),
                 dt_min: float = 0.001, dt_max: float = 0.1, dt_init_floor: float = 1e-4,
                 dt_limit: Tuple[float, float] = (0.0, float("inf")), bias: bool = False, conv_bias: bool = True,
                 norm_eps: float = 1e-5, backend: str = "auto", layer_idx: Optional[int] = None,
                 device=None, dtype=None):
        super().__init__()
        factory = {"device": device, "dtype": dtype}
        self.d_model, self.d_state, self.d_conv, self.expand = d_model, d_state, d_conv, expand
        self.d_inner = expand * d_model
        if self.d_inner % headdim != 0:
            raise ValueError(f"mamba2.py: expand*d_model={self.d_inner} is not a multiple of headdim={headdim}")
        self.headdim, self.nheads = headdim, self.d_inner // headdim
        if self.nheads % ngroups != 0:
            raise ValueError(f"mamba2.py: nheads={self.nheads} is not a multiple of ngroups={ngroups}")
        if backend not in _BACKENDS:
            raise ValueError(f"mamba2.py: backend must be one of {_BACKENDS}, got {backend!r}")
        if not (0 < A_init_range[0] <= A_init_range[1]):
            raise ValueError(f"mamba2.py: A_init_range must satisfy 0 < low <= high, got {A_init_range}")
        self.ngroups, self.chunk_size, self.dt_limit = ngroups, chunk_size, tuple(dt_limit)
        self.backend, self.layer_idx = backend, layer_idx
        self.conv_dim = self.d_inner + 2 * ngroups * d_state

        # Order of the projected channels: [z (E), x (E), B (GN), C (GN), dt (H)].
        self.in_proj = nn.Linear(d_model, 2 * self.d_inner + 2 * ngroups * d_state + self.nheads, bias=bias,
                                 **factory)
        self.conv1d = nn.Conv1d(self.conv_dim, self.conv_dim, kernel_size=d_conv, groups=self.conv_dim,
                                padding=d_conv - 1, bias=conv_bias, **factory)
        dt = torch.exp(torch.rand(self.nheads, device=device) * (math.log(dt_max) - math.log(dt_min))
                       + math.log(dt_min)).clamp(min=dt_init_floor)
        self.dt_bias = nn.Parameter((dt + torch.log(-torch.expm1(-dt))).to(dtype))  # softplus^-1(dt)
        A = torch.empty(self.nheads, device=device).uniform_(*A_init_range)
        self.A_log = nn.Parameter(torch.log(A).to(dtype))
        self.D = nn.Parameter(torch.ones(self.nheads, **factory))
        for p in (self.dt_bias, self.A_log, self.D):  # mamba_ssm's marker for optimiser param groups
            p._no_weight_decay = True
        self.norm = RMSNormGated(self.d_inner, eps=norm_eps, norm_before_gate=False,
                                 group_size=self.d_inner // ngroups, **factory)
        self.out_proj = nn.Linear(self.d_inner, d_model, bias=bias, **factory)

    # ----------------------------------------------------------------------------------------------- helpers
    def _split(self, zxbcdt: Tensor) -> Tuple[Tensor, Tensor, Tensor]:
        return torch.split(zxbcdt, [self.d_inner, self.conv_dim, self.nheads], dim=-1)

    def _split_xbc(self, xBC: Tensor) -> Tuple[Tensor, Tensor, Tensor]:
        gn = self.ngroups * self.d_state
        return torch.split(xBC, [self.d_inner, gn, gn], dim=-1)

    def _A(self) -> Tensor:
        # exp in float32 at least: half-precision A_log would make A overflow to -inf
        return -torch.exp(self.A_log.to(torch.promote_types(self.A_log.dtype, torch.float32)))

    def _dt(self, dt_raw: Tensor) -> Tensor:
        dt = F.softplus(dt_raw + self.dt_bias.to(dt_raw.dtype))
        if self.dt_limit != (0.0, float("inf")):
            dt = dt.clamp(min=self.dt_limit[0], max=self.dt_limit[1])
        return dt

    def _use_cuda(self, u: Tensor, return_final_states: bool) -> bool:
        if self.backend == "torch":
            return False
        available = u.is_cuda and cuda_kernel() is not None
        if self.backend == "cuda":
            if not available:
                raise RuntimeError("mamba2.py: backend='cuda' needs CUDA input tensors and an importable "
                                   "mamba_ssm (pip install mamba-ssm); use backend='torch' or 'auto'")
            if return_final_states:
                raise NotImplementedError("mamba2.py: return_final_states is only implemented by the torch backend")
        return available and not return_final_states

    def _causal_conv(self, xBC: Tensor) -> Tensor:
        """Causal depthwise conv1d (B, L, conv_dim) -> (B, L, conv_dim): the first L outputs of ``self.conv1d``
        (padding d_conv-1), computed as d_conv shifted multiply-adds in the (B, L, channels) layout -- on
        CPU this beats the depthwise Conv1d kernel and its two transposes at PIE's short sequences."""
        batch, seqlen, channels = xBC.shape
        K = self.d_conv
        # (K, conv_dim): contiguous rows (a strided weight column makes each multiply-add ~3x slower);
        # tap K-1 multiplies the current token
        taps = self.conv1d.weight[:, 0, :].t().contiguous()
        padded = torch.cat([xBC.new_zeros(batch, K - 1, channels), xBC], dim=1)  # (B, L+K-1, conv_dim)
        current = padded[:, K - 1:]
        bias = self.conv1d.bias
        out = current * taps[K - 1] if bias is None else torch.addcmul(bias, current, taps[K - 1])
        for k in range(K - 1):  # in place is safe for autograd: no backward needs the running sum
            out.addcmul_(padded[:, k:k + seqlen], taps[k])
        return out

    def _check_input(self, u: Tensor) -> None:
        if u.dim() != 3 or u.shape[-1] != self.d_model:
            raise ValueError(f"mamba2.py: expected input (batch, seqlen, {self.d_model}), got {tuple(u.shape)}")

    # ----------------------------------------------------------------------------------------------- forward
    def forward(self, u: Tensor, return_final_states: bool = False):
        """u (B, L, d_model) -> out (B, L, d_model); with ``return_final_states`` also the inference cache
        ``(conv_state (B, conv_dim, d_conv), ssm_state (B, H, P, N))`` after the last token (prefill)."""
        self._check_input(u)
        batch, seqlen, _ = u.shape
        zxbcdt = self.in_proj(u)
        if self._use_cuda(u, return_final_states):
            return cuda_kernel()(
                zxbcdt, self.conv1d.weight.squeeze(1), self.conv1d.bias, self.dt_bias, self._A(), D=self.D,
                chunk_size=self.chunk_size, dt_limit=self.dt_limit, activation="silu",
                rmsnorm_weight=self.norm.weight, rmsnorm_eps=self.norm.eps, outproj_weight=self.out_proj.weight,
                outproj_bias=self.out_proj.bias, headdim=self.headdim, ngroups=self.ngroups,
                norm_before_gate=False)
        z, xBC_raw, dt = self._split(zxbcdt)
        x, B, C = self._split_xbc(F.silu(self._causal_conv(xBC_raw)))
        scan = ssd_chunked(
            x.reshape(batch, seqlen, self.nheads, self.headdim), self._dt(dt), self._A(),
            B.reshape(batch, seqlen, self.ngroups, self.d_state), C.reshape(batch, seqlen, self.ngroups, self.d_state),
            self.chunk_size, D=self.D, return_final_states=return_final_states)
        y, ssm_state = scan if return_final_states else (scan, None)
        out = self.out_proj(self.norm(y.reshape(batch, seqlen, self.d_inner), z))
        if not return_final_states:
            return out
        tail = xBC_raw[:, -self.d_conv:].transpose(1, 2)  # last d_conv conv inputs, zero-left-padded if L short
        conv_state = F.pad(tail, (self.d_conv - tail.shape[-1], 0))
        return out, (conv_state, ssm_state.to(u.dtype))

    # ----------------------------------------------------------------------------------------------- decoding
    def allocate_inference_cache(self, batch_size: int, max_seqlen: Optional[int] = None, dtype=None, **kwargs
                                 ) -> Tuple[Tensor, Tensor]:
        """Zero ``(conv_state (B, conv_dim, d_conv), ssm_state (B, H, P, N))`` for :meth:`step`."""
        device = self.out_proj.weight.device
        conv_dtype = self.conv1d.weight.dtype if dtype is None else dtype
        ssm_dtype = self.in_proj.weight.dtype if dtype is None else dtype
        conv_state = torch.zeros(batch_size, self.conv_dim, self.d_conv, device=device, dtype=conv_dtype)
        ssm_state = torch.zeros(batch_size, self.nheads, self.headdim, self.d_state, device=device, dtype=ssm_dtype)
        return conv_state, ssm_state

    @torch.no_grad()
    def step(self, hidden_states: Tensor, conv_state: Tensor, ssm_state: Tensor
             ) -> Tuple[Tensor, Tensor, Tensor]:
        """Decode one token: hidden_states (B, 1, d_model) -> (out (B, 1, d_model), conv_state, ssm_state).

        The two states are updated in place (as mamba_ssm does) and also returned.
        """
        if hidden_states.dim() != 3 or hidden_states.shape[1] != 1 or hidden_states.shape[2] != self.d_model:
            raise ValueError(f"mamba2.py: step() takes (batch, 1, {self.d_model}), got {tuple(hidden_states.shape)}")
        batch = hidden_states.shape[0]
        if conv_state.shape != (batch, self.conv_dim, self.d_conv) or \
                ssm_state.shape != (batch, self.nheads, self.headdim, self.d_state):
            raise ValueError(f"mamba2.py: step() got cache shapes {tuple(conv_state.shape)}, "
                             f"{tuple(ssm_state.shape)}; use allocate_inference_cache({batch})")
        z, xBC, dt = self._split(self.in_proj(hidden_states.squeeze(1)))
        conv_state.copy_(torch.roll(conv_state, shifts=-1, dims=-1))
        conv_state[:, :, -1] = xBC.to(conv_state.dtype)
        xBC = (conv_state * self.conv1d.weight.squeeze(1)).sum(dim=-1)
        if self.conv1d.bias is not None:
            xBC = xBC + self.conv1d.bias
        x, B, C = self._split_xbc(F.silu(xBC).to(hidden_states.dtype))
        y, new_state = ssd_step(
            ssm_state.to(torch.promote_types(ssm_state.dtype, torch.float32)),
            x.reshape(batch, self.nheads, self.headdim), self._dt(dt), self._A(),
            B.reshape(batch, self.ngroups, self.d_state), C.reshape(batch, self.ngroups, self.d_state), D=self.D)
        ssm_state.copy_(new_state)
        out = self.out_proj(self.norm(y.reshape(batch, self.d_inner).to(hidden_states.dtype), z))
        return out.unsqueeze(1), conv_state, ssm_state
