"""ResNet-18/34 feature extractor (He et al. 2016) with torchvision-compatible state-dict keys.

Keys match ``torchvision.models.resnet34().state_dict()`` minus ``fc.*`` (conv1, bn1, layer1.0.conv1, ...,
layer2.0.downsample.0/1), so torchvision/timm ImageNet checkpoints load without renaming. Stage widths are
``width x (1, 2, 4, 8)``; ``width=64`` is the standard network (21,284,672 parameters for ResNet-34 / 3 channels).
"""
from __future__ import annotations

import os
from typing import List, Optional

import torch
from torch import nn

_DEPTHS = {"resnet18": (2, 2, 2, 2), "resnet34": (3, 4, 6, 3)}


class BasicBlock(nn.Module):
    """Two 3x3 convs with a residual; 1x1-conv downsample when stride or width changes."""

    def __init__(self, in_ch: int, out_ch: int, stride: int = 1) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(in_ch, out_ch, 3, stride=stride, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(out_ch)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(out_ch, out_ch, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(out_ch)
        self.downsample: Optional[nn.Module] = None
        if stride != 1 or in_ch != out_ch:
            self.downsample = nn.Sequential(
                nn.Conv2d(in_ch, out_ch, 1, stride=stride, bias=False), nn.BatchNorm2d(out_ch)
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class ResNet(nn.Module):
    """Feature-only ResNet: call :meth:`stem` then :meth:`stage` (i = 0..3), or ``forward`` for all 4 maps.

    Shapes: input ``(B, in_channels, H, W)``; stem output ``(B, width, H/4, W/4)``; stage i output
    ``(B, width * 2**i, H / 2**(i+2), W / 2**(i+2))``.
    """

    def __init__(self, architecture: str = "resnet34", in_channels: int = 3, width: int = 64,
                 pretrained_path: Optional[str] = None) -> None:
        super().__init__()
        if architecture not in _DEPTHS:
            raise ValueError(f"unknown ResNet architecture {architecture!r}; choose one of {sorted(_DEPTHS)}")
        self.channels: List[int] = [width, 2 * width, 4 * width, 8 * width]
        self.conv1 = nn.Conv2d(in_channels, width, 7, stride=2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(width)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, stride=2, padding=1)
        in_ch = width
        for index, (depth, out_ch) in enumerate(zip(_DEPTHS[architecture], self.channels)):
            stride = 1 if index == 0 else 2
            blocks = [BasicBlock(in_ch, out_ch, stride)] + [BasicBlock(out_ch, out_ch) for _ in range(depth - 1)]
            self.add_module(f"layer{index + 1}", nn.Sequential(*blocks))
            in_ch = out_ch
        self._init_weights()
        if pretrained_path:
            load_pretrained(self, pretrained_path)

    def _init_weights(self) -> None:
        # torchvision's initialisation: Kaiming-normal convs, unit BN.
        for module in self.modules():
            if isinstance(module, nn.Conv2d):
                nn.init.kaiming_normal_(module.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(module, nn.BatchNorm2d):
                nn.init.ones_(module.weight)
                nn.init.zeros_(module.bias)

    def stem(self, x: torch.Tensor) -> torch.Tensor:
        return self.maxpool(self.relu(self.bn1(self.conv1(x))))

    def stage(self, index: int, x: torch.Tensor) -> torch.Tensor:
        return getattr(self, f"layer{index + 1}")(x)

    def forward(self, x: torch.Tensor) -> List[torch.Tensor]:
        x = self.stem(x)
        outs = []
        for index in range(4):
            x = self.stage(index, x)
            outs.append(x)
        return outs


def load_pretrained(model: ResNet, path: str) -> None:
    """Load a torchvision/timm-format ResNet checkpoint from a local file into ``model``.

    ``fc.*`` keys are ignored. A 3-channel stem loaded into a 1-channel model is summed over the input
    channels (the usual grey-scale adaptation); a stem with fewer channels than the model fills its first ones and
    the rest start at zero. Missing or mis-shaped keys raise ValueError naming them.
    """
    if not os.path.isfile(path):
        raise FileNotFoundError(f"ResNet pretrained weights not found: {path}")
    state = torch.load(path, map_location="cpu")
    if isinstance(state, dict) and "state_dict" in state and isinstance(state["state_dict"], dict):
        state = state["state_dict"]
    state = {k: v for k, v in state.items() if not k.startswith("fc.")}
    own = model.state_dict()
    stem, wanted = state.get("conv1.weight"), own["conv1.weight"].shape[1]
    if stem is not None and stem.shape[1] != wanted and stem.dim() == 4:
        if wanted == 1:
            state["conv1.weight"] = stem.sum(dim=1, keepdim=True)
        elif stem.shape[1] < wanted:
            # more inputs than the file knows (e.g. LiDAR + ground projection): its filters read the first channels
            # and the extra ones start at zero, so the loaded network's response is unchanged until they learn
            extra = stem.new_zeros(stem.shape[0], wanted - stem.shape[1], *stem.shape[2:])
            state["conv1.weight"] = torch.cat([stem, extra], dim=1)
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    if missing or unexpected:
        raise ValueError(f"{path}: not a matching ResNet checkpoint (missing {missing[:5]}, unexpected {unexpected[:5]})")
    wrong = [k for k in own if own[k].shape != state[k].shape]
    if wrong:
        raise ValueError(f"{path}: shape mismatch for {wrong[:5]} (different depth or width?)")
    model.load_state_dict(state)


__all__ = ["ResNet", "BasicBlock", "load_pretrained"]
