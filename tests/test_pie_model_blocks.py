"""Shape and behaviour tests for every block of the PIE network (tiny sizes)."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from pie_agent import PIEConfig
from pie_agent.model.ami import ActionMotionInteraction
from pie_agent.model.anchors import AnchorBank, command_to_action, fallback_anchor_sets, load_anchor_sets
from pie_agent.model.backbone import TransfuserBackbone
from pie_agent.model.diffusion_head import (DDIMSchedule, TruncatedDiffusionHead, denormalize_xy, normalize_xy,
                                            sine_embed_points, timestep_embedding)
from pie_agent.model.fusion_gpt import GPT
from pie_agent.model.heads import ActionHead, AgentHead, BEVSemanticHead, VelocityHead
from pie_agent.model.mlp_head import TrajectoryMLPHead
from pie_agent.model.red import PlanningDecoder, REDLayer, VelocityStage
from pie_agent.model.resnet import ResNet, load_pretrained

torch.manual_seed(0)


# ---------------------------------------------------------------- backbone
@pytest.mark.parametrize("arch, in_ch", [("resnet18", 3), ("resnet34", 1)])
def test_resnet_stage_shapes_and_torchvision_keys(arch, in_ch):
    net = ResNet(arch, in_ch, width=8)
    outs = net(torch.rand(2, in_ch, 64, 128))
    assert [tuple(o.shape) for o in outs] == [(2, 8, 16, 32), (2, 16, 8, 16), (2, 32, 4, 8), (2, 64, 2, 4)]
    keys = set(net.state_dict())
    assert {"conv1.weight", "bn1.running_mean", "layer1.0.conv1.weight", "layer2.0.downsample.0.weight",
            "layer2.0.downsample.1.weight", "layer4.1.bn2.bias"} <= keys
    assert not any(k.startswith("fc.") for k in keys)


def test_resnet_pretrained_loading(tmp_path):
    source = ResNet("resnet18", 3, width=8)
    state = dict(source.state_dict())
    state["fc.weight"] = torch.zeros(10, 64)  # torchvision checkpoints carry a classifier: must be ignored
    path = tmp_path / "r18.pth"
    torch.save(state, path)
    rgb = ResNet("resnet18", 3, width=8, pretrained_path=str(path))
    assert torch.equal(rgb.layer3[1].conv2.weight, source.layer3[1].conv2.weight)
    grey = ResNet("resnet18", 1, width=8, pretrained_path=str(path))
    assert torch.allclose(grey.conv1.weight, source.conv1.weight.sum(1, keepdim=True))
    wider = ResNet("resnet18", 5, width=8, pretrained_path=str(path))  # LiDAR + ground projection style stem
    assert torch.equal(wider.conv1.weight[:, :3], source.conv1.weight) and not wider.conv1.weight[:, 3:].any()
    with pytest.raises(ValueError, match="shape mismatch"):
        ResNet("resnet18", 3, width=16, pretrained_path=str(path))
    with pytest.raises(FileNotFoundError):
        load_pretrained(rgb, str(tmp_path / "missing.pth"))


def test_gpt_fusion_shapes():
    gpt = GPT(16, (2, 8), (2, 2), n_head=2)
    img, lid = gpt(torch.rand(3, 16, 2, 8), torch.rand(3, 16, 2, 2))
    assert img.shape == (3, 16, 2, 8) and lid.shape == (3, 16, 2, 2)
    with pytest.raises(ValueError, match="grids"):
        gpt(torch.rand(3, 16, 4, 8), torch.rand(3, 16, 2, 2))


@pytest.mark.parametrize("use_bdm", [True, False])
def test_backbone_shapes(use_bdm):
    cfg = PIEConfig.tiny(use_bdm=use_bdm)
    bb = TransfuserBackbone(cfg)
    bev, fused = bb(torch.rand(2, 3, 64, 256), torch.rand(2, 1, 64, 64))
    assert bev.shape == (2, cfg.bev_features_channels, 16, 16)
    assert fused.shape == (2, 8 * cfg.backbone_width, 2, 2)


# ---------------------------------------------------------------- decoder
def test_red_layer_and_velocity_stage_shapes():
    red = REDLayer(32, 2, num_experts=3, moe_hidden_dim=48, top_k=2, mamba_d_state=16, mamba_headdim=16)
    q, mem = torch.rand(2, 8, 32), torch.rand(2, 5, 32)
    assert red(q, mem).shape == (2, 8, 32)
    stage = VelocityStage(32, 2, 64)
    q2, tokens = stage(q, mem)
    assert q2.shape == (2, 8, 32) and tokens.shape == (2, 5, 32)


def test_red_scan_lets_planning_query_read_agents():
    # The first query (trajectory) must depend on the later agent queries, the last agent query not on the first.
    torch.manual_seed(0)
    red = REDLayer(32, 2, num_experts=3, moe_hidden_dim=48, top_k=2, mamba_d_state=16, mamba_headdim=16).eval()
    red.cross_attention.out_proj.weight.data.zero_()  # isolate the Mamba/MoE path
    red.cross_attention.out_proj.bias.data.zero_()
    # A plain .sum() of a LayerNorm output (unit gain, zero bias) is constant, so its gradient is zero whatever
    # the dependence: read the output through a fixed random projection instead.
    probe = torch.randn(32)
    q = torch.rand(1, 6, 32, requires_grad=True)
    (red(q, torch.rand(1, 3, 32))[0, 0] * probe).sum().backward()
    assert q.grad[0, 5].abs().sum() > 1e-6
    q.grad = None
    (red(q, torch.rand(1, 3, 32))[0, 5] * probe).sum().backward()
    assert q.grad[0, 0].abs().sum() == 0


@pytest.mark.parametrize("use_red, second", [(True, True), (False, False), (True, False)])
def test_planning_decoder_outputs(use_red, second):
    cfg = PIEConfig.tiny(use_red=use_red, use_velocity_head=second, use_ami=second)
    dec = PlanningDecoder(cfg)
    out = dec(torch.rand(2, 9, 32), torch.rand(2, 5, 32))
    assert out["output"].shape == out["box_features"].shape == (2, 9, 32)
    assert (dec.stages is not None) == second
    if not second:
        assert torch.equal(out["output"], out["box_features"])


@pytest.mark.parametrize("shared", [True, False])
def test_ami_shapes_and_sharing(shared):
    ami = ActionMotionInteraction(32, 2, shared=shared)
    out = ami(torch.rand(2, 20, 32), torch.rand(2, 32), torch.rand(2, 6, 32))
    assert out.shape == (2, 20, 32)
    assert (ami.motion_attention is None) == shared


def test_heads_shapes():
    agents = AgentHead(32, 64)(torch.rand(2, 6, 32))
    assert agents["agent_states"].shape == (2, 6, 5) and agents["agent_labels"].shape == (2, 6)
    assert agents["agent_states"][..., :2].abs().max() <= 32 and agents["agent_states"][..., 2].abs().max() <= np.pi
    assert VelocityHead(32, 64)(torch.rand(2, 6, 32)).shape == (2, 6, 2)
    assert ActionHead(32, 64)(torch.rand(2, 32)).shape == (2, 3)
    assert BEVSemanticHead(8, 7, (16, 32))(torch.rand(2, 8, 16, 16)).shape == (2, 7, 16, 32)
    traj = TrajectoryMLPHead(32, 64, 8)(torch.rand(2, 32))
    assert traj.shape == (2, 8, 3) and traj[..., 2].abs().max() <= np.pi


# ---------------------------------------------------------------- diffusion
def test_normalisation_is_diffusiondrive_range_and_invertible():
    corners = torch.tensor([[-1.2, -20.0], [55.7, 26.0]])
    assert torch.allclose(normalize_xy(corners), torch.tensor([[-1.0, -1.0], [1.0, 1.0]]), atol=1e-6)
    xy = torch.randn(4, 8, 2) * 10
    assert torch.allclose(denormalize_xy(normalize_xy(xy)), xy, atol=1e-4)


def test_ddim_schedule_properties():
    sched = DDIMSchedule(1000)
    a = sched.alphas_cumprod
    assert torch.all(a[1:] < a[:-1]) and 0 < a[-1] < a[0] < 1
    assert abs(a[0].item() - (1 - 1e-4)) < 1e-7  # beta_0 = 1e-4
    x0, eps = torch.randn(3, 20, 8, 2), torch.randn(3, 20, 8, 2)
    t = torch.tensor([10, 10, 10])
    xt = sched.add_noise(x0, eps, t)
    # eta = 0 DDIM with the exact clean sample moves along the same noise direction: x_{t-1} = q(x0, eps, t-1)
    x0c = x0.clamp(-1, 1)
    stepped = sched.step(x0c, 10, sched.add_noise(x0c, eps, t), 9)
    assert torch.allclose(stepped, sched.add_noise(x0c, eps, t - 1), atol=1e-5)
    assert torch.allclose(sched.step(x0c, 0, sched.add_noise(x0c, eps, t * 0), -1), x0c, atol=1e-5)
    assert xt.shape == x0.shape


def test_embeddings_shapes():
    assert sine_embed_points(torch.rand(2, 20, 8, 2)).shape == (2, 20, 8, 64)
    assert timestep_embedding(torch.tensor([0, 10]), 32).shape == (2, 32)


@pytest.mark.parametrize("training", [True, False])
def test_diffusion_head_outputs(training):
    head = TruncatedDiffusionHead(32, 64, 2, num_poses=8, num_layers=2).train(training)
    anchors = torch.as_tensor(fallback_anchor_sets()[1]).expand(2, -1, -1, -1)
    out = head(anchors, torch.rand(2, 32, 16, 16), torch.rand(2, 6, 32), torch.rand(2, 1, 32))
    assert out["trajectory"].shape == (2, 8, 3)
    assert out["trajectory_candidates"].shape == (2, 20, 8, 3) and out["trajectory_scores"].shape == (2, 20)
    best = out["trajectory_scores"].argmax(-1)
    assert torch.equal(out["trajectory"], out["trajectory_candidates"][torch.arange(2), best])
    assert ("diffusion_poses_1" in out) == training and ("diffusion_poses_2" not in out)


# ---------------------------------------------------------------- anchors
def test_fallback_anchor_sets_turn_the_right_way():
    sets = fallback_anchor_sets(20, 8)
    assert sets.shape == (3, 20, 8, 2)
    assert np.all(sets[0, :, -1, 1] > 0) and np.all(sets[2, :, -1, 1] < 0)  # y is left-positive
    assert np.all(np.abs(sets[1, :, -1, 1]) < np.abs(sets[0, :, -1, 1]))
    assert np.all(np.diff(sets[..., 0], axis=-1) > 0)  # always moving forward
    single = load_anchor_sets(None, selection=False)
    assert single.shape == (1, 20, 8, 2) and (single[0, :, -1, 1] > 0).any() and (single[0, :, -1, 1] < 0).any()


def test_anchor_file_formats(tmp_path):
    sets = fallback_anchor_sets(20, 8)
    npz = tmp_path / "anchors.npz"
    np.savez(npz, left=sets[0], straight=sets[1], right=np.concatenate([sets[2], np.zeros((20, 8, 1))], -1))
    loaded = load_anchor_sets(str(npz), selection=True)
    assert loaded.shape == (3, 20, 8, 2) and np.allclose(loaded, sets)
    with pytest.raises(ValueError, match="'all'"):
        load_anchor_sets(str(npz), selection=False)
    npy = tmp_path / "single.npy"
    np.save(npy, sets[1])
    assert load_anchor_sets(str(npy), selection=False).shape == (1, 20, 8, 2)
    assert load_anchor_sets(str(npy), selection=True).shape == (3, 20, 8, 2)
    bad = tmp_path / "bad.npz"
    np.savez(bad, left=sets[0][:10], straight=sets[1], right=sets[2])
    with pytest.raises(ValueError, match="'left' has shape"):
        load_anchor_sets(str(bad), selection=True)
    with pytest.raises(FileNotFoundError):
        load_anchor_sets(str(tmp_path / "nope.npz"), selection=True)


def test_anchor_selection_and_commands():
    bank = AnchorBank(fallback_anchor_sets())
    picked = bank.select(torch.tensor([2, 0]))
    assert torch.equal(picked[0], bank.anchors[2]) and torch.equal(picked[1], bank.anchors[0])
    status = torch.zeros(4, 8)
    status[torch.arange(4), torch.tensor([0, 1, 2, 3])] = 1
    assert command_to_action(status).tolist() == [0, 1, 2, -1]


# ---------------------------------------------------------------- config
def test_config_yaml_roundtrip_and_errors(tmp_path):
    cfg = dataclasses.replace(PIEConfig.small(), num_experts=4, moe_hidden_dim=512)
    path = tmp_path / "pie.yaml"
    cfg.to_yaml(str(path))
    assert PIEConfig.from_yaml(str(path)) == cfg
    path.write_text("preset: small\nuse_bdm: false\n")
    loaded = PIEConfig.from_yaml(str(path))
    assert loaded.camera_width == 512 and loaded.use_bdm is False
    path.write_text("use_bdmm: false\n")
    with pytest.raises(ValueError, match="use_bdmm"):
        PIEConfig.from_yaml(str(path))
    with pytest.raises(ValueError, match="bdm_order"):
        PIEConfig.from_dict({"bdm_order": "-+"})
    with pytest.raises(ValueError, match="top_k"):
        dataclasses.replace(PIEConfig.paper(), top_k=4)
