"""The FLOP counts of ``benchmarks/flops.py``, checked by hand on one layer of each kind: Conv2d, Conv3d,
ConvTranspose3d, a matrix product and the group-wise correlation volume."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from torch.utils._python_dispatch import TorchDispatchMode

from sg_stereo import SGConfig, SGStereoModel
from sg_stereo.ops import gwc_volume

from helpers import load_module

REPO = Path(__file__).resolve().parents[1]
flops = load_module(REPO / "benchmarks" / "flops.py", "flops_benchmark")


class Pair(torch.nn.Module):
    """Wraps a one-input layer as ``model(left, right)``."""

    def __init__(self, layer):
        super().__init__()
        self.layer = layer

    def forward(self, left, right):
        return self.layer(left)


@pytest.mark.parametrize(("layer", "shape", "expected"), [
    # 2 * B * Cout * Hout * Wout * Cin * k * k
    (torch.nn.Conv2d(8, 16, 3, padding=1), (2, 8, 10, 12), 2 * 2 * 16 * 10 * 12 * 8 * 9),
    (torch.nn.Conv2d(8, 16, 3, stride=2, padding=1), (1, 8, 10, 12), 2 * 16 * 5 * 6 * 8 * 9),
    # 2 * B * Cout * Dout * Hout * Wout * Cin * k**3
    (torch.nn.Conv3d(4, 6, 3, padding=1), (1, 4, 5, 6, 7), 2 * 6 * 5 * 6 * 7 * 4 * 27),
    # transposed: every input voxel scatters Cout * k**3 multiply-adds per input channel
    (torch.nn.ConvTranspose3d(6, 4, 3, stride=2, padding=1, output_padding=1), (1, 6, 3, 4, 5), 2 * 6 * 3 * 4 * 5 * 4 * 27),
])
def test_convolutions_counted_by_hand(layer, shape, expected):
    x = torch.randn(shape)
    assert flops.count_flops(Pair(layer), x, x)["conv_and_matmul"] == expected


def test_matrix_product_counted_by_hand():
    a = torch.randn(3, 7, 5)
    layer = torch.nn.Linear(5, 11, bias=False)
    assert flops.count_flops(Pair(layer), a, a)["conv_and_matmul"] == 2 * 3 * 7 * 5 * 11


class ElementCounter(TorchDispatchMode):
    """Counts the arithmetic of elementwise products and channel means: one FLOP per multiplied element,
    ``C / G`` per mean output (``C/G - 1`` adds and a divide)."""

    def __init__(self):
        super().__init__()
        self.flops = 0

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        out = func(*args, **(kwargs or {}))
        name = func.overloadpacket.__name__
        if name == "mul" and all(isinstance(a, torch.Tensor) and a.dim() > 1 for a in args[:2]):
            self.flops += out.numel()
        elif name == "mean":
            self.flops += args[0].numel()
        return out


def test_correlation_volume_counted_by_hand():
    """The wrapper's 2 * B * C * h * sum(w - |s|) equals the products and sums gwc_volume really computes
    (only the columns that have a partner)."""
    left, right = torch.randn(2, 16, 6, 20), torch.randn(2, 16, 6, 20)
    counter = ElementCounter()
    with counter:
        gwc_volume(left, right, num_bins=7, num_groups=4, shift0=-2)
    assert counter.flops == 2 * 2 * 16 * 6 * sum(20 - abs(s) for s in range(-2, 5))
    counts: dict = {}
    with flops.counting_cost_volumes(counts):
        import sg_stereo.backbones.layers as layers

        layers.gwc_volume(left, right, 7, 4, -2)
    assert counts["cost_volume"] == counter.flops


def test_every_backbone_is_counted_and_gwcnet_includes_its_volume():
    torch.manual_seed(0)
    model = SGStereoModel(SGConfig(backbone="gwcnet-g", max_disp=64, d_ext=0)).eval()
    x = torch.rand(1, 3, 64, 128)
    counts = flops.count_flops(model, x, x)
    # GwcNet-g's volume: 320 feature channels, 16 quarter-resolution bins (shifts 0..15), 16 x 32 positions
    assert counts["cost_volume"] == 2 * 320 * 16 * sum(32 - s for s in range(16))
    assert counts["total"] == counts["conv_and_matmul"] + counts["cost_volume"]
    assert {"convolution"} <= set(counts["by_op"]) and counts["conv_and_matmul"] > 10 * counts["cost_volume"]
    # the wrapper is removed again
    import sg_stereo.backbones.layers as layers

    assert layers.gwc_volume is gwc_volume
