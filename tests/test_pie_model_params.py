"""Parameter counts of the instantiated PIE network against the paper's Table III / VI and the baselines."""
from __future__ import annotations

import dataclasses

import pytest
import torch

from pie_agent import PIEConfig, PIEModel
from pie_agent.model.fusion_gpt import GPT
from pie_agent.model.resnet import ResNet


def count(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def meta_model(config: PIEConfig) -> PIEModel:
    with torch.device("meta"):  # no memory, no init cost: only shapes are needed to count
        return PIEModel(config)


@pytest.mark.parametrize("name, config, expected, tol", [
    ("PIE (paper Table III)", PIEConfig.paper(), 68.5e6, 0.3e6),
    ("MoE 2 experts / 512 (Table VI)", dataclasses.replace(PIEConfig.paper(), num_experts=2, moe_hidden_dim=512),
     66.5e6, 0.3e6),
    ("MoE 4 experts / 1024 (Table VI)", dataclasses.replace(PIEConfig.paper(), num_experts=4, moe_hidden_dim=1024),
     71.2e6, 0.3e6),
    ("Transfuser (official navsim count 55,970,149)", PIEConfig.transfuser(), 55.97e6, 0.05e6),
    ("DiffusionDrive (official code: 60,715,727)", PIEConfig.diffusiondrive(), 60.72e6, 0.1e6),
])
def test_parameter_count_matches_table(name, config, expected, tol):
    total = count(meta_model(config))
    assert abs(total - expected) <= tol, f"{name}: {total:,} parameters, expected {expected:,.0f} +- {tol:,.0f}"


def test_resnet34_counts_match_torchvision():
    # torchvision resnet34 has 21,797,672 parameters, of which fc holds 512*1000 + 1000.
    assert count(ResNet("resnet34", 3)) == 21_797_672 - 513_000
    # A 1-channel stem removes 2 of the 3 input planes of the 64x7x7 conv1.
    assert count(ResNet("resnet34", 1)) == 21_797_672 - 513_000 - 2 * 64 * 49
    # torchvision resnet18: 11,689,512 with fc.
    assert count(ResNet("resnet18", 3)) == 11_689_512 - 513_000


@pytest.mark.parametrize("width", [64, 128, 256, 512])
def test_gpt_count_follows_transfuser_formula(width):
    # 320 tokens of positional embedding + 2 blocks of (12 C^2 + 13 C) + final LayerNorm = 24 C^2 + 348 C.
    gpt = GPT(width, (8, 32), (8, 8))
    assert count(gpt) == 24 * width ** 2 + 348 * width


def test_pie_blocks_account_for_the_difference_to_diffusiondrive():
    pie, dd = meta_model(PIEConfig.paper()), meta_model(PIEConfig.diffusiondrive())
    # identical ResNets, channel convs and FPN in both
    assert count(pie.backbone.image_encoder) == count(dd.backbone.image_encoder)
    assert count(pie.backbone.lidar_encoder) == count(dd.backbone.lidar_encoder)
    # PIE has exactly the extra modules the paper adds
    assert pie.velocity_head is not None and pie.action_head is not None and pie.ami is not None
    assert dd.velocity_head is None and dd.action_head is None and dd.ami is None
    assert pie.anchor_bank.anchors.shape == (3, 20, 8, 2) and dd.anchor_bank.anchors.shape == (1, 20, 8, 2)
    assert not pie.anchor_bank.anchors.requires_grad


def test_unshared_ami_adds_exactly_one_cross_attention():
    shared = meta_model(PIEConfig.tiny())
    unshared = meta_model(PIEConfig.tiny(ami_shared=False))
    d = PIEConfig.tiny().d_model
    # MultiheadAttention: in-proj 3 d^2 + 3 d, out-proj d^2 + d; LayerNorm 2 d.
    assert count(unshared) - count(shared) == 4 * d * d + 4 * d + 2 * d
