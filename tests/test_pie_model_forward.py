"""Full-model forward/backward, the NAVSIM prediction contract, anchor selection and every ablation switch."""
from __future__ import annotations

import dataclasses

import pytest
import torch

from _pie_model_helpers import synthetic_batch
from pie_agent import PIEConfig, PIEModel
from pie_agent.loss import pie_loss


def train_step(config: PIEConfig, batch: int):
    torch.manual_seed(0)
    model = PIEModel(config).train()
    features, targets = synthetic_batch(config, batch)
    prediction = model(features)  # stock NAVSIM Lightning calls forward(features) only
    parts = pie_loss(targets, prediction, config, features)
    parts["loss"].backward()
    return model, prediction, parts


def assert_trained(model, parts):
    assert torch.isfinite(parts["loss"])
    grads = [p.grad for p in model.parameters() if p.requires_grad]
    assert all(g is not None and torch.isfinite(g).all() for g in grads), "a trainable parameter got no gradient"


def test_paper_preset_forward_backward_batch1():
    config = PIEConfig.paper()
    model, prediction, parts = train_step(config, 1)
    assert prediction["trajectory"].shape == (1, 8, 3)
    assert prediction["bev_semantic_map"].shape == (1, 7, 128, 256)
    assert prediction["agent_states"].shape == (1, 30, 5) and prediction["agent_velocities"].shape == (1, 30, 2)
    assert_trained(model, parts)


def test_small_preset_forward_backward_and_inference_dict():
    config = PIEConfig.small()
    model, prediction, parts = train_step(config, 4)
    assert_trained(model, parts)
    assert {"trajectory_loss_0", "trajectory_loss_1", "agent_class_loss", "agent_box_loss", "bev_semantic_loss",
            "velocity_loss", "action_loss", "moe_aux_loss"} <= set(parts)
    model.eval()
    features, _ = synthetic_batch(config, 4, seed=1)
    with torch.no_grad():
        out = model(features)
    assert out["trajectory"].shape == (4, 8, 3)
    assert out["trajectory_candidates"].shape == (4, 20, 8, 3) and out["trajectory_scores"].shape == (4, 20)
    assert out["action_logits"].shape == (4, 3) and out["anchors"].shape == (4, 20, 8, 2)
    assert not any(k.startswith("diffusion_poses_") for k in out)
    # with the eval-mode (no per-layer outputs) dict the loss falls back to an L1 on the chosen trajectory
    _, targets = synthetic_batch(config, 4, seed=1)
    assert torch.isfinite(pie_loss(targets, out, config, features)["loss"])


def test_inference_anchor_set_follows_the_action_head():
    config = PIEConfig.tiny()
    model = PIEModel(config).eval()
    features, _ = synthetic_batch(config, 2)
    final = model.action_head.mlp[-1]
    with torch.no_grad():
        final.weight.zero_()
        final.bias.copy_(torch.tensor([0.0, 0.0, 5.0]))  # A-Head says "right" whatever the command
        out = model(features)
    assert out["anchor_set"].tolist() == [2, 2]
    assert torch.equal(out["anchors"], model.anchor_bank.anchors[2].expand(2, -1, -1, -1))


def test_training_anchor_set_follows_the_command():
    config = PIEConfig.tiny()
    model = PIEModel(config).train()
    features, _ = synthetic_batch(config, 4)  # commands left, straight, right, unknown
    final = model.action_head.mlp[-1]
    with torch.no_grad():
        final.weight.zero_()
        final.bias.copy_(torch.tensor([0.0, 5.0, 0.0]))
        out = model(features)
    assert out["anchor_set"].tolist() == [0, 1, 2, 1]  # unknown command -> the A-Head's choice


def test_forward_rejects_bad_features():
    config = PIEConfig.tiny()
    model = PIEModel(config)
    features, _ = synthetic_batch(config, 1)
    with pytest.raises(KeyError, match="status_feature"):
        model({k: v for k, v in features.items() if k != "status_feature"})
    with pytest.raises(ValueError, match="lidar_feature"):
        model(dict(features, lidar_feature=torch.rand(1, 1, 32, 32)))
    with pytest.raises(ValueError, match="status_feature"):
        model(dict(features, status_feature=torch.rand(1, 6)))


ABLATIONS = {
    "gpt_fusion": dict(use_bdm=False),
    "bdm_1_layer": dict(bdm_layers=1),
    "bdm_++": dict(bdm_order="++"),
    "plain_decoder": dict(use_red=False),
    "moe_2_experts_top1": dict(num_experts=2, moe_hidden_dim=32, top_k=1),
    "moe_4_experts": dict(num_experts=4, moe_hidden_dim=64),
    "no_velocity_head": dict(use_velocity_head=False),
    "no_ami": dict(use_ami=False),
    "ami_unshared": dict(ami_shared=False),
    "no_anchor_selection": dict(use_anchor_selection=False),
    "mlp_head": dict(diffusion_head=False),
    "mlp_head_with_ami": dict(diffusion_head=False, use_anchor_selection=False),
    "velocity_only": dict(use_ami=False, use_anchor_selection=False),
    "transfuser": dict(use_bdm=False, use_red=False, use_velocity_head=False, use_ami=False,
                       use_anchor_selection=False, diffusion_head=False),
    "diffusiondrive": dict(use_bdm=False, use_red=False, use_velocity_head=False, use_ami=False,
                           use_anchor_selection=False),
}


@pytest.mark.parametrize("name", sorted(ABLATIONS))
def test_every_ablation_builds_trains_and_infers(name):
    config = PIEConfig.tiny(**ABLATIONS[name])
    model, prediction, parts = train_step(config, 2)
    assert_trained(model, parts)
    assert ("agent_velocities" in prediction) == config.use_velocity_head
    assert ("action_logits" in prediction) == config.use_action_head
    assert ("trajectory_candidates" in prediction) == config.diffusion_head
    model.eval()
    features, _ = synthetic_batch(config, 2, seed=3)
    with torch.no_grad():
        assert model(features)["trajectory"].shape == (2, 8, 3)


def test_dataclass_replace_and_mapping_build_variants():
    config = dataclasses.replace(PIEConfig.tiny(), num_experts=2, moe_hidden_dim=32)
    model = PIEModel(config)
    assert model.decoder.layers[0].moe.num_experts == 2
    from_mapping = PIEModel({"preset": "tiny", "use_ami": False})
    assert from_mapping.ami is None and from_mapping.config.d_model == PIEConfig.tiny().d_model
    with pytest.raises(TypeError, match="PIEConfig"):
        PIEModel(42)


def test_bf16_autocast_keeps_regression_outputs_and_loss_in_float32():
    """Trainer precision=bf16-mixed: trunk in bf16, the regression heads and every loss part in float32."""
    config = PIEConfig.tiny()
    torch.manual_seed(0)
    model = PIEModel(config).train()
    features, targets = synthetic_batch(config, 4)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        prediction = model(features)
        parts = pie_loss(targets, prediction, config, features)
    for key in ("agent_states", "agent_velocities", "action_logits", "trajectory", "diffusion_poses_0"):
        assert prediction[key].dtype == torch.float32, key
    assert all(v.dtype == torch.float32 for v in parts.values())
    parts["loss"].backward()
    assert_trained(model, parts)


def test_channels_last_changes_layout_only():
    """Same weights with and without channels_last -> same outputs; state dicts load across the two."""
    torch.manual_seed(0)
    nhwc = PIEModel(PIEConfig.tiny(channels_last=True)).eval()
    nchw = PIEModel(PIEConfig.tiny(channels_last=False)).eval()
    nchw.load_state_dict(nhwc.state_dict())
    conv = next(m for m in nhwc.backbone.modules() if isinstance(m, torch.nn.Conv2d))
    assert conv.weight.is_contiguous(memory_format=torch.channels_last)
    features, _ = synthetic_batch(PIEConfig.tiny(), 2, seed=3)
    with torch.no_grad():
        torch.manual_seed(1)
        a = nhwc(features)
        torch.manual_seed(1)
        b = nchw(features)
    torch.testing.assert_close(a["trajectory"], b["trajectory"], rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(a["bev_semantic_map"], b["bev_semantic_map"], rtol=1e-4, atol=1e-4)
