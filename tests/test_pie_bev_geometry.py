"""The two BEV options that are not in the paper: FPN lateral connections and the semantic head's front crop."""
from __future__ import annotations

import torch

from _pie_model_helpers import synthetic_batch
from pie_agent import PIEConfig
from pie_agent.model.backbone import TransfuserBackbone
from pie_agent.model.heads import BEVSemanticHead
from pie_agent.model.pie import PIEModel


def _patch_response(lateral: bool) -> torch.Tensor:
    """|change| of the BEV feature (summed over channels) when a 4x4 LiDAR patch at rows 40-43, columns 20-23
    of a 64 px histogram lights up (a seeded random network, eval mode)."""
    torch.manual_seed(0)
    config = PIEConfig.tiny(bev_fpn_lateral=lateral)
    backbone = TransfuserBackbone(config).eval()
    camera = torch.rand(1, 3, config.camera_height, config.camera_width)
    lidar = torch.zeros(1, 1, config.lidar_resolution, config.lidar_resolution)
    lit = lidar.clone()
    lit[0, 0, 40:44, 20:24] = 1.0
    with torch.no_grad():
        before, _ = backbone(camera, lidar)
        after, _ = backbone(camera, lit)
    return (after - before).abs().sum(dim=1)[0]


def test_fpn_lateral_keeps_the_shape_and_localises_the_change():
    plain, lateral = _patch_response(False), _patch_response(True)
    assert plain.shape == lateral.shape == (16, 16)  # R/4 either way
    row, column = divmod(int(lateral.argmax()), lateral.shape[1])
    assert abs(row - 10.5) <= 1.5 and abs(column - 5.5) <= 1.5  # the patch's cell at R/4
    # peak over mean: the lateral path carries the patch at R/4, the plain one only through an R/16 grid
    assert lateral.max() / lateral.mean() > plain.max() / plain.mean()


def test_fpn_lateral_adds_keys_and_leaves_the_paper_layout_alone():
    plain = TransfuserBackbone(PIEConfig.tiny()).state_dict()
    lateral = TransfuserBackbone(PIEConfig.tiny(bev_fpn_lateral=True)).state_dict()
    assert not any(key.startswith(("lateral.", "up_conv3.")) for key in plain)
    added = set(lateral) - set(plain)
    assert added and all(key.startswith(("lateral.", "up_conv3.")) for key in added)
    assert set(plain) <= set(lateral)


def test_front_crop_reads_only_the_rows_ahead():
    feature = torch.rand(1, 8, 16, 16, requires_grad=True)
    for crop in (False, True):
        torch.manual_seed(0)
        head = BEVSemanticHead(8, 7, (16, 32), front_crop=crop)
        out = head(feature)
        assert out.shape == (1, 7, 16, 32)
        grad, = torch.autograd.grad(out.sum(), feature)
        behind = grad[0, :, :7].abs().sum()  # rows of x < -R/8: one conv row of context behind x = 0 is allowed
        assert (behind == 0) == crop


def test_front_crop_maps_a_feature_row_to_its_metres():
    """With an identity classifier the logits are the feature: the target row r (x = (r + 0.5) R / H) must show
    the feature row that covers the same x."""
    head = BEVSemanticHead(1, 1, (16, 32), front_crop=True)
    with torch.no_grad():
        head.conv.weight.zero_()
        head.conv.weight[0, 0, 1, 1] = 1.0
        head.conv.bias.zero_()
        head.classifier.weight.fill_(1.0)
        head.classifier.bias.zero_()
    feature = torch.zeros(1, 1, 16, 16)
    feature[0, 0, 12] = 1.0  # x in [R/2, 5R/8): the feature's 16 rows cover R/8 each, from -R
    out = head(feature)[0, 0, :, 0]
    peak = torch.nonzero(out == out.max()).flatten().tolist()
    assert peak == [8, 9]  # the target rows of x in [R/2, 5R/8): R/16 each, from 0


def test_model_trains_with_both_options():
    torch.manual_seed(0)
    config = PIEConfig.tiny(bev_fpn_lateral=True, bev_semantic_front_crop=True)
    model = PIEModel(config)
    features, _ = synthetic_batch(config, 2)
    pred = model(features)
    assert pred["bev_semantic_map"].shape == (2, config.num_bev_classes, *config.bev_semantic_frame)
    pred["bev_semantic_map"].sum().backward()
    assert model.backbone.lateral[-1].weight.grad.abs().sum() > 0  # the R/4 lateral is on the semantic path
