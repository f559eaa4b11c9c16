"""Tests of the Top-K Mixture of Experts (pie_agent/model/moe.py)."""
from __future__ import annotations

import pytest
import torch

from pie_agent.model.moe import MoE, expert_capacity, load_balancing_loss, moe_aux_loss, route


def _logits_from_preferences(prefs):
    """Logits (1, T, E) whose descending order per token is the given preference list."""
    T, E = len(prefs), len(prefs[0])
    logits = torch.zeros(1, T, E)
    for t, order in enumerate(prefs):
        for rank, e in enumerate(order):
            logits[0, t, e] = float(E - rank) + 0.1 * t  # distinct values, order as listed
    return logits


def _sets(assigned):
    return [set(row.nonzero().flatten().tolist()) for row in assigned[0]]


def test_route_is_plain_top_k_without_capacity_pressure():
    gen = torch.Generator().manual_seed(0)
    logits = torch.randn(3, 10, 5, generator=gen)
    for k in (1, 2, 3):
        assigned, gates = route(logits, k, capacity=10)
        top = logits.topk(k, dim=-1).indices
        expected = torch.zeros_like(assigned).scatter(-1, top, True)
        assert torch.equal(assigned, expected)
        # G(x) = Softmax(TopK(x W_g, k)): softmax over the kept logits only, zero elsewhere, sums to 1
        kept = torch.softmax(logits.topk(k, dim=-1).values, dim=-1)
        assert torch.allclose(gates.gather(-1, top), kept)
        assert torch.allclose(gates.sum(-1), torch.ones(3, 10))
        assert torch.all(gates[~assigned] == 0)


def test_capacity_overflow_is_rerouted_to_next_best_expert():
    # k = 1, capacity 2: everybody wants expert 0, tokens 0 and 1 come first.
    prefs = [[0, 1, 2], [0, 2, 1], [0, 1, 2], [0, 2, 1], [0, 1, 2]]
    assigned, gates = route(_logits_from_preferences(prefs), top_k=1, capacity=2)
    # round 1: the refused t2, t3, t4 move to their 2nd choices 1, 2, 1 (expert 1 takes both)
    assert _sets(assigned) == [{0}, {0}, {1}, {2}, {1}]
    assert torch.allclose(gates.sum(-1), torch.ones(1, 5))
    # capacity 1: t1 -> 2, t2 -> 1, t3's 2nd choice (2) is full -> 3rd choice 1 is full too -> no expert
    assigned, gates = route(_logits_from_preferences(prefs[:4]), top_k=1, capacity=1)
    assert _sets(assigned) == [{0}, {2}, {1}, set()]
    assert torch.all(gates[0, 3] == 0)


def test_top2_routing_with_capacity_known_assignment():
    prefs = [[0, 1, 2], [0, 1, 2], [0, 2, 1], [0, 1, 2]]
    # round 0: t0..t2 take expert 0 (full at 3), t3 refused; round 1: t0, t1, t3 -> 1, t2 -> 2;
    # round 2: only t3 still needs one -> its 3rd choice 2.
    assigned, gates = route(_logits_from_preferences(prefs), top_k=2, capacity=3)
    assert _sets(assigned) == [{0, 1}, {0, 1}, {0, 2}, {1, 2}]
    assert torch.equal(assigned.sum(1)[0], torch.tensor([3, 3, 2]))
    assert torch.allclose(gates.sum(-1), torch.ones(1, 4))


def test_first_choices_are_served_before_second_choices():
    # capacity 1: token 0's 2nd choice (1) must not take the slot of token 1's 1st choice.
    assigned, _ = route(_logits_from_preferences([[0, 1, 2], [1, 0, 2]]), top_k=2, capacity=1)
    assert _sets(assigned) == [{0, 2}, {1}]


def test_demand_one_means_primary_only():
    logits = _logits_from_preferences([[2, 0, 1], [1, 2, 0]])
    assigned, gates = route(logits, top_k=2, capacity=2, demand=torch.tensor([[1, 2]]))
    assert _sets(assigned) == [{2}, {1, 2}]
    assert gates[0, 0, 2].item() == pytest.approx(1.0)


def test_expert_capacity_formula():
    assert expert_capacity(31, 3, 2, 1.25) == 26  # ceil(1.25 * 2 * 31 / 3)
    assert expert_capacity(4, 3, 1, 1.0) == 4  # min_capacity, but never more than the tokens
    assert expert_capacity(100, 4, 2, 1.0, min_capacity=4) == 50
    assert expert_capacity(7, 3, 2, None) == 7
    with pytest.raises(ValueError, match="capacity_factor"):
        expert_capacity(7, 3, 2, 0.0)


def _manual_moe(moe, x):
    """y = sum_i G(x)_i E_i(x) with G = softmax over the top-k logits, evaluated densely."""
    logits = x @ moe.w_gate
    top = logits.topk(moe.top_k, dim=-1)
    gates = torch.zeros_like(logits).scatter(-1, top.indices, torch.softmax(top.values, dim=-1))
    experts = torch.stack([torch.relu(x @ moe.w1[e]) @ moe.w2[e] for e in range(moe.num_experts)], dim=-1)
    return (experts * gates.unsqueeze(-2)).sum(-1)


def test_moe_output_equals_gated_sum_of_experts():
    torch.manual_seed(0)
    moe = MoE(16, num_experts=4, hidden_dim=24, top_k=2, capacity_factor_eval=None).double().eval()
    x = torch.randn(3, 7, 16, dtype=torch.float64)
    assert torch.allclose(moe(x), _manual_moe(moe, x), atol=1e-12)
    assert torch.allclose(moe(x[0]), _manual_moe(moe, x[0]), atol=1e-12)  # (T, dim) input
    assert torch.equal(moe.last_assigned.sum(-1), torch.full((1, 7), 2))


def test_secondary_dropout_only_in_training():
    torch.manual_seed(0)
    moe = MoE(8, num_experts=3, hidden_dim=8, top_k=2, secondary_dropout=1.0, capacity_factor=None,
              capacity_factor_eval=None)
    x = torch.randn(2, 50, 8)
    moe.train()
    moe(x)
    first = (x @ moe.w_gate).argmax(-1)
    assert torch.equal(moe.last_assigned.sum(-1), torch.ones(2, 50, dtype=torch.long))
    assert torch.all(moe.last_assigned.gather(-1, first.unsqueeze(-1)))
    moe.eval()
    moe(x)
    assert torch.equal(moe.last_assigned.sum(-1), torch.full((2, 50), 2))
    # fixed probability 0.5: roughly half of the tokens keep their second expert (binomial, n = 2000)
    moe.secondary_dropout = 0.5
    moe.train()
    moe(torch.randn(4, 500, 8))
    kept_share = (moe.last_assigned.sum(-1) == 2).float().mean().item()
    assert 0.4 < kept_share < 0.6


def test_threshold_policy_keeps_strong_secondaries():
    moe = MoE(4, num_experts=3, hidden_dim=4, top_k=2, secondary_threshold=0.2, capacity_factor=None)
    moe.train()
    # equal logits for experts 0 and 1 -> secondary weight 0.5 >= threshold -> always kept
    with torch.no_grad():
        moe.w_gate.copy_(torch.tensor([[1.0, 1.0, -5.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]))
    x = torch.zeros(1, 40, 4)
    x[..., 0] = 1.0
    moe(x)
    assert torch.equal(moe.last_assigned.sum(-1), torch.full((1, 40), 2))
    # secondary weight ~ e^-6: kept with probability ~0.012 -> essentially always dropped
    with torch.no_grad():
        moe.w_gate[0] = torch.tensor([1.0, -5.0, -9.0])
    moe(x)
    assert (moe.last_assigned.sum(-1) == 1).float().mean() > 0.9


def test_capacity_applies_in_module_and_weights_sum_to_one():
    torch.manual_seed(1)
    moe = MoE(8, num_experts=3, hidden_dim=8, top_k=2, capacity_factor=1.0, min_capacity=1,
              secondary_dropout=0.0)
    moe.train()
    with torch.no_grad():  # a gate that sends every token's first choice to expert 0
        moe.w_gate.zero_()
        moe.w_gate[0] = torch.tensor([5.0, 1.0, 0.0])
    x = torch.randn(2, 12, 8)
    x[..., 0] = x[..., 0].abs() + 1.0
    moe(x)
    cap = expert_capacity(12, 3, 2, 1.0, min_capacity=1)
    assert torch.all(moe.last_assigned.sum(1) <= cap)
    # all prefer 0 > 1 > 2: t0..t7 fill experts 0 and 1 (capacity 8); t8..t11 are refused twice and end
    # with expert 2 only (greedy rank-order routing, not an optimal matching)
    expected = torch.zeros(2, 12, 3, dtype=torch.bool)
    expected[:, :8, :2] = True
    expected[:, 8:, 2] = True
    assert torch.equal(moe.last_assigned, expected)
    logits = x @ moe.w_gate
    _, gates = route(logits, 2, cap)
    assert torch.allclose(gates.sum(-1), torch.ones(2, 12))


def test_load_balancing_loss_and_gradients():
    balanced = torch.eye(3).repeat(4, 1).unsqueeze(0) * 50.0  # each expert first for a third of the tokens
    assert load_balancing_loss(balanced).item() == pytest.approx(1.0, abs=1e-6)
    collapsed = torch.zeros(1, 12, 3)
    collapsed[..., 0] = 50.0
    assert load_balancing_loss(collapsed).item() == pytest.approx(3.0, abs=1e-6)

    torch.manual_seed(0)
    model = torch.nn.Sequential(MoE(8, 3, 16), MoE(8, 3, 16))
    y = model(torch.randn(2, 5, 8))
    aux = moe_aux_loss(model)
    assert aux.item() == pytest.approx((model[0].aux_loss + model[1].aux_loss).item())
    (y.sum() + aux).backward()
    for name, p in model.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name


def test_parameter_count_and_errors():
    assert sum(p.numel() for p in MoE(256, 3, 768).parameters()) == 2 * 3 * 256 * 768 + 256 * 3
    with pytest.raises(ValueError, match="top_k"):
        MoE(8, num_experts=2, top_k=3)
    with pytest.raises(ValueError, match="expected input"):
        MoE(8)(torch.randn(2, 3, 7))
