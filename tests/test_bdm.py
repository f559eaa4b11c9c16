"""Tests of the Bidirectional Mamba Fusion (pie_agent/model/fusion_bdm.py)."""
from __future__ import annotations

import pytest
import torch

from pie_agent.model.fusion_bdm import BidirectionalMambaFusion
from pie_agent.model.mamba2 import Mamba2

IMG_HW, LID_HW = (4, 6), (3, 3)


def _bdm(order="+-", num_layers=2, seed=0, **kw):
    torch.manual_seed(seed)
    cfg = dict(d_state=16, headdim=16, chunk_size=16, image_hw=IMG_HW, lidar_hw=LID_HW, backend="torch")
    cfg.update(kw)
    model = BidirectionalMambaFusion(32, num_layers=num_layers, order=order, **cfg).double()
    with torch.no_grad():  # non-zero positional embedding so that it takes part in every check
        model.pos_emb.normal_(0, 0.5)
    return model


def _inputs(batch=2, seed=1):
    gen = torch.Generator().manual_seed(seed)
    return (torch.randn(batch, 32, *IMG_HW, generator=gen, dtype=torch.float64),
            torch.randn(batch, 32, *LID_HW, generator=gen, dtype=torch.float64))


def _swap_branches(model):
    a = {k: v.clone() for k, v in model.lidar_centric.state_dict().items()}
    b = {k: v.clone() for k, v in model.image_centric.state_dict().items()}
    model.lidar_centric.load_state_dict(b)
    model.image_centric.load_state_dict(a)


@pytest.mark.parametrize("order", ["+-", "++"])
@pytest.mark.parametrize("num_layers", [1, 2])
def test_output_shapes_equal_input_shapes(order, num_layers):
    img, lid = _inputs()
    img_out, lid_out = _bdm(order, num_layers)(img, lid)
    assert img_out.shape == img.shape and lid_out.shape == lid.shape
    assert torch.isfinite(img_out).all() and torch.isfinite(lid_out).all()


def test_transfuser_stage_shapes_and_parameter_count():
    """First Transfuser fusion stage: C = 64, pooled image 8x32 and LiDAR 8x8, library-default Mamba-2."""
    model = BidirectionalMambaFusion(64)
    img, lid = torch.randn(1, 64, 8, 32), torch.randn(1, 64, 8, 8)
    img_out, lid_out = model(img, lid)
    assert img_out.shape == (1, 64, 8, 32) and lid_out.shape == (1, 64, 8, 8)
    mamba = sum(p.numel() for p in Mamba2(64).parameters())
    expected = 2 * 2 * (mamba + 2 * 64) + 320 * 64 + 2 * 64  # 2 branches x 2 (LN + Mamba2), pos-emb, final LN
    assert sum(p.numel() for p in model.parameters()) == expected


def test_matches_explicit_composition():
    """image_out/lidar_out = split(LN(Branch1([I; L] + pos) + reorder(Branch2([L; I] + pos_reordered))))."""
    model = _bdm("+-")
    img, lid = _inputs()
    ni = IMG_HW[0] * IMG_HW[1]
    tokens = torch.cat([img.flatten(2).transpose(1, 2), lid.flatten(2).transpose(1, 2)], 1) + model.pos_emb
    first = model.lidar_centric(tokens)
    second = model.image_centric(torch.cat([tokens[:, ni:], tokens[:, :ni]], 1))
    second = torch.cat([second[:, -ni:], second[:, :-ni]], 1)
    fused = model.norm_out(first + second)
    img_out, lid_out = model(img, lid)
    assert torch.allclose(img_out, fused[:, :ni].transpose(1, 2).reshape(img.shape), atol=1e-12)
    assert torch.allclose(lid_out, fused[:, ni:].transpose(1, 2).reshape(lid.shape), atol=1e-12)


def test_swapping_branches_changes_bidirectional_but_not_unidirectional_result():
    img, lid = _inputs()
    for order, should_change in (("+-", True), ("++", False)):
        model = _bdm(order)
        before = model(img, lid)
        _swap_branches(model)
        after = model(img, lid)
        changed = not all(torch.allclose(b, a, atol=1e-10) for b, a in zip(before, after))
        assert changed == should_change, order


def test_two_orders_are_different_computations():
    img, lid = _inputs()
    bi = _bdm("+-")
    uni = _bdm("++")
    uni.load_state_dict(bi.state_dict())  # identical weights, only the order differs
    out_bi, out_uni = bi(img, lid), uni(img, lid)
    assert not torch.allclose(out_bi[0], out_uni[0]) and not torch.allclose(out_bi[1], out_uni[1])


def test_information_flow_follows_the_scan_order():
    """Causal scan: with "++" the image tokens come first in both branches and cannot see the LiDAR;
    with "+-" the image-centric branch lets the image output depend on the LiDAR map."""
    img, lid = _inputs()
    lid2 = lid + torch.randn_like(lid)
    uni, bi = _bdm("++"), _bdm("+-")
    assert torch.allclose(uni(img, lid)[0], uni(img, lid2)[0], atol=1e-12)
    assert not torch.allclose(bi(img, lid)[0], bi(img, lid2)[0])
    img2 = img + torch.randn_like(img)
    for model in (uni, bi):  # the LiDAR output always sees the image (LiDAR-centric branch)
        assert not torch.allclose(model(img, lid)[1], model(img2, lid)[1])


def test_gradients_reach_every_parameter():
    model = _bdm("+-", num_layers=2).float()
    img, lid = (t.float().requires_grad_() for t in _inputs())
    out_img, out_lid = model(img, lid)
    (out_img.square().sum() + out_lid.square().sum()).backward()
    for name, p in model.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name
    assert img.grad.abs().sum() > 0 and lid.grad.abs().sum() > 0


def test_bad_inputs_raise():
    model = _bdm()
    img, lid = _inputs()
    with pytest.raises(ValueError, match="order"):
        BidirectionalMambaFusion(32, order="-+")
    with pytest.raises(ValueError, match="image_feat"):
        model(img[:, :16], lid)
    with pytest.raises(ValueError, match="positional embedding"):
        model(torch.randn(2, 32, 8, 8, dtype=torch.float64), lid)
    with pytest.raises(ValueError, match="batch"):
        model(img, lid[:1])
    free = BidirectionalMambaFusion(32, d_state=16, headdim=16, pos_embedding=False).double()
    img_out, _ = free(torch.randn(1, 32, 5, 5, dtype=torch.float64), lid[:1])  # any grid without pos-emb
    assert img_out.shape == (1, 32, 5, 5)
