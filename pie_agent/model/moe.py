"""Top-K gated Mixture of Experts (PIE paper Eq. 4-6) with its three gate refinements.

    y = sum_i G(x)_i E_i(x),      G(x) = Softmax(TopK(x W_g, k))                       (Eq. 4, 5, 6)

Refinements the paper lists (its "Mixture of Experts" paragraph), implemented as in the lucidrains
``mixture-of-experts`` design it appears to follow (pie-reference-facts section 5):

1. normalised top-k weights: the softmax runs over the kept logits only, so a token's weights sum to 1;
2. random dropout of the secondary gate outputs, in training only: each non-primary choice is dropped
   with probability ``secondary_dropout`` if given, else kept with probability min(1, g_i / threshold)
   (lucidrains' "random" policy, threshold 0.2) -- dropped choices free capacity and the remaining
   weights are renormalised;
3. capacity: each expert takes at most ``capacity`` assignments per sequence; an assignment that does not
   fit is re-routed to the token's next-best expert (see :func:`route`).

The auxiliary load-balancing loss (Switch/GShard form, not in the paper, used by lucidrains):
``aux = loss_coef * E * sum_e f_e * P_e`` with f_e the fraction of tokens whose first choice is e and P_e
the mean full-softmax probability of e. After each forward it is stored as ``module.aux_loss`` (a scalar
tensor with gradient to ``w_gate``); :func:`moe_aux_loss` sums it over every MoE inside a model.
"""
from __future__ import annotations

import math
from typing import Optional, Tuple

import torch
import torch.nn as nn
import torch.nn.functional as F

Tensor = torch.Tensor


def expert_capacity(num_tokens: int, num_experts: int, top_k: int, capacity_factor: Optional[float],
                    min_capacity: int = 4) -> int:
    """Assignments one expert accepts per sequence: ceil(factor * k * T / E), at least ``min_capacity``,
    at most T (an expert sees a token once). ``capacity_factor=None`` means unlimited (T)."""
    if capacity_factor is None:
        return num_tokens
    if capacity_factor <= 0:
        raise ValueError(f"moe.py: capacity_factor must be > 0 or None, got {capacity_factor}")
    cap = math.ceil(capacity_factor * top_k * num_tokens / num_experts)
    return int(min(num_tokens, max(min_capacity, cap)))


def route(logits: Tensor, top_k: int, capacity: int, demand: Optional[Tensor] = None) -> Tuple[Tensor, Tensor]:
    """Capacity-aware top-k routing with re-routing to the next-best expert.

    logits (B, T, E); demand (B, T) int = experts each token wants (default ``top_k``; 1 where the
    secondary choices were dropped); capacity = assignments per expert per sequence.
    Returns ``assigned`` (B, T, E) bool and ``gates`` (B, T, E): softmax over each token's assigned logits
    (sums to 1 over E, all zero for a token that got no expert).

    Deterministic rounds: in round r every token that still needs an expert proposes to its r-th
    preference (experts sorted by logit, ties to the lower index); an expert accepts proposals in token
    order while it has room. So all first choices are served before any second choice, and a choice
    refused for lack of room moves on to the token's next-best expert in the next round.
    """
    if logits.dim() != 3:
        raise ValueError(f"moe.py: route() expects logits (batch, tokens, experts), got {tuple(logits.shape)}")
    batch, tokens, experts = logits.shape
    if not 1 <= top_k <= experts:
        raise ValueError(f"moe.py: top_k={top_k} must be in [1, num_experts={experts}]")
    if demand is None:
        demand = torch.full((batch, tokens), top_k, dtype=torch.long, device=logits.device)
    preference = torch.sort(logits.detach(), dim=-1, descending=True, stable=True).indices  # (B, T, E)
    assigned = torch.zeros(batch, tokens, experts, dtype=torch.bool, device=logits.device)
    load = torch.zeros(batch, 1, experts, dtype=torch.long, device=logits.device)
    for rank in range(experts):
        wants = assigned.sum(dim=-1) < demand  # (B, T)
        if not bool(wants.any()):
            break
        proposal = F.one_hot(preference[..., rank], experts).bool() & wants.unsqueeze(-1)
        position = proposal.long().cumsum(dim=1) + load  # 1-based slot each proposal would take
        accepted = proposal & (position <= capacity)
        assigned |= accepted
        load = load + accepted.long().sum(dim=1, keepdim=True)
    masked = logits.masked_fill(~assigned, float("-inf"))
    gates = torch.softmax(masked, dim=-1)
    gates = torch.where(assigned, gates, torch.zeros_like(gates))  # NaN-free for tokens with no expert
    return assigned, gates


def load_balancing_loss(logits: Tensor) -> Tensor:
    """E * sum_e f_e P_e (=1 when perfectly balanced): f_e = share of first choices, P_e = mean softmax prob.
    logits (B, T, E) -> scalar."""
    experts = logits.shape[-1]
    probs = torch.softmax(logits, dim=-1).reshape(-1, experts)
    first = F.one_hot(logits.argmax(dim=-1).reshape(-1), experts).to(probs.dtype)
    return experts * (first.mean(dim=0) * probs.mean(dim=0)).sum()


class MoE(nn.Module):
    """Top-k Mixture of Experts keeping the width: x (B, T, dim) or (T, dim) -> same shape.

    Experts are two-layer MLPs dim -> hidden_dim -> dim (batched weights ``w1 (E, dim, hidden)``,
    ``w2 (E, hidden, dim)``, biases optional, lucidrains' default is none); gate ``w_gate (dim, E)``.
    Capacity is per sequence (row of the batch), so a sample's output never depends on its batch mates.
    """

    def __init__(self, dim: int, num_experts: int = 3, hidden_dim: int = 768, top_k: int = 2,
                 capacity_factor: Optional[float] = 1.25, capacity_factor_eval: Optional[float] = 2.0,
                 min_capacity: int = 4, secondary_dropout: Optional[float] = None,
                 secondary_threshold: float = 0.2, loss_coef: float = 1e-2, activation: type = nn.ReLU,
                 bias: bool = False):
        super().__init__()
        if not 1 <= top_k <= num_experts:
            raise ValueError(f"moe.py: top_k={top_k} must be in [1, num_experts={num_experts}]")
        if secondary_dropout is not None and not 0.0 <= secondary_dropout <= 1.0:
            raise ValueError(f"moe.py: secondary_dropout must be in [0, 1] or None, got {secondary_dropout}")
        self.dim, self.num_experts, self.hidden_dim, self.top_k = dim, num_experts, hidden_dim, top_k
        self.capacity_factor, self.capacity_factor_eval, self.min_capacity = (
            capacity_factor, capacity_factor_eval, min_capacity)
        self.secondary_dropout, self.secondary_threshold, self.loss_coef = (
            secondary_dropout, secondary_threshold, loss_coef)
        self.w_gate = nn.Parameter(torch.empty(dim, num_experts))
        self.w1 = nn.Parameter(torch.empty(num_experts, dim, hidden_dim))
        self.w2 = nn.Parameter(torch.empty(num_experts, hidden_dim, dim))
        self.b1 = nn.Parameter(torch.zeros(num_experts, hidden_dim)) if bias else None
        self.b2 = nn.Parameter(torch.zeros(num_experts, dim)) if bias else None
        self.act = activation()
        self.aux_loss: Tensor = torch.zeros(())
        self.last_assigned: Optional[Tensor] = None  # (B, T, E) bool of the latest forward, for diagnostics
        self.reset_parameters()

    def reset_parameters(self) -> None:
        # uniform(+-1/sqrt(fan_in)) per layer, like nn.Linear's bias init and lucidrains' experts
        for w in (self.w_gate, self.w1, self.w2):
            bound = 1.0 / math.sqrt(w.shape[-2])
            nn.init.uniform_(w, -bound, bound)

    def _demand(self, gates_topk: Tensor) -> Tensor:
        """Experts each token asks for after training-time dropout of its secondary choices.
        gates_topk (B, T, k): normalised weights of the k best logits, descending."""
        batch, tokens, k = gates_topk.shape
        demand = torch.full((batch, tokens), k, dtype=torch.long, device=gates_topk.device)
        if not self.training or k == 1:
            return demand
        secondary = gates_topk[..., 1:].detach()
        if self.secondary_dropout is not None:
            keep_prob = torch.full_like(secondary, 1.0 - self.secondary_dropout)
        elif self.secondary_threshold > 0:
            keep_prob = (secondary / self.secondary_threshold).clamp(max=1.0)
        else:
            return demand
        keep = torch.rand_like(secondary) < keep_prob
        # choices are ranked, so dropping choice j also means no later choice is asked for
        return 1 + keep.long().cumprod(dim=-1).sum(dim=-1)

    def forward(self, x: Tensor) -> Tensor:
        squeeze = x.dim() == 2
        if squeeze:
            x = x.unsqueeze(0)
        if x.dim() != 3 or x.shape[-1] != self.dim:
            raise ValueError(f"moe.py: expected input (batch, tokens, {self.dim}) or (tokens, {self.dim}), "
                             f"got {tuple(x.shape)}")
        batch, tokens, _ = x.shape
        logits = x @ self.w_gate.to(x.dtype)  # (B, T, E)
        factor = self.capacity_factor if self.training else self.capacity_factor_eval
        capacity = expert_capacity(tokens, self.num_experts, self.top_k, factor, self.min_capacity)
        gates_topk = torch.softmax(logits.topk(self.top_k, dim=-1).values, dim=-1)
        assigned, gates = route(logits, self.top_k, capacity, self._demand(gates_topk))
        self.last_assigned = assigned
        self.aux_loss = self.loss_coef * load_balancing_loss(logits)

        flat_x, flat_gates, flat_assigned = x.reshape(-1, self.dim), gates.reshape(-1, self.num_experts), \
            assigned.reshape(-1, self.num_experts)
        out = torch.zeros_like(flat_x)
        for e in range(self.num_experts):
            idx = flat_assigned[:, e].nonzero(as_tuple=True)[0]
            if idx.numel() == 0:
                continue
            h = flat_x.index_select(0, idx) @ self.w1[e].to(x.dtype)
            if self.b1 is not None:
                h = h + self.b1[e]
            h = self.act(h) @ self.w2[e].to(x.dtype)
            if self.b2 is not None:
                h = h + self.b2[e]
            # .to(): under autocast the expert matmuls run in bf16/fp16 while the accumulator keeps x's dtype
            out = out.index_add(0, idx, (h * flat_gates[idx, e].unsqueeze(-1)).to(out.dtype))
        out = out.reshape(batch, tokens, self.dim)
        return out.squeeze(0) if squeeze else out


def moe_aux_loss(model: nn.Module) -> Tensor:
    """Sum of ``aux_loss`` of every :class:`MoE` in ``model`` from its latest forward (add to the task loss)."""
    losses = [m.aux_loss for m in model.modules() if isinstance(m, MoE)]
    if not losses:
        return torch.zeros(())
    return torch.stack([l.to(losses[0].device) for l in losses]).sum()
