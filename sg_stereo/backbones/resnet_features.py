"""The ResNet-style 2D feature trunk shared by PSMNet and GwcNet (``docs/architectures.md`` §2.1).

``firstconv`` (3 convbn + ReLU, 1/2) -> ``layer1`` (3 BasicBlocks, 32 ch) -> ``layer2`` (16 blocks,
64 ch, 1/4) -> ``layer3`` (3 blocks, 128 ch) -> ``layer4`` (3 blocks, 128 ch, dilation 2). There is
no ReLU after the residual add (unlike torchvision's ResNet).
"""

from __future__ import annotations

import torch
from torch import nn

from .layers import convbn


class BasicBlock(nn.Module):
    """``conv2(conv1(x)) + shortcut(x)``: ``[B, cin, H, W] -> [B, cout, H/stride, W/stride]``.

    ``conv1`` = [convbn 3x3 (stride, dilation), ReLU]; ``conv2`` = convbn 3x3; ``downsample`` = the
    optional 1x1 conv + BN shortcut. No activation after the add.
    """

    def __init__(self, cin: int, cout: int, stride: int, downsample: nn.Module | None, pad: int, dilation: int) -> None:
        super().__init__()
        self.conv1 = nn.Sequential(convbn(cin, cout, 3, stride, pad, dilation), nn.ReLU(inplace=True))
        self.conv2 = convbn(cout, cout, 3, 1, pad, dilation)
        self.downsample = downsample

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.conv2(self.conv1(x))
        shortcut = x if self.downsample is None else self.downsample(x)
        return out + shortcut


def make_layer(cin: int, cout: int, blocks: int, stride: int, pad: int, dilation: int) -> nn.Sequential:
    """``blocks`` BasicBlocks; block 0 carries the stride and, when needed, a 1x1 conv + BN shortcut."""
    downsample = None
    if stride != 1 or cin != cout:
        downsample = nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout))
    layers = [BasicBlock(cin, cout, stride, downsample, pad, dilation)]
    layers += [BasicBlock(cout, cout, 1, None, pad, dilation) for _ in range(1, blocks)]
    return nn.Sequential(*layers)


class ResNetTrunk(nn.Module):
    """The shared trunk. ``trunk(x)`` returns ``(layer2, layer3, layer4)`` outputs, each at 1/4:
    ``[B, 64, H/4, W/4]``, ``[B, 128, H/4, W/4]``, ``[B, 128, H/4, W/4]``.
    """

    def __init__(self) -> None:
        super().__init__()
        self.firstconv = nn.Sequential(
            convbn(3, 32, 3, 2, 1, 1), nn.ReLU(inplace=True),
            convbn(32, 32, 3, 1, 1, 1), nn.ReLU(inplace=True),
            convbn(32, 32, 3, 1, 1, 1), nn.ReLU(inplace=True),
        )
        self.layer1 = make_layer(32, 32, 3, 1, 1, 1)
        self.layer2 = make_layer(32, 64, 16, 2, 1, 1)
        self.layer3 = make_layer(64, 128, 3, 1, 1, 1)
        self.layer4 = make_layer(128, 128, 3, 1, 1, 2)

    def trunk(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``[B, 3, H, W]`` -> the layer2, layer3 and layer4 feature maps at 1/4 resolution."""
        x = self.layer1(self.firstconv(x))
        l2 = self.layer2(x)
        l3 = self.layer3(l2)
        l4 = self.layer4(l3)
        return l2, l3, l4
