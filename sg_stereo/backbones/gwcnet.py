"""GwcNet-g (group-wise correlation only), as the official ``GwcNet_G`` (``docs/architectures.md`` §3).

Pipeline, with ``N = config.num_bins`` quarter-resolution bins (48 officially):

1. ``feature_extraction``: the ResNet trunk; features = concat(layer2, layer3, layer4)
   -> ``[B, 320, H/4, W/4]`` per image (left and right in separate calls).
2. Group-wise correlation, 40 groups of 8 channels (group mean) -> ``[B, 40, N, H/4, W/4]``.
3. ``dres0``/``dres1`` stem (``cost0 = dres1(dres0(V)) + dres0(V)``), three chained hourglasses
   ``dres2..4`` (no pre/post links, no ``+ cost0``).
4. Independent heads ``classif0..3`` on ``cost0, out1, out2, out3`` -> ``[B, 1, N, H/4, W/4]``.

Train mode returns all four heads (loss weights 0.5 / 0.5 / 0.7 / 1.0); eval mode runs ``classif3``
only, so ``classif0..2`` are training-only parameters.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from ..configuration_sg import SGConfig
from . import register_backbone
from .layers import IndependentHeadsModel, IndependentHeadsNetwork, classifier_head, convbn3d, deconvbn3d
from .resnet_features import ResNetTrunk


class GwcFeatureExtraction(ResNetTrunk):
    """``[B, 3, H, W] -> [B, 320, H/4, W/4]``: concat(layer2 (64), layer3 (128), layer4 (128))."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.cat(self.trunk(x), dim=1)


class GwcHourglass(nn.Module):
    """``[B, C, N, h, w] -> [B, C, N, h, w]``: two stride-2 levels (2C, 4C) and back.

    ``conv5 = ReLU(deconv(conv4) + redir2(conv2))``, ``conv6 = ReLU(deconv(conv5) + redir1(x))``.
    """

    def __init__(self, channels: int) -> None:
        super().__init__()
        c = channels
        self.conv1 = nn.Sequential(convbn3d(c, 2 * c, 3, 2, 1), nn.ReLU(inplace=True))
        self.conv2 = nn.Sequential(convbn3d(2 * c, 2 * c, 3, 1, 1), nn.ReLU(inplace=True))
        self.conv3 = nn.Sequential(convbn3d(2 * c, 4 * c, 3, 2, 1), nn.ReLU(inplace=True))
        self.conv4 = nn.Sequential(convbn3d(4 * c, 4 * c, 3, 1, 1), nn.ReLU(inplace=True))
        self.conv5 = deconvbn3d(4 * c, 2 * c)
        self.conv6 = deconvbn3d(2 * c, c)
        self.redir1 = convbn3d(c, c, 1, 1, 0)
        self.redir2 = convbn3d(2 * c, 2 * c, 1, 1, 0)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        conv2 = self.conv2(self.conv1(x))
        conv4 = self.conv4(self.conv3(conv2))
        conv5 = F.relu(self.conv5(conv4) + self.redir2(conv2))
        return F.relu(self.conv6(conv5) + self.redir1(x))


class GwcNetGBackbone(IndependentHeadsNetwork):
    """GwcNet-g. ``forward(left, right)`` with ImageNet-normalised ``[B, 3, H, W]`` images (H, W
    multiples of 16) returns the head logits ``[B, N, H/4, W/4]`` (train: 4 heads; eval: classif3).
    """

    hourglass_names = ("dres2", "dres3", "dres4")

    def __init__(self, config: SGConfig) -> None:
        super().__init__()
        self.num_bins = config.num_bins
        self.shift0 = config.shift0
        self.feature_extraction = GwcFeatureExtraction()
        self.dres0 = nn.Sequential(convbn3d(self.num_groups, 32, 3, 1, 1), nn.ReLU(inplace=True),
                                   convbn3d(32, 32, 3, 1, 1), nn.ReLU(inplace=True))
        self.dres1 = nn.Sequential(convbn3d(32, 32, 3, 1, 1), nn.ReLU(inplace=True), convbn3d(32, 32, 3, 1, 1))
        self.add_hourglasses_and_heads(lambda: GwcHourglass(32), classifier_head)


@register_backbone
class GwcNetGModel(IndependentHeadsModel):
    """GwcNet-g with Sampling-Gaussian supervision (its group-wise correlation volume and independent heads)."""

    backbone_name = "gwcnet-g"
    network_class = GwcNetGBackbone
