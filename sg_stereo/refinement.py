"""Image-guided refinement: a small full-resolution network that corrects the soft-argmax disparity.

The cost volume lives at a quarter of the input resolution, so its bilinear upsampling mixes the two sides of
every depth edge over 4 px, and a distribution with one mode on each side of an edge gives an expectation
between them. :class:`GuidedRefinement` sees what the volume cannot: the left image at full resolution, the
photometric error of the right image warped through the disparity, and the distribution's spread; it predicts a
residual that is added to the disparity (the design of the edge-aware refinements of StereoNet and StereoDRNet:
dilated residual blocks over image and disparity). It is optional (``SGConfig.refinement``); the default
``"none"`` is the official network, and every backbone uses it the same way (:class:`sg_stereo.SGStereoModel`).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn
from transformers import initialization as init

#: The dilation of each residual block: a receptive field of about 70 px at full resolution.
DILATIONS = (1, 2, 4, 8, 1, 1)
#: Slope of the leaky ReLUs.
NEGATIVE_SLOPE = 0.2
#: Input channels: the left image (3), the photometric error (1), the disparity (1) and its spread (1).
INPUT_CHANNELS = 6


def warp_right(right: torch.Tensor, disparity: torch.Tensor) -> torch.Tensor:
    """The right image sampled at ``x - d``: ``[B, C, H, W]`` aligned with the left view.

    Args:
        right: ``[B, C, H, W]`` the right image.
        disparity: ``[B, H, W]`` the left view's disparity in pixels.

    Bilinear sampling; columns that fall outside the right image read zeros.
    """
    b, _, h, w = right.shape
    xs = torch.arange(w, device=right.device, dtype=disparity.dtype).view(1, 1, w) - disparity
    ys = torch.arange(h, device=right.device, dtype=disparity.dtype).view(1, h, 1).expand(b, h, w)
    grid = torch.stack((2 * xs / max(w - 1, 1) - 1, 2 * ys / max(h - 1, 1) - 1), dim=-1)
    return F.grid_sample(right, grid.to(right.dtype), mode="bilinear", padding_mode="zeros", align_corners=True)


class ResidualBlock(nn.Module):
    """Two 3x3 convolutions of dilation ``dilation`` with a skip: ``[B, C, H, W] -> [B, C, H, W]``."""

    def __init__(self, channels: int, dilation: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(channels, channels, 3, padding=dilation, dilation=dilation)
        self.conv2 = nn.Conv2d(channels, channels, 3, padding=dilation, dilation=dilation)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.leaky_relu(self.conv1(x), NEGATIVE_SLOPE)
        return F.leaky_relu(x + self.conv2(y), NEGATIVE_SLOPE)


class GuidedRefinement(nn.Module):
    """A residual correction of the disparity at full resolution, guided by the left image.

    ``forward(left, right, disparity, spread)``:

    - ``left``, ``right``: ``[B, 3, H, W]`` the images as the backbone got them (normalised);
    - ``disparity``: ``[B, H, W]`` the network's disparity in pixels;
    - ``spread``: ``[B, H, W]`` the std of its distribution in pixels (large where it is ambiguous,
      e.g. bimodal at a depth edge);

    returns the refined ``[B, H, W]`` disparity, ``disparity + residual``. The last convolution starts at zero,
    so a fresh refinement is the identity and training starts from the backbone's own output.

    Args:
        channels: the width of every layer.
        scale: disparities and spreads enter divided by this (the range, ``config.max_disp``), the images as given.
    """

    def __init__(self, channels: int, scale: float) -> None:
        super().__init__()
        self.scale = float(scale)
        self.stem = nn.Conv2d(INPUT_CHANNELS, channels, 3, padding=1)
        self.blocks = nn.Sequential(*(ResidualBlock(channels, d) for d in DILATIONS))
        self.residual = nn.Conv2d(channels, 1, 3, padding=1)
        for module in self.modules():
            self.init_module(module)

    def init_module(self, module: nn.Module) -> None:
        """The initialisation of one of this network's modules: convolutions as PyTorch's default (He-uniform
        weights of gain ``sqrt(1/3)``, biases uniform in ``+-1/sqrt(fan_in)``), the last one zero."""
        if not isinstance(module, nn.Conv2d):
            return
        if module is self.residual:
            init.zeros_(module.weight)
            init.zeros_(module.bias)
            return
        init.kaiming_uniform_(module.weight, a=math.sqrt(5))
        bound = 1.0 / math.sqrt(module.in_channels * math.prod(module.kernel_size))
        init.uniform_(module.bias, -bound, bound)

    def forward(self, left: torch.Tensor, right: torch.Tensor, disparity: torch.Tensor,
                spread: torch.Tensor) -> torch.Tensor:
        dtype = self.stem.weight.dtype
        disparity_in = disparity.to(dtype)
        error = (left.to(dtype) - warp_right(right.to(dtype), disparity_in)).abs().mean(dim=1, keepdim=True)
        x = torch.cat((left.to(dtype), error, disparity_in.unsqueeze(1) / self.scale,
                       spread.to(dtype).unsqueeze(1) / self.scale), dim=1)
        x = F.leaky_relu(self.stem(x), NEGATIVE_SLOPE)
        residual = self.residual(self.blocks(x))[:, 0]
        return disparity + residual.to(disparity.dtype)
