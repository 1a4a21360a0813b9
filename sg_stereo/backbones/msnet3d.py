"""MobileStereoNet-3D (``MSNet3D``, Shamsafar et al. 2022) as an :class:`~sg_stereo.SGStereoModel` backbone.

``docs/architectures.md`` §4.4. The network with ``d_ext = 0`` and trilinear regression is the official
``MSNet3D(maxdisp)``; its state-dict keys are the official ones. With ``N = config.num_bins`` bins:

1. ``feature_extraction`` (MobileNet features, no extra ReLUs) on the left and the right image
   separately: ``[B, 320, H/4, W/4]`` each.
2. Group-wise correlation (:func:`sg_stereo.ops.gwc_volume`), 40 groups of 8 channels:
   ``[B, 40, N, H/4, W/4]``.
3. 3D aggregation of inverted residuals: ``dres0`` (40 -> 32), ``dres1`` and three hourglasses.
4. ``classif0..3``: ``[B, 1, N, H/4, W/4]`` logits, squeezed to ``[B, N, H/4, W/4]``.

**Official bug kept for parity:** the 3D inverted residuals (:class:`MobileV2_Residual_3D`) never add
their identity (the official stride check compares an int with a tuple). Only the explicit merges add:
``cost0 = dres1(dres0(V)) + dres0(V)`` and the two hourglass skip merges.
"""

from __future__ import annotations

from torch import nn

from ..configuration_sg import SGConfig
from . import register_backbone
from .layers import IndependentHeadsModel, IndependentHeadsNetwork, classifier_head, deconvbn3d
from .mobilenet import FeatureExtraction, MobileHourglass, MobileV2_Residual_3D


class MSNet3DBackbone(IndependentHeadsNetwork):
    """MSNet3D: ``forward(left, right)`` with ``[B, 3, H, W]`` ImageNet-normalised images (H, W multiples
    of 16) -> :class:`BackboneOutput` whose ``logits`` are ``[B, N, H/4, W/4]`` (train mode: the four heads
    ``classif0..3`` on ``cost0, out1, out2, out3``; eval mode: ``classif3`` only).

    In train mode, as in the official code, BatchNorm sees the left and the right image in separate
    feature-extractor calls.
    """

    hourglass_names = ("encoder_decoder1", "encoder_decoder2", "encoder_decoder3")

    def __init__(self, config: SGConfig) -> None:
        super().__init__()
        self.num_bins = config.num_bins
        self.shift0 = config.shift0
        dres_e = 3
        c = 32

        self.feature_extraction = FeatureExtraction(add_relus=False)
        self.dres0 = nn.Sequential(
            MobileV2_Residual_3D(self.num_groups, c, 1, dres_e),
            MobileV2_Residual_3D(c, c, 1, dres_e),
        )
        self.dres1 = nn.Sequential(
            MobileV2_Residual_3D(c, c, 1, dres_e),
            MobileV2_Residual_3D(c, c, 1, dres_e),
        )
        self.add_hourglasses_and_heads(lambda: MobileHourglass(c, MobileV2_Residual_3D, deconvbn3d), lambda: classifier_head(c))


@register_backbone
class MSNet3DModel(IndependentHeadsModel):
    """MobileStereoNet-3D with Sampling-Gaussian supervision (its group-wise correlation volume and 3D MobileNet blocks)."""

    backbone_name = "msnet3d"
    network_class = MSNet3DBackbone
