"""Two-stream camera/LiDAR backbone of Transfuser (navsim ``TransfuserBackbone``) with a pluggable fusion block.

After each of the four ResNet stages the image map is average-pooled to an ``img_vert x img_horz`` grid and the
LiDAR map to ``lidar_vert x lidar_horz``; a 1x1 conv maps LiDAR channels to image channels; the fusion block
(Transfuser GPT, or PIE's Bidirectional Mamba Fusion) mixes the two token sets; the LiDAR output goes back through
a 1x1 conv and both are bilinearly upsampled and added to their stream (residual). A BEV FPN on the last LiDAR map
gives the dense BEV feature used by the semantic head and the diffusion planner.
"""
from __future__ import annotations

from typing import List, Tuple

import torch
import torch.nn.functional as F
from torch import nn

from pie_agent.config import PIEConfig
from pie_agent.ground_projection import GROUND_CHANNELS
from pie_agent.model.fusion_bdm import BidirectionalMambaFusion
from pie_agent.model.fusion_gpt import GPT
from pie_agent.model.resnet import ResNet


def build_fusion(config: PIEConfig, width: int) -> nn.Module:
    """One fusion module at channel width ``width``: BDM when ``config.use_bdm`` else Transfuser's GPT."""
    image_grid = (config.img_vert_anchors, config.img_horz_anchors)
    lidar_grid = (config.lidar_vert_anchors, config.lidar_horz_anchors)
    if config.use_bdm:
        return BidirectionalMambaFusion(
            width, num_layers=config.bdm_layers, order=config.bdm_order, image_hw=image_grid,
            lidar_hw=lidar_grid, d_state=config.mamba_d_state, d_conv=config.mamba_d_conv,
            expand=config.mamba_expand, headdim=config.mamba_headdim, chunk_size=config.mamba_chunk_size,
        )
    return GPT(width, image_grid, lidar_grid, n_layer=config.gpt_n_layer, n_head=config.gpt_n_head,
               block_exp=config.gpt_block_exp, embd_pdrop=config.gpt_embd_pdrop,
               attn_pdrop=config.gpt_attn_pdrop, resid_pdrop=config.gpt_resid_pdrop)


class TransfuserBackbone(nn.Module):
    """camera (B, 3, H, W) + lidar (B, 1, R, R) -> (bev_feature (B, bev_ch, R/4, R/4), fused (B, 8w, R/32, R/32)).
    With ``config.ground_projection`` the LiDAR input has 1 + 4 channels (histogram, then the ground projection),
    with ``config.earlier_lidar_input`` one more (the earlier frame's histogram, last)."""

    def __init__(self, config: PIEConfig) -> None:
        super().__init__()
        self.config = config
        width = config.backbone_width
        self.image_encoder = ResNet(config.image_architecture, 3, width, config.image_pretrained_path)
        lidar_channels = 1 + (GROUND_CHANNELS if config.ground_projection else 0) + \
            (1 if config.earlier_lidar_input else 0) + config.lidar_band_channels
        self.lidar_encoder = ResNet(config.lidar_architecture, lidar_channels, width, config.lidar_pretrained_path)
        image_ch, lidar_ch = self.image_encoder.channels, self.lidar_encoder.channels
        self.avgpool_img = nn.AdaptiveAvgPool2d((config.img_vert_anchors, config.img_horz_anchors))
        self.avgpool_lidar = nn.AdaptiveAvgPool2d((config.lidar_vert_anchors, config.lidar_horz_anchors))
        self.fusions = nn.ModuleList([build_fusion(config, c) for c in image_ch])
        self.lidar_channel_to_img = nn.ModuleList([nn.Conv2d(l, i, 1) for l, i in zip(lidar_ch, image_ch)])
        self.img_channel_to_lidar = nn.ModuleList([nn.Conv2d(i, l, 1) for l, i in zip(lidar_ch, image_ch)])
        bev_ch = config.bev_features_channels
        self.c5_conv = nn.Conv2d(lidar_ch[-1], bev_ch, 1)
        self.up_conv5 = nn.Conv2d(bev_ch, bev_ch, 3, padding=1)
        self.up_conv4 = nn.Conv2d(bev_ch, bev_ch, 3, padding=1)
        self.bev_size = config.lidar_resolution // config.bev_down_sample_factor
        if config.bev_fpn_lateral:  # 1x1 projections of LiDAR stages 3, 2, 1 (R/16, R/8, R/4) into the top-down path
            self.lateral = nn.ModuleList([nn.Conv2d(c, bev_ch, 1) for c in reversed(lidar_ch[:3])])
            self.up_conv3 = nn.Conv2d(bev_ch, bev_ch, 3, padding=1)
        self.fused_channels = lidar_ch[-1]
        self.memory_format = torch.channels_last if config.channels_last else torch.contiguous_format
        self.to(memory_format=self.memory_format)

    def fuse(self, index: int, image: torch.Tensor, lidar: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        """Fusion after stage ``index`` (residual add of the upsampled fused grids)."""
        image_grid = self.avgpool_img(image)
        lidar_grid = self.lidar_channel_to_img[index](self.avgpool_lidar(lidar))
        image_out, lidar_out = self.fusions[index](image_grid, lidar_grid)
        lidar_out = self.img_channel_to_lidar[index](lidar_out)
        image = image + F.interpolate(image_out, size=image.shape[2:], mode="bilinear", align_corners=False)
        lidar = lidar + F.interpolate(lidar_out, size=lidar.shape[2:], mode="bilinear", align_corners=False)
        return image, lidar

    def bev_fpn(self, lidar: torch.Tensor) -> torch.Tensor:
        """Transfuser's top-down path (p5 -> p4 -> p3) on the last LiDAR map: p3 is p4 (R/16) interpolated to R/4."""
        p5 = F.relu(self.c5_conv(lidar))
        p4 = F.relu(self.up_conv5(F.interpolate(p5, scale_factor=self.config.bev_upsample_factor,
                                                mode="bilinear", align_corners=False)))
        p3 = F.interpolate(p4, size=(self.bev_size, self.bev_size), mode="bilinear", align_corners=False)
        return F.relu(self.up_conv4(p3))

    def bev_fpn_lateral(self, stages: List[torch.Tensor]) -> torch.Tensor:
        """FPN top-down path over the LiDAR stages 1-4 (``config.bev_fpn_lateral``): at R/16, R/8 and R/4 the
        upsampled map plus a 1x1 projection of that stage, then a 3x3 conv; (B, bev_ch, R/4, R/4) as
        :meth:`bev_fpn`."""
        x = F.relu(self.c5_conv(stages[3]))
        for stage, lateral, conv in zip(reversed(stages[:3]), self.lateral, (self.up_conv5, self.up_conv3,
                                                                             self.up_conv4)):
            x = F.interpolate(x, size=stage.shape[2:], mode="bilinear", align_corners=False) + lateral(stage)
            x = F.relu(conv(x))
        if x.shape[-1] != self.bev_size:
            x = F.interpolate(x, size=(self.bev_size, self.bev_size), mode="bilinear", align_corners=False)
        return x

    def forward(self, camera: torch.Tensor, lidar: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        image = self.image_encoder.stem(camera.contiguous(memory_format=self.memory_format))
        lidar = self.lidar_encoder.stem(lidar.contiguous(memory_format=self.memory_format))
        stages = []
        for index in range(4):
            image = self.image_encoder.stage(index, image)
            lidar = self.lidar_encoder.stage(index, lidar)
            image, lidar = self.fuse(index, image, lidar)
            stages.append(lidar)
        bev = self.bev_fpn_lateral(stages) if self.config.bev_fpn_lateral else self.bev_fpn(lidar)
        return bev, lidar


__all__ = ["TransfuserBackbone", "build_fusion"]
