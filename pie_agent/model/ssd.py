"""State-space duality (SSD) scan of Mamba-2 in pure PyTorch (Dao & Gu 2024; PIE paper Eq. 1-3).

Per head h, with scalar decay ``a_t = exp(dt_t * A_h)`` (A = a_h * I in the paper's notation) and
state ``S_t`` of shape (P, N):

    S_t = a_t * S_{t-1} + (dt_t * x_t) B_t^T,        y_t = S_t C_t + D_h * x_t

which unrolls to ``y = M (dt * x) + D * x`` with ``M_ts = C_t^T B_s prod_{k=s+1..t} a_k`` (Eq. 3).

Two implementations of the same map, with ``mamba_ssm``'s tensor conventions:

* :func:`ssd_chunked` -- the matmul-based chunked algorithm: quadratic (attention-like) inside chunks of
  length Q, a linear state-passing recurrence across chunks; O(L * Q) work, O(L) in sequence length.
* :func:`ssd_recurrent` -- the step-by-step recurrence (O(L) Python steps), the test reference.

Shapes: x (b, L, h, p); dt (b, L, h), already positive (softplus applied by the caller); A (h,),
negative; B, C (b, L, g, n) with g dividing h (head i uses group i // (h // g)); D (h,) or (h, p);
states (b, h, p, n).
"""
from __future__ import annotations

from typing import Optional, Tuple, Union

import torch
import torch.nn.functional as F

Tensor = torch.Tensor
SSDOutput = Union[Tensor, Tuple[Tensor, Tensor]]


def _check_shapes(x: Tensor, dt: Tensor, A: Tensor, B: Tensor, C: Tensor, D: Optional[Tensor],
                  initial_states: Optional[Tensor]) -> Tuple[int, int, int, int, int, int]:
    """Validate the SSD argument shapes; returns (b, L, h, p, g, n)."""
    if x.dim() != 4:
        raise ValueError(f"ssd.py: x must be (batch, seqlen, nheads, headdim), got shape {tuple(x.shape)}")
    b, L, h, p = x.shape
    if dt.shape != (b, L, h):
        raise ValueError(f"ssd.py: dt must be {(b, L, h)} to match x, got {tuple(dt.shape)}")
    if A.shape != (h,):
        raise ValueError(f"ssd.py: A must be ({h},) (one scalar decay per head), got {tuple(A.shape)}")
    if B.dim() != 4 or B.shape[:2] != (b, L) or B.shape != C.shape:
        raise ValueError(f"ssd.py: B and C must both be (batch={b}, seqlen={L}, ngroups, dstate), "
                         f"got {tuple(B.shape)} and {tuple(C.shape)}")
    g, n = B.shape[2], B.shape[3]
    if h % g != 0:
        raise ValueError(f"ssd.py: nheads={h} must be a multiple of ngroups={g}")
    if D is not None and D.shape not in ((h,), (h, p)):
        raise ValueError(f"ssd.py: D must be ({h},) or ({h}, {p}), got {tuple(D.shape)}")
    if initial_states is not None and initial_states.shape != (b, h, p, n):
        raise ValueError(f"ssd.py: initial_states must be {(b, h, p, n)}, got {tuple(initial_states.shape)}")
    return b, L, h, p, g, n


def _compute_dtype(x: Tensor) -> torch.dtype:
    """Half-precision inputs are scanned in float32 (decays underflow otherwise); float64 stays float64."""
    return torch.promote_types(x.dtype, torch.float32)


def _add_skip(y: Tensor, x: Tensor, D: Optional[Tensor]) -> Tensor:
    """y + D * x with D per head (h,) or per channel (h, p)."""
    if D is None:
        return y
    D = D.to(y.dtype)
    return y + x * (D.unsqueeze(-1) if D.dim() == 1 else D)


def segsum(log_decay: Tensor) -> Tensor:
    """Pairwise segment sums: out[..., i, j] = sum_{k=j+1..i} a_k for i >= j, -inf above the diagonal.

    Built with a masked cumulative sum instead of differencing the cumulative sum, so entries stay
    accurate even when the running sum is large. a (..., T) -> (..., T, T); exp() of it is the
    lower-triangular decay matrix of one chunk.
    """
    T = log_decay.shape[-1]
    rows = log_decay.unsqueeze(-1).expand(*log_decay.shape, T)  # rows[..., i, j] = a_i
    strictly_lower = torch.ones(T, T, dtype=torch.bool, device=log_decay.device).tril(-1)
    sums = rows.masked_fill(~strictly_lower, 0.0).cumsum(dim=-2)
    causal = torch.ones(T, T, dtype=torch.bool, device=log_decay.device).tril(0)
    return sums.masked_fill(~causal, float("-inf"))


def ssd_chunked(x: Tensor, dt: Tensor, A: Tensor, B: Tensor, C: Tensor, chunk_size: int,
                D: Optional[Tensor] = None, initial_states: Optional[Tensor] = None,
                return_final_states: bool = False) -> SSDOutput:
    """Chunked SSD scan (Mamba-2 "ssd_minimal" algorithm, with groups, D skip and padding).

    x (b, L, h, p), dt (b, L, h) > 0, A (h,) < 0, B/C (b, L, g, n), D (h,) | (h, p) | None,
    initial_states (b, h, p, n) | None  ->  y (b, L, h, p) [, final_states (b, h, p, n)].

    L need not be a multiple of ``chunk_size``: the tail is zero-padded with dt = 0 (decay 1, no input),
    which by causality changes neither the outputs nor the final state. Work is O(L * chunk_size); the
    chunk size only trades Python/matmul overhead against the Q x Q intra-chunk blocks.
    """
    b, L, h, p, g, n = _check_shapes(x, dt, A, B, C, D, initial_states)
    if chunk_size < 1:
        raise ValueError(f"ssd.py: chunk_size must be >= 1, got {chunk_size}")
    out_dtype, dtype = x.dtype, _compute_dtype(x)
    x, dt, B, C, A = (t.to(dtype) for t in (x, dt, B, C, A))
    if L == 0:
        y = x.new_zeros(b, 0, h, p).to(out_dtype)
        final = (x.new_zeros(b, h, p, n) if initial_states is None else initial_states.to(dtype)).to(out_dtype)
        return (y, final) if return_final_states else y
    Q = min(int(chunk_size), L)  # a sequence shorter than one chunk is one (unpadded) chunk
    pad = (-L) % Q
    if pad:
        x = F.pad(x, (0, 0, 0, 0, 0, pad))
        dt = F.pad(dt, (0, 0, 0, pad))
        B = F.pad(B, (0, 0, 0, 0, 0, pad))
        C = F.pad(C, (0, 0, 0, 0, 0, pad))
    c, r = (L + pad) // Q, h // g

    # Group-major layout (b, c, g, r, Q, .) lets the g groups' B/C broadcast over their r heads.
    x_dt = (x * dt.unsqueeze(-1)).reshape(b, c, Q, g, r, p).permute(0, 1, 3, 4, 2, 5)
    log_decay = (dt * A).reshape(b, c, Q, g, r).permute(0, 1, 3, 4, 2)  # (b, c, g, r, Q)
    cum_decay = log_decay.cumsum(dim=-1)
    B_g = B.reshape(b, c, Q, g, n).permute(0, 1, 3, 2, 4).unsqueeze(3)  # (b, c, g, 1, Q, n)
    C_g = C.reshape(b, c, Q, g, n).permute(0, 1, 3, 2, 4).unsqueeze(3)

    # 1. Intra-chunk (diagonal blocks of M): (C_i . B_j) * decay(j -> i), applied to dt * x.
    scores = (C_g @ B_g.transpose(-1, -2)) * torch.exp(segsum(log_decay))  # (b, c, g, r, Q, Q)
    y = scores @ x_dt  # (b, c, g, r, Q, p)

    # 2. State each chunk hands on when started from zero: sum_j decay(j -> end) (dt x)_j B_j^T.
    decay_to_end = torch.exp(cum_decay[..., -1:] - cum_decay).unsqueeze(-1)  # (b, c, g, r, Q, 1)
    chunk_states = (x_dt * decay_to_end).transpose(-1, -2) @ B_g  # (b, c, g, r, p, n)

    # 3. Inter-chunk recurrence over the c chunk boundaries (linear in L; c is small for the sizes PIE uses).
    chunk_decay = torch.exp(cum_decay[..., -1])  # (b, c, g, r)
    if initial_states is None:
        state = x.new_zeros(b, g, r, p, n)
    else:
        state = initial_states.to(dtype).reshape(b, g, r, p, n)
    entering = []
    # unbind once: indexing [:, k] in the loop would make autograd write a full-size zero gradient per
    # chunk, O(c^2) in the backward pass
    for decay_k, states_k in zip(chunk_decay[..., None, None].unbind(1), chunk_states.unbind(1)):
        entering.append(state)
        state = state * decay_k + states_k
    states_in = torch.stack(entering, dim=1)  # (b, c, g, r, p, n)

    # 4. Contribution of the incoming state: decay(start -> i) * C_i . S_in.
    y = y + (C_g @ states_in.transpose(-1, -2)) * torch.exp(cum_decay).unsqueeze(-1)

    y = y.permute(0, 1, 4, 2, 3, 5).reshape(b, c * Q, h, p)[:, :L]
    y = _add_skip(y, x[:, :L], D).to(out_dtype)
    if return_final_states:
        return y, state.reshape(b, h, p, n).to(out_dtype)
    return y


def ssd_step(state: Tensor, x_t: Tensor, dt_t: Tensor, A: Tensor, B_t: Tensor, C_t: Tensor,
             D: Optional[Tensor] = None) -> Tuple[Tensor, Tensor]:
    """One recurrence step. state (b, h, p, n), x_t (b, h, p), dt_t (b, h), A (h,), B_t/C_t (b, g, n)
    -> (y_t (b, h, p), new_state (b, h, p, n))."""
    h, g = x_t.shape[1], B_t.shape[1]
    if h % g != 0:
        raise ValueError(f"ssd.py: nheads={h} must be a multiple of ngroups={g}")
    B_h = B_t.repeat_interleave(h // g, dim=1)  # (b, h, n)
    C_h = C_t.repeat_interleave(h // g, dim=1)
    decay = torch.exp(dt_t * A)  # (b, h)
    new_state = state * decay[..., None, None] + (dt_t.unsqueeze(-1) * x_t).unsqueeze(-1) * B_h.unsqueeze(2)
    y_t = (new_state @ C_h.unsqueeze(-1)).squeeze(-1)
    return _add_skip(y_t, x_t, D), new_state


def ssd_recurrent(x: Tensor, dt: Tensor, A: Tensor, B: Tensor, C: Tensor, D: Optional[Tensor] = None,
                  initial_states: Optional[Tensor] = None, return_final_states: bool = False) -> SSDOutput:
    """Reference SSD scan, one time step at a time (same arguments and outputs as :func:`ssd_chunked`,
    without ``chunk_size``). Slow (L Python steps); meant for tests and benchmarks."""
    b, L, h, p, g, n = _check_shapes(x, dt, A, B, C, D, initial_states)
    out_dtype, dtype = x.dtype, _compute_dtype(x)
    x, dt, B, C, A = (t.to(dtype) for t in (x, dt, B, C, A))
    state = x.new_zeros(b, h, p, n) if initial_states is None else initial_states.to(dtype)
    ys = []
    # unbind (not x[:, t]) so that the backward pass stays O(L), see ssd_chunked
    for x_t, dt_t, B_t, C_t in zip(x.unbind(1), dt.unbind(1), B.unbind(1), C.unbind(1)):
        y_t, state = ssd_step(state, x_t, dt_t, A, B_t, C_t, D)
        ys.append(y_t)
    y = (torch.stack(ys, dim=1) if ys else x.new_zeros(b, 0, h, p)).to(out_dtype)
    if return_final_states:
        return y, state.to(out_dtype)
    return y
