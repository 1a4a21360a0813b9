"""MobileNet-style blocks and the feature extractor shared by MSNet2D and MSNet3D (``docs/architectures.md`` §4.1-4.2).

All modules keep the official MobileStereoNet attribute names, so their state-dict keys are the official
ones: ``.conv.{0,1,3,4,6,7}`` for the inverted residuals, ``downsample`` / ``conv1`` / ``conv2`` for the
MobileNet-V1 residuals and ``firstconv`` / ``layer1..4`` for the extractor.
"""

from __future__ import annotations

from typing import Callable

import torch
from torch import nn


class MobileV2_Residual(nn.Module):  # noqa: N801 (official name)
    """2D inverted residual (MobileNet-V2): 1x1 expand, 3x3 depthwise, 1x1 linear projection.

    ``[B, inp, H, W] -> [B, oup, H/stride, W/stride]``; ``hidden = int(inp * expanse_ratio)``.

    ``conv`` indices: 0-2 expand (Conv 1x1, BN, ReLU6; omitted when ``expanse_ratio == 1``), 3-5 depthwise
    (Conv 3x3 stride ``stride``, padding and dilation ``dilation``, BN, ReLU6), 6-7 project (Conv 1x1, BN,
    no activation). The identity is added iff ``stride == 1 and inp == oup``; nothing follows the add.
    """

    def __init__(self, inp: int, oup: int, stride: int, expanse_ratio: float, dilation: int = 1) -> None:
        super().__init__()
        if stride not in (1, 2):
            raise ValueError(f"stride must be 1 or 2, got {stride}")
        hidden = int(inp * expanse_ratio)
        self.use_res_connect = stride == 1 and inp == oup
        layers: list[nn.Module] = []
        if expanse_ratio != 1:
            layers += [nn.Conv2d(inp, hidden, 1, 1, 0, bias=False), nn.BatchNorm2d(hidden), nn.ReLU6(inplace=True)]
        layers += [
            nn.Conv2d(hidden, hidden, 3, stride, padding=dilation, dilation=dilation, groups=hidden, bias=False),
            nn.BatchNorm2d(hidden),
            nn.ReLU6(inplace=True),
            nn.Conv2d(hidden, oup, 1, 1, 0, bias=False),
            nn.BatchNorm2d(oup),
        ]
        self.conv = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.conv(x)
        return x + out if self.use_res_connect else out


class MobileV2_Residual_3D(nn.Module):  # noqa: N801 (official name)
    """3D inverted residual: 1x1x1 expand, 3x3x3 depthwise, 1x1x1 linear projection.

    ``[B, inp, D, H, W] -> [B, oup, D/stride, H/stride, W/stride]``; ``hidden = round(inp * expanse_ratio)``.
    ``conv`` indices as in :class:`MobileV2_Residual`: 0-2 expand, 3-5 depthwise (stride ``stride``,
    padding 1), 6-7 project.

    **The identity is never added.** The official block decides ``use_res_connect = stride == (1, 1, 1)
    and inp == oup`` while ``stride`` is the integer 1 or 2, so the comparison is always False, even for
    a 32->32 block at stride 1. Every MSNet3D checkpoint was trained that way, so this re-implementation
    keeps the bug for parity: ``use_res_connect`` is always False and ``forward`` returns ``conv(x)``.
    """

    def __init__(self, inp: int, oup: int, stride: int, expanse_ratio: float) -> None:
        super().__init__()
        if stride not in (1, 2):
            raise ValueError(f"stride must be 1 or 2, got {stride}")
        hidden = round(inp * expanse_ratio)
        self.use_res_connect = False  # official bug, see the class docstring
        self.conv = nn.Sequential(
            nn.Conv3d(inp, hidden, 1, 1, 0, bias=False),
            nn.BatchNorm3d(hidden),
            nn.ReLU6(inplace=True),
            nn.Conv3d(hidden, hidden, 3, stride, 1, groups=hidden, bias=False),
            nn.BatchNorm3d(hidden),
            nn.ReLU6(inplace=True),
            nn.Conv3d(hidden, oup, 1, 1, 0, bias=False),
            nn.BatchNorm3d(oup),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.conv(x)
        return x + out if self.use_res_connect else out


def convbn_dws(cin: int, cout: int, stride: int, pad: int, dilation: int, second_relu: bool = True) -> nn.Sequential:
    """Depthwise-separable conv: depthwise 3x3 (stride, padding = dilation if dilation > 1 else pad), BN,
    ReLU6, pointwise 1x1 ``cin -> cout``, BN and (if ``second_relu``) ReLU6. Keys ``.{0,1,3,4}``."""
    padding = dilation if dilation > 1 else pad
    layers: list[nn.Module] = [
        nn.Conv2d(cin, cin, 3, stride, padding=padding, dilation=dilation, groups=cin, bias=False),
        nn.BatchNorm2d(cin),
        nn.ReLU6(inplace=True),
        nn.Conv2d(cin, cout, 1, 1, 0, bias=False),
        nn.BatchNorm2d(cout),
    ]
    if second_relu:
        layers.append(nn.ReLU6(inplace=True))
    return nn.Sequential(*layers)


class MobileV1_Residual(nn.Module):  # noqa: N801 (official name)
    """MobileNet-V1 residual block of the feature extractor: ``[B, cin, H, W] -> [B, cout, H/s, W/s]``.

    ``out = conv2(conv1(x)) + shortcut(x)`` with ``conv1`` = depthwise-separable ``cin -> cout`` (stride
    ``stride``, ends in ReLU6), ``conv2`` = depthwise-separable ``cout -> cout`` without the final ReLU6,
    and ``shortcut`` = ``downsample`` (Conv 1x1 stride ``stride`` + BN) when ``stride != 1`` or
    ``cin != cout``, the identity otherwise. No activation after the add. ``downsample`` is registered
    before ``conv1`` (the official key order).
    """

    def __init__(self, cin: int, cout: int, stride: int, pad: int, dilation: int) -> None:
        super().__init__()
        if stride != 1 or cin != cout:
            self.downsample = nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout))
        else:
            self.downsample = None
        self.conv1 = convbn_dws(cin, cout, stride, pad, dilation)
        self.conv2 = convbn_dws(cout, cout, 1, pad, dilation, second_relu=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.conv2(self.conv1(x))
        shortcut = x if self.downsample is None else self.downsample(x)
        return out + shortcut


def _v1_layer(cin: int, cout: int, blocks: int, stride: int, pad: int, dilation: int) -> nn.Sequential:
    """``blocks`` MobileV1 residuals; only block 0 strides / changes the channel count."""
    layers = [MobileV1_Residual(cin, cout, stride, pad, dilation)]
    layers += [MobileV1_Residual(cout, cout, 1, pad, dilation) for _ in range(1, blocks)]
    return nn.Sequential(*layers)


class FeatureExtraction(nn.Module):
    """The official MobileStereoNet ``feature_extraction(add_relus)``: ``[B, 3, H, W] -> [B, 320, H/4, W/4]``.

    * ``firstconv``: MobileV2 (3->32, stride 2, e 3), then twice MobileV2 (32->32, e 3) -> ``[B, 32, H/2, W/2]``.
      With ``add_relus`` (MSNet2D) a ReLU follows every block, so the blocks sit at keys ``0/2/4``;
      without (MSNet3D) at ``0/1/2``.
    * ``layer1``: 3 MobileV1 blocks 32->32 -> ``[B, 32, H/2, W/2]``.
    * ``layer2``: 16 blocks 32->64, the first with stride 2 -> ``l2`` ``[B, 64, H/4, W/4]``.
    * ``layer3``: 3 blocks 64->128 -> ``l3`` ``[B, 128, H/4, W/4]``.
    * ``layer4``: 3 blocks 128->128, dilation 2 -> ``l4`` ``[B, 128, H/4, W/4]``.

    Returns ``concat(l2, l3, l4)`` (320 channels at 1/4). 397,648 parameters.
    """

    def __init__(self, add_relus: bool = False) -> None:
        super().__init__()
        expanse_ratio = 3
        blocks: list[nn.Module] = [
            MobileV2_Residual(3, 32, 2, expanse_ratio),
            MobileV2_Residual(32, 32, 1, expanse_ratio),
            MobileV2_Residual(32, 32, 1, expanse_ratio),
        ]
        if add_relus:
            blocks = [m for block in blocks for m in (block, nn.ReLU(inplace=True))]
        self.firstconv = nn.Sequential(*blocks)
        self.layer1 = _v1_layer(32, 32, 3, 1, 1, 1)
        self.layer2 = _v1_layer(32, 64, 16, 2, 1, 1)
        self.layer3 = _v1_layer(64, 128, 3, 1, 1, 1)
        self.layer4 = _v1_layer(128, 128, 3, 1, 1, 2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.layer1(self.firstconv(x))
        l2 = self.layer2(x)
        l3 = self.layer3(l2)
        l4 = self.layer4(l3)
        return torch.cat((l2, l3, l4), dim=1)


class MobileHourglass(nn.Module):
    """The official ``hourglass2D(C)`` / ``hourglass3D(C)`` of inverted residuals (expansion 2).

    ``[B, C, *S] -> [B, C, *S]`` where ``S`` is ``(h, w)`` (2D: MSNet2D, ``C`` = bins) or ``(D, h, w)``
    (3D: MSNet3D). ``conv1`` C->2C stride 2, ``conv2`` 2C->2C (``S/2``), ``conv3`` 2C->4C stride 2,
    ``conv4`` 4C->4C (``S/4``); ``conv5 = ReLU(deconv(conv4) + redir2(conv2))`` and
    ``conv6 = ReLU(deconv(conv5) + redir1(x))`` is the output, so every axis of ``S`` must be a multiple of 4.

    Args:
        channels: ``C``.
        block: :class:`MobileV2_Residual` (2D) or :class:`MobileV2_Residual_3D` (3D).
        deconv: the matching transposed-conv + BN factory (``deconvbn2d`` / ``deconvbn3d``).
    """

    def __init__(self, channels: int, block: type[nn.Module], deconv: Callable[[int, int], nn.Module]) -> None:
        super().__init__()
        e = 2
        c = channels
        self.conv1 = block(c, 2 * c, 2, e)
        self.conv2 = block(2 * c, 2 * c, 1, e)
        self.conv3 = block(2 * c, 4 * c, 2, e)
        self.conv4 = block(4 * c, 4 * c, 1, e)
        self.conv5 = deconv(4 * c, 2 * c)
        self.conv6 = deconv(2 * c, c)
        self.redir1 = block(c, c, 1, e)
        self.redir2 = block(2 * c, 2 * c, 1, e)
        self.relu = nn.ReLU(inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        conv2 = self.conv2(self.conv1(x))
        conv4 = self.conv4(self.conv3(conv2))
        conv5 = self.relu(self.conv5(conv4) + self.redir2(conv2))
        return self.relu(self.conv6(conv5) + self.redir1(x))
