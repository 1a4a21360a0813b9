"""Building blocks shared by the backbones (``docs/architectures.md`` §1.2).

Each returns an ``nn.Sequential`` so that the state-dict keys are the official ``.0.weight`` /
``.1.{weight, bias, running_mean, running_var, num_batches_tracked}``.
"""

from __future__ import annotations

import torch
from torch import nn

from ..modeling_sg import SGStereoModel
from ..ops import gwc_volume
from . import BackboneOutput


def convbn(cin: int, cout: int, kernel_size: int, stride: int, pad: int, dilation: int) -> nn.Sequential:
    """Conv2d (no bias, padding = dilation if dilation > 1 else pad) + BatchNorm2d: ``[B, cin, H, W] -> [B, cout, H/s, W/s]``."""
    padding = dilation if dilation > 1 else pad
    return nn.Sequential(
        nn.Conv2d(cin, cout, kernel_size, stride, padding=padding, dilation=dilation, bias=False),
        nn.BatchNorm2d(cout),
    )


def convbn3d(cin: int, cout: int, kernel_size: int, stride: int, pad: int) -> nn.Sequential:
    """Conv3d (no bias) + BatchNorm3d: ``[B, cin, D, H, W] -> [B, cout, D/s, H/s, W/s]``."""
    return nn.Sequential(nn.Conv3d(cin, cout, kernel_size, stride, padding=pad, bias=False), nn.BatchNorm3d(cout))


def deconvbn3d(cin: int, cout: int) -> nn.Sequential:
    """ConvTranspose3d (k3, s2, p1, output_padding 1, no bias) + BatchNorm3d: exactly doubles D, H, W."""
    return nn.Sequential(
        nn.ConvTranspose3d(cin, cout, 3, padding=1, output_padding=1, stride=2, bias=False), nn.BatchNorm3d(cout)
    )


def deconvbn2d(cin: int, cout: int) -> nn.Sequential:
    """ConvTranspose2d (k3, s2, p1, output_padding 1, no bias) + BatchNorm2d: exactly doubles H, W."""
    return nn.Sequential(
        nn.ConvTranspose2d(cin, cout, 3, padding=1, output_padding=1, stride=2, bias=False), nn.BatchNorm2d(cout)
    )


def classifier_head(channels: int = 32) -> nn.Sequential:
    """The 3D disparity head of PSMNet, GwcNet and MSNet3D: [convbn3d 3^3, ReLU, Conv3d 3^3 -> 1 (no bias)],
    ``[B, C, N, h, w] -> [B, 1, N, h, w]`` logits."""
    return nn.Sequential(convbn3d(channels, channels, 3, 1, 1), nn.ReLU(inplace=True),
                         nn.Conv3d(channels, 1, kernel_size=3, padding=1, stride=1, bias=False))


def independent_heads(backbone: nn.Module, costs: tuple, training: bool) -> tuple:
    """GwcNet / MSNet head rule: ``classifK`` applied to ``costs[K]`` (``cost0, out1, out2, out3``) in
    training; only the last head on the last cost at inference (the others are training-only).

    Returns the raw head outputs, 3D heads ``[B, 1, N, h, w]`` squeezed to ``[B, N, h, w]``.
    """
    pairs = list(enumerate(costs)) if training else [(len(costs) - 1, costs[-1])]
    outs = [getattr(backbone, f"classif{k}")(c) for k, c in pairs]
    return tuple(o.squeeze(1) if o.dim() == 5 else o for o in outs)


def aggregate(volume, stem0: nn.Module, stem1: nn.Module, hourglasses) -> tuple:
    """GwcNet / MSNet aggregation: ``cost0 = stem1(stem0(V)) + stem0(V)``, then the hourglasses chained.

    Returns ``(cost0, out1, ..., outK)``, the inputs of the heads ``classif0..K``.
    """
    cost0 = stem0(volume)
    costs = [stem1(cost0) + cost0]
    for hourglass in hourglasses:
        costs.append(hourglass(costs[-1]))
    return tuple(costs)


class IndependentHeadsNetwork(nn.Module):
    """The GwcNet-g / MSNet pipeline; subclasses define ``features``, ``cost_volume`` and the names of
    their stem (``dres0``, ``dres1``), hourglasses and heads ``classif0..3``.

    ``forward(left, right)``: features of each image in separate calls (train-mode BatchNorm statistics
    are per image, as the official code), the cost volume, :func:`aggregate`, :func:`independent_heads`.
    """

    hourglass_names: tuple[str, ...] = ()
    num_groups = 40

    def add_hourglasses_and_heads(self, hourglass, head) -> None:
        """Register ``hourglass()`` under each of ``hourglass_names``, then ``head()`` as ``classif0..3``
        (the official registration order, hence the official key order)."""
        for name in self.hourglass_names:
            self.add_module(name, hourglass())
        for k in range(4):
            self.add_module(f"classif{k}", head())

    def features(self, image: torch.Tensor) -> torch.Tensor:
        return self.feature_extraction(image)

    def cost_volume(self, left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
        """Features ``[B, C, h, w]`` each -> group-wise correlation ``[B, num_groups, N, h, w]`` over the
        bins' shifts (GwcNet-g and MSNet3D: 40 groups of 8 channels)."""
        return gwc_volume(left, right, self.num_bins, self.num_groups, self.shift0)

    def forward(self, left: torch.Tensor, right: torch.Tensor) -> BackboneOutput:
        volume = self.cost_volume(self.features(left), self.features(right))
        hourglasses = [getattr(self, name) for name in self.hourglass_names]
        costs = aggregate(volume, self.dres0, self.dres1, hourglasses)  # cost0, out1, out2, out3
        return BackboneOutput(logits=independent_heads(self, costs, self.training))


class IndependentHeadsModel(SGStereoModel):
    """Base of the GwcNet-g / MSNet models: four heads ``classif0..3`` (see :func:`independent_heads`)
    weighted 0.5 / 0.5 / 0.7 / 1.0, of which ``classif0..2`` run in training only. The official three take
    these facts from their specs (``sg_stereo/backbone_specs.py``); a subclass without a spec inherits them."""

    official_head_weights = (0.5, 0.5, 0.7, 1.0)
    training_only_modules = ("classif0", "classif1", "classif2")
