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

from typing import Dict, Optional, Tuple, Union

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
    return torch.addcmul(y, x, D.unsqueeze(-1) if D.dim() == 1 else D)


_MASK_CACHE: Dict[Tuple[int, str], Tuple[Tensor, Tensor]] = {}


def _tril_masks(T: int, device: torch.device) -> Tuple[Tensor, Tensor]:
    """(strictly_lower, above_diagonal) boolean (T, T) masks, built once per (T, device): rebuilding them in
    every call cost 6-10 % of a short-sequence forward. Read-only; never modify the returned tensors."""
    key = (T, str(device))
    masks = _MASK_CACHE.get(key)
    if masks is None:
        ones = torch.ones(T, T, dtype=torch.bool, device=device)
        masks = _MASK_CACHE.setdefault(key, (ones.tril(-1), ones.triu(1)))
    return masks


def _lower_cumsums(log_decay: Tensor) -> Tensor:
    """out[..., i, j] = sum_{k=j+1..i} a_k for i >= j and exactly 0 above the diagonal; (..., T) -> (..., T, T).

    A masked cumulative sum rather than a difference of cumulative sums, so that entries stay accurate
    when the running sum is large."""
    strictly_lower, _ = _tril_masks(log_decay.shape[-1], log_decay.device)
    return torch.where(strictly_lower, log_decay.unsqueeze(-1), log_decay.new_zeros(())).cumsum(dim=-2)


def segsum(log_decay: Tensor) -> Tensor:
    """Pairwise segment sums: out[..., i, j] = sum_{k=j+1..i} a_k for i >= j, -inf above the diagonal.

    a (..., T) -> (..., T, T); exp() of it is the lower-triangular decay matrix of one chunk.
    """
    _, above_diagonal = _tril_masks(log_decay.shape[-1], log_decay.device)
    return _lower_cumsums(log_decay).masked_fill(above_diagonal, float("-inf"))


def ssd_chunked(x: Tensor, dt: Tensor, A: Tensor, B: Tensor, C: Tensor, chunk_size: int,
                D: Optional[Tensor] = None, initial_states: Optional[Tensor] = None,
                return_final_states: bool = False) -> SSDOutput:
    """Chunked SSD scan (Mamba-2 "ssd_minimal" algorithm, with groups, D skip and padding).

    x (b, L, h, p), dt (b, L, h) > 0, A (h,) < 0, B/C (b, L, g, n), D (h,) | (h, p) | None,
    initial_states (b, h, p, n) | None  ->  y (b, L, h, p) [, final_states (b, h, p, n)].

    L need not be a multiple of ``chunk_size``: the tail is zero-padded with dt = 0 (decay 1, no input),
    which by causality changes neither the outputs nor the final state. ``chunk_size`` is the longest chunk:
    the ceil(L / chunk_size) chunks are evened out to minimise that padding. Work is O(L * chunk_size); the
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
    # As few chunks as chunk_size allows, evened out to pad as little as possible (L=70, chunk 64: 2 x 35,
    # not 64 + 58 padding); a sequence shorter than one chunk is one unpadded chunk.
    c = -(-L // int(chunk_size))
    Q = -(-L // c)
    pad = c * Q - L
    r = h // g
    x_dt = x * dt.unsqueeze(-1)  # (b, L, h, p)
    log_decay = dt * A  # (b, L, h)
    if pad:  # padding dt * x and dt * A with 0 is padding dt with 0
        x_dt = F.pad(x_dt, (0, 0, 0, 0, 0, pad))
        log_decay = F.pad(log_decay, (0, 0, 0, pad))
        B = F.pad(B, (0, 0, 0, 0, 0, pad))
        C = F.pad(C, (0, 0, 0, 0, 0, pad))

    # Layout: time-major (b, c, Q, g, r, p) is x's own memory order. A group's r heads share B and C, so the
    # matmuls against B/C fold those heads into one (r*p)-wide operand instead of broadcasting B/C r times;
    # only the intra-chunk product needs the head-major (b, c, g, r, Q, .) layout.
    x_dt = x_dt.reshape(b, c, Q, g, r, p)
    log_decay = log_decay.reshape(b, c, Q, g, r)
    cum_decay = log_decay.cumsum(dim=2)  # (b, c, Q, g, r)
    B_g = B.reshape(b, c, Q, g, n).transpose(2, 3)  # (b, c, g, Q, n)
    C_g = C.reshape(b, c, Q, g, n).transpose(2, 3)

    # 1. Intra-chunk (diagonal blocks of M): (C_i . B_j) * decay(j -> i), applied to dt * x. The causal mask
    #    goes on the per-group C.B (r times smaller than the per-head decays, whose upper triangle is exp(0)).
    _, above_diagonal = _tril_masks(Q, x.device)
    CB = (C_g @ B_g.transpose(-1, -2)).masked_fill_(above_diagonal, 0.0)  # (b, c, g, Q, Q)
    decay = torch.exp(_lower_cumsums(log_decay.permute(0, 1, 3, 4, 2)))  # (b, c, g, r, Q, Q)
    y_diag = (decay * CB.unsqueeze(3)) @ x_dt.permute(0, 1, 3, 4, 2, 5)  # (b, c, g, r, Q, p)
    y_diag = y_diag.permute(0, 1, 4, 2, 3, 5)  # (b, c, Q, g, r, p) view

    need_final = return_final_states
    if c == 1 and initial_states is None and not need_final:  # one chunk from a zero state: nothing enters it
        y = y_diag.reshape(b, Q, h, p)
    else:
        # 2. State each chunk hands on when started from zero: sum_j decay(j -> end) (dt x)_j B_j^T.
        #    Only chunks that hand a state on (all but the last, unless the final state is wanted) need it.
        last = c if need_final else c - 1
        decay_to_end = torch.exp(cum_decay[:, :last, -1:] - cum_decay[:, :last]).unsqueeze(-1)  # (b,c',Q,g,r,1)
        weighted = (x_dt[:, :last] * decay_to_end).reshape(b, last, Q, g, r * p).permute(0, 1, 3, 4, 2)
        chunk_states = weighted @ B_g[:, :last]  # (b, c', g, r*p, n)

        # 3.+4. Inter-chunk recurrence over the c chunk boundaries (linear in L; c is small for PIE's sizes),
        #    each chunk adding the contribution of its incoming state, decay(start -> i) * C_i . S_in, to its
        #    diagonal block. Chunk by chunk, so the c incoming states are never stacked into one tensor.
        chunk_decay = torch.exp(cum_decay[:, :, -1]).reshape(b, c, g, r, 1, 1)
        # unbind once: indexing [:, k] in the loop would make autograd write a full-size zero gradient per
        # chunk, O(c^2) in the backward pass
        y_chunks, C_chunks = y_diag.unbind(1), C_g.unbind(1)
        enter_decay = torch.exp(cum_decay).unsqueeze(-1).unbind(1)  # (b, Q, g, r, 1) each
        decays, states = chunk_decay.unbind(1), chunk_states.unbind(1)
        state = None if initial_states is None else initial_states.to(dtype).reshape(b, g, r, p, n)
        outputs = []
        for k in range(c):
            if state is None:  # zero incoming state
                outputs.append(y_chunks[k])
            else:
                y_in = (C_chunks[k] @ state.reshape(b, g, r * p, n).transpose(-1, -2))  # (b, g, Q, r*p)
                outputs.append(torch.addcmul(y_chunks[k], y_in.reshape(b, g, Q, r, p).transpose(1, 2),
                                             enter_decay[k]))
            if k < last:
                states_k = states[k].reshape(b, g, r, p, n)
                state = states_k if state is None else torch.addcmul(states_k, state, decays[k])
        y = torch.stack(outputs, dim=1).reshape(b, c * Q, h, p)

    y = _add_skip(y[:, :L], x, D).to(out_dtype)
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
