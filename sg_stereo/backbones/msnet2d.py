"""MobileStereoNet-2D (``MSNet2D``, Shamsafar et al. 2022) as an :class:`~sg_stereo.SGStereoModel` backbone.

``docs/architectures.md`` §4.3. The network with ``d_ext = 0`` and trilinear regression is the official
``MSNet2D(maxdisp)``; its state-dict keys are the official ones. With ``N = config.num_bins`` bins:

1. ``feature_extraction`` (MobileNet features with ReLUs after ``firstconv``) and ``preconv11``
   (1x1 convs 320 -> 32), run on the left and the right image separately: ``[B, 32, H/4, W/4]`` each.
2. The interlaced, channel-collapsed volume (:func:`sg_stereo.ops.interlaced_volume`): for every shift,
   the overlapping columns are cropped, their channels interleaved (``[B, 1, 64, h, w']``) and collapsed
   by ``conv3d`` (depth 64 -> 1) and ``volume11`` -> ``[B, N, H/4, W/4]``, a 2D map with one channel per bin.
3. 2D aggregation with ``N`` channels: ``dres0``/``dres1`` and three MobileNet hourglasses.
4. ``classif0..3``: ``N`` disparity logits per pixel ``[B, N, H/4, W/4]``.

Because the aggregation channels are the bins, an official checkpoint (48 bins) only loads into the
official configuration; in SG mode (e.g. 56 bins with ``d_ext = 16``) MSNet2D trains from scratch.
"""

from __future__ import annotations

import torch
from torch import nn

from ..configuration_sg import SGConfig
from ..ops import interlaced_volume
from . import register_backbone
from .layers import IndependentHeadsModel, IndependentHeadsNetwork, convbn, deconvbn2d
from .mobilenet import FeatureExtraction, MobileHourglass, MobileV2_Residual


def _classifier(channels: int) -> nn.Sequential:
    """``classifK``: convbn 3x3 + ReLU + Conv 3x3 (no bias), ``[B, N, h, w] -> [B, N, h, w]`` logits."""
    return nn.Sequential(
        convbn(channels, channels, 3, 1, 1, 1),
        nn.ReLU(inplace=True),
        nn.Conv2d(channels, channels, 3, 1, 1, bias=False),
    )


class MSNet2DBackbone(IndependentHeadsNetwork):
    """MSNet2D: ``forward(left, right)`` with ``[B, 3, H, W]`` ImageNet-normalised images (H, W multiples
    of 16) -> :class:`BackboneOutput` whose ``logits`` are ``[B, N, H/4, W/4]`` (train mode: the four heads
    ``classif0..3`` on ``cost0, out1, out2, out3``; eval mode: ``classif3`` only).

    In train mode, as in the official code, BatchNorm sees the left and the right image in separate calls
    of the feature layers, and the volume layers (``conv3d``, ``volume11``) once per shift.
    """


    hourglass_names = ("encoder_decoder1", "encoder_decoder2", "encoder_decoder3")

    def __init__(self, config: SGConfig) -> None:
        super().__init__()
        self.num_bins = config.num_bins
        self.shift0 = config.shift0
        n = self.num_bins
        dres_e = 3

        self.feature_extraction = FeatureExtraction(add_relus=True)
        self.preconv11 = nn.Sequential(
            convbn(320, 256, 1, 1, 0, 1),
            nn.ReLU(inplace=True),
            convbn(256, 128, 1, 1, 0, 1),
            nn.ReLU(inplace=True),
            convbn(128, 64, 1, 1, 0, 1),
            nn.ReLU(inplace=True),
            nn.Conv2d(64, 32, 1, 1, 0, bias=True),
        )
        # [B, 1, 64, h, w'] -> [B, 16, 1, h, w']: the interleaved channels are the depth axis (64 -> 8 -> 2 -> 1).
        self.conv3d = nn.Sequential(
            nn.Conv3d(1, 16, (8, 3, 3), (8, 1, 1), (0, 1, 1)),
            nn.BatchNorm3d(16),
            nn.ReLU(),
            nn.Conv3d(16, 32, (4, 3, 3), (4, 1, 1), (0, 1, 1)),
            nn.BatchNorm3d(32),
            nn.ReLU(),
            nn.Conv3d(32, 16, (2, 3, 3), (2, 1, 1), (0, 1, 1)),
            nn.BatchNorm3d(16),
            nn.ReLU(),
        )
        # [B, 16, h, w'] -> [B, 1, h, w']
        self.volume11 = nn.Sequential(convbn(16, 1, 1, 1, 0, 1), nn.ReLU(inplace=True))

        self.dres0 = nn.Sequential(
            MobileV2_Residual(n, n, 1, dres_e),
            nn.ReLU(inplace=True),
            MobileV2_Residual(n, n, 1, dres_e),
            nn.ReLU(inplace=True),
        )
        self.dres1 = nn.Sequential(
            MobileV2_Residual(n, n, 1, dres_e),
            nn.ReLU(inplace=True),
            MobileV2_Residual(n, n, 1, dres_e),
        )
        self.add_hourglasses_and_heads(lambda: MobileHourglass(n, MobileV2_Residual, deconvbn2d), lambda: _classifier(n))

    def features(self, image: torch.Tensor) -> torch.Tensor:
        """``[B, 3, H, W] -> [B, 32, H/4, W/4]``: ``feature_extraction`` then ``preconv11``."""
        return self.preconv11(self.feature_extraction(image))

    def collapse(self, pair: torch.Tensor) -> torch.Tensor:
        """The learned per-shift reduction: interleaved pair ``[B, 1, 64, h, w'] -> [B, 1, h, w']``."""
        return self.volume11(self.conv3d(pair).squeeze(2))

    def cost_volume(self, left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
        """Features ``[B, 32, h, w]`` each -> the interlaced, learned volume ``[B, N, h, w]``."""
        return interlaced_volume(left, right, self.num_bins, self.shift0, self.collapse)


@register_backbone
class MSNet2DModel(IndependentHeadsModel):
    """MobileStereoNet-2D with Sampling-Gaussian supervision (its 2D aggregation, whose channels are the bins (any bin count))."""

    backbone_name = "msnet2d"
    network_class = MSNet2DBackbone
