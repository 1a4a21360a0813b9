"""PSMNet (stacked hourglass), as in the official ``models/stackhourglass.py`` (``docs/architectures.md`` §2).

Pipeline, with ``N = config.num_bins`` quarter-resolution bins (48 officially):

1. ``feature_extraction``: the ResNet trunk + spatial pyramid pooling -> ``[B, 32, H/4, W/4]`` per image
   (left and right in separate calls, as the official code: train-mode BatchNorm statistics are per image).
2. Concatenation volume over the shifts ``shift0 .. shift0 + N - 1`` -> ``[B, 64, N, H/4, W/4]``.
3. ``dres0``/``dres1`` stem, three stacked hourglasses (``dres2..4``) linked by their pre/post
   features, each output plus ``cost0``.
4. Heads ``classif1..3`` -> ``[B, 1, N, H/4, W/4]``; the costs are **cumulative**
   (``cost2 = classif2(out2) + cost1``, ``cost3 = classif3(out3) + cost2``).

Train mode returns the three cumulative costs (loss weights 0.5 / 0.7 / 1.0); eval mode only ``cost3``
(which still needs ``classif1`` and ``classif2``, so every parameter is used at inference).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from ..configuration_sg import SGConfig
from ..ops import concat_volume
from ..modeling_sg import SGStereoModel
from . import BackboneOutput, register_backbone
from .layers import classifier_head, convbn, convbn3d, deconvbn3d
from .resnet_features import ResNetTrunk


class PSMFeatureExtraction(ResNetTrunk):
    """ResNet trunk + SPP: ``[B, 3, H, W] -> [B, 32, H/4, W/4]``.

    ``branch1..4`` average-pool ``layer4`` with windows 64, 32, 16, 8, reduce to 32 channels and are
    upsampled back bilinearly; ``lastconv`` fuses ``[layer2, layer4, branch4, branch3, branch2, branch1]``
    (320 ch) into 32 channels. The 64-wide pool needs ``H/4, W/4 >= 64``.
    """

    def __init__(self) -> None:
        super().__init__()
        for k, size in zip(range(1, 5), (64, 32, 16, 8)):
            branch = nn.Sequential(nn.AvgPool2d((size, size), stride=(size, size)), convbn(128, 32, 1, 1, 0, 1), nn.ReLU(inplace=True))
            self.add_module(f"branch{k}", branch)
        self.lastconv = nn.Sequential(
            convbn(320, 128, 3, 1, 1, 1), nn.ReLU(inplace=True), nn.Conv2d(128, 32, 1, padding=0, stride=1, bias=False)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        l2, _, l4 = self.trunk(x)
        size = l4.shape[-2:]
        pooled = [
            F.interpolate(getattr(self, f"branch{k}")(l4), size, mode="bilinear", align_corners=False) for k in (4, 3, 2, 1)
        ]
        return self.lastconv(torch.cat([l2, l4, *pooled], dim=1))


class PSMHourglass(nn.Module):
    """One stacked hourglass: ``[B, C, N, h, w] -> (out [B, C, N, h, w], pre, post)``.

    ``pre`` (``[B, 2C, N/2, h/2, w/2]``) and ``post`` (same shape) link consecutive hourglasses:
    ``pre = ReLU(conv2(conv1(x)) + postsqu)`` and ``post = ReLU(conv5(...) + presqu)`` (``+ pre`` when
    ``presqu`` is None). ``out`` = ``conv6(post)`` has no activation.
    """

    def __init__(self, channels: int) -> None:
        super().__init__()
        c2 = channels * 2
        self.conv1 = nn.Sequential(convbn3d(channels, c2, 3, 2, 1), nn.ReLU(inplace=True))
        self.conv2 = convbn3d(c2, c2, 3, 1, 1)
        self.conv3 = nn.Sequential(convbn3d(c2, c2, 3, 2, 1), nn.ReLU(inplace=True))
        self.conv4 = nn.Sequential(convbn3d(c2, c2, 3, 1, 1), nn.ReLU(inplace=True))
        self.conv5 = deconvbn3d(c2, c2)
        self.conv6 = deconvbn3d(c2, channels)

    def forward(self, x: torch.Tensor, presqu: torch.Tensor | None, postsqu: torch.Tensor | None):
        pre = self.conv2(self.conv1(x))
        pre = F.relu(pre + postsqu) if postsqu is not None else F.relu(pre)
        out = self.conv4(self.conv3(pre))
        skip = presqu if presqu is not None else pre
        post = F.relu(self.conv5(out) + skip)
        return self.conv6(post), pre, post


class PSMNetBackbone(nn.Module):
    """PSMNet stacked hourglass. ``forward(left, right)`` with ImageNet-normalised ``[B, 3, H, W]``
    images (H, W multiples of 16 and >= 256) returns the cumulative head logits ``[B, N, H/4, W/4]``.
    """

    def __init__(self, config: SGConfig) -> None:
        super().__init__()
        self.num_bins = config.num_bins
        self.shift0 = config.shift0
        self.feature_extraction = PSMFeatureExtraction()
        self.dres0 = nn.Sequential(convbn3d(64, 32, 3, 1, 1), nn.ReLU(inplace=True), convbn3d(32, 32, 3, 1, 1), nn.ReLU(inplace=True))
        self.dres1 = nn.Sequential(convbn3d(32, 32, 3, 1, 1), nn.ReLU(inplace=True), convbn3d(32, 32, 3, 1, 1))
        self.dres2 = PSMHourglass(32)
        self.dres3 = PSMHourglass(32)
        self.dres4 = PSMHourglass(32)
        self.classif1 = classifier_head()
        self.classif2 = classifier_head()
        self.classif3 = classifier_head()

    def forward(self, left: torch.Tensor, right: torch.Tensor) -> BackboneOutput:
        fl = self.feature_extraction(left)  # [B, 32, H/4, W/4]
        fr = self.feature_extraction(right)
        volume = concat_volume(fl, fr, self.num_bins, self.shift0)  # [B, 64, N, H/4, W/4]

        cost0 = self.dres0(volume)
        cost0 = self.dres1(cost0) + cost0
        out1, pre1, post1 = self.dres2(cost0, None, None)
        out1 = out1 + cost0
        out2, _, post2 = self.dres3(out1, pre1, post1)
        out2 = out2 + cost0
        out3, _, _ = self.dres4(out2, pre1, post2)  # the third hourglass reuses pre1, as the official code
        out3 = out3 + cost0

        cost1 = self.classif1(out1)
        cost2 = self.classif2(out2) + cost1
        cost3 = self.classif3(out3) + cost2
        heads = (cost1, cost2, cost3) if self.training else (cost3,)
        return BackboneOutput(logits=tuple(c.squeeze(1) for c in heads))


@register_backbone
class PSMNetModel(SGStereoModel):
    """PSMNet with Sampling-Gaussian supervision: three cumulative heads (0.5 / 0.7 / 1.0), ImageNet-normalised
    inputs, H and W multiples of 16 and at least 256 (the 64x64 pooling branch at 1/4 resolution)."""

    backbone_name = "psmnet"
    network_class = PSMNetBackbone
