"""An inference-only copy of a model that computes the same disparities faster on the CPU.

:func:`optimize_for_inference` applies the transformations that change nothing but float rounding
(measured in ``benchmarks/inference_speed.py``; written up in ``docs/performance.md``):

* **BatchNorm folded into the convolution before it** (``Conv -> BN`` pairs inside ``nn.Sequential``s,
  which is how every PSMNet / GwcNet / MSNet block and most IGEV blocks are built, transposed
  convolutions included, and blocks that define ``fold_batchnorm()``, IGEV's ``BasicConv``): one pass over
  each activation less.
* **Depth-strided 3D convolutions as 2D convolutions**: a ``Conv3d`` whose depth kernel equals its depth
  stride (no depth padding) reads disjoint depth windows, so it is a ``Conv2d`` over ``C * k_d`` channels
  per output depth (MSNet2D's learned per-shift volume; oneDNN's 2D kernels are much faster there).
* **Channels-last layouts** (``channels_last`` for 2D, ``channels_last_3d`` for 3D convolutions): the
  oneDNN kernels read NHWC / NDHWC without reordering the tensors at every call.
* **3D convolutions always on oneDNN** (:class:`OneDNNConv3d`): for a batch of one, PyTorch runs a
  convolution on its native im2col kernel when ``N * C * D * H <= 20480``, a threshold meant for 4D inputs
  that sends whole cost volumes there (IGEV's and PSMNet's coarse levels at KITTI size: 5-9x slower);
  the transposed ones too (:class:`OneDNNConvTranspose3d`; PSMNet's coarsest hourglass level).

The full-resolution regression is the other cost at inference; :meth:`SGStereoModel.disparity_and_uncertainty`
computes it in bands of rows (:func:`sg_stereo.ops.regress_moments`; trilinear as a bilinear upsampling and
one matrix product over the bins), equal to the whole-image soft-argmax up to float rounding. The optimised
copy is for ``eval()`` only: folded BatchNorm cannot train.
"""

from __future__ import annotations

import copy

import torch
from torch import nn
from torch.nn.utils.fusion import fuse_conv_bn_eval

from .cpu import cpu_has_native_bf16  # re-exported: its one home is sg_stereo/cpu.py

__all__ = ["OneDNNConv3d", "OneDNNConvTranspose3d", "auto_dtype", "cpu_has_native_bf16", "conv3d_on_onednn", "fold_batchnorm",
           "optimize_for_inference", "use_channels_last"]

_CONVS = (nn.Conv2d, nn.Conv3d, nn.ConvTranspose2d, nn.ConvTranspose3d)
_NORMS = (nn.BatchNorm2d, nn.BatchNorm3d)


def fold_batchnorm(module: nn.Module) -> int:
    """Fold every eval-mode ``BatchNorm`` that directly follows a convolution inside an ``nn.Sequential``
    into that convolution (in place; the BatchNorm becomes ``nn.Identity``), and ask every submodule that
    defines ``fold_batchnorm()`` (a block that applies its own conv and BatchNorm in ``forward``, such as
    IGEV's ``BasicConv``) to fold itself. Returns how many were folded."""
    folded = 0
    for block in module.modules():
        if block is not module and callable(getattr(block, "fold_batchnorm", None)):
            folded += int(block.fold_batchnorm())
    for parent in module.modules():
        if not isinstance(parent, nn.Sequential):
            continue
        names = list(parent._modules)
        for first, second in zip(names, names[1:]):
            conv, norm = parent._modules[first], parent._modules[second]
            if type(conv) in _CONVS and type(norm) in _NORMS and norm.track_running_stats and not norm.training:
                transposed = isinstance(conv, (nn.ConvTranspose2d, nn.ConvTranspose3d))
                parent._modules[first] = fuse_conv_bn_eval(conv, norm, transpose=transposed)
                parent._modules[second] = nn.Identity()
                folded += 1
    return folded


class DepthWindowConv(nn.Module):
    """A ``Conv3d`` with ``kernel_size[0] == stride[0]`` and no depth padding, computed as a ``Conv2d``.

    ``[B, C, D, H, W] -> [B, C_out, D / k_d, H', W']``: every output depth ``o`` sees only input depths
    ``o k_d .. o k_d + k_d - 1``; folding those into channels (order ``(c, k)``, as the weight's
    ``[C_out, C, k_d, k_h, k_w]`` flattens) gives the same sums.
    """

    def __init__(self, conv: nn.Conv3d) -> None:
        super().__init__()
        c_out, c_in, kd, kh, kw = conv.weight.shape
        self.depth = kd
        self.conv = nn.Conv2d(c_in * kd, c_out, (kh, kw), stride=conv.stride[1:], padding=conv.padding[1:],
                              bias=conv.bias is not None)
        self.conv.weight.data = conv.weight.data.reshape(c_out, c_in * kd, kh, kw).clone()
        if conv.bias is not None:
            self.conv.bias.data = conv.bias.data.clone()

    @staticmethod
    def applies(conv: nn.Module) -> bool:
        return (type(conv) is nn.Conv3d and conv.kernel_size[0] == conv.stride[0] > 1 and conv.padding[0] == 0
                and conv.groups == 1 and conv.dilation == (1, 1, 1) and conv.padding_mode == "zeros")

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, c, d, h, w = x.shape
        out_depth = d // self.depth
        x = x[:, :, : out_depth * self.depth].reshape(b, c, out_depth, self.depth, h, w)
        x = x.permute(0, 2, 1, 3, 4, 5).reshape(b * out_depth, c * self.depth, h, w)
        y = self.conv(x)  # [B * D', C_out, H', W']
        return y.reshape(b, out_depth, *y.shape[1:]).transpose(1, 2)


def depth_windows_as_2d(module: nn.Module) -> int:
    """Replace every depth-strided ``Conv3d`` (see :class:`DepthWindowConv`) in place; returns how many."""
    replaced = 0
    for parent in list(module.modules()):
        for name, child in list(parent.named_children()):
            if DepthWindowConv.applies(child):
                setattr(parent, name, DepthWindowConv(child))
                replaced += 1
    return replaced


def _onednn_applies(conv: nn.Module, x: torch.Tensor) -> bool:
    """Whether the oneDNN wrappers below compute this call themselves: float32 on the CPU."""
    return x.device.type == "cpu" and x.dtype == torch.float32 and conv.weight.dtype == torch.float32


def _onednn_layout(conv: nn.Module, x: torch.Tensor) -> torch.Tensor:
    """``x`` in the layout of ``conv``'s weight (channels-last 3D where the weight is)."""
    if conv.weight.is_contiguous(memory_format=torch.channels_last_3d):
        return x.contiguous(memory_format=torch.channels_last_3d)
    return x


class OneDNNConv3d(nn.Module):
    """A ``Conv3d`` that runs on oneDNN (``aten::mkldnn_convolution``) for float32 CPU inputs of any size,
    and as the original convolution otherwise (bfloat16, whose oneDNN path needs AVX-512 or AVX-NE-CONVERT
    and is PyTorch's to choose; float64; other devices).

    ``[B, C, D, H, W] -> [B, C_out, D', H', W']``, the same sums as the wrapped convolution (float rounding
    aside). PyTorch's own choice sends a batch-one input with ``N * C * D * H <= 20480`` to its native kernel
    whatever ``W`` is; at IGEV's ``[1, 16, 24, 48, 156]`` that kernel takes 0.31 s against 0.03-0.04 s on
    oneDNN (2-core AMD EPYC, ``docs/performance.md``).
    """

    def __init__(self, conv: nn.Conv3d) -> None:
        super().__init__()
        self.conv = conv

    @staticmethod
    def applies(conv: nn.Module) -> bool:
        return (type(conv) is nn.Conv3d and conv.padding_mode == "zeros" and not isinstance(conv.padding, str)
                and torch.backends.mkldnn.is_available())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        conv = self.conv
        if not _onednn_applies(conv, x):
            return conv(x)
        x = _onednn_layout(conv, x)
        return torch.ops.aten.mkldnn_convolution(x, conv.weight, conv.bias, list(conv.padding), list(conv.stride),
                                                 list(conv.dilation), conv.groups)


def _has_mkldnn_op(name: str) -> bool:
    try:
        getattr(torch.ops.mkldnn, name)
    except (AttributeError, RuntimeError):
        return False
    return True


class OneDNNConvTranspose3d(nn.Module):
    """A ``ConvTranspose3d`` that runs on oneDNN for float32 CPU inputs of any size (PyTorch's
    ``mkldnn._convolution_transpose_pointwise``, with no post-op), and as the original otherwise.

    ``[B, C, D, H, W] -> [B, C_out, D', H', W']``. The same size rule as for :class:`OneDNNConv3d` sends
    PSMNet's coarsest hourglass level (``[1, 64, 12, 24, 78]`` at 384x1248, ``N * C * D * H = 18432``) to
    ``slow_conv_transpose3d``: 0.17 s a call against 0.06-0.09 s on oneDNN (2-core AMD EPYC). A call that
    passes ``output_size`` runs the original.
    """

    def __init__(self, conv: nn.ConvTranspose3d) -> None:
        super().__init__()
        self.conv = conv

    @staticmethod
    def applies(conv: nn.Module) -> bool:
        return (type(conv) is nn.ConvTranspose3d and conv.padding_mode == "zeros" and torch.backends.mkldnn.is_available()
                and _has_mkldnn_op("_convolution_transpose_pointwise"))

    def forward(self, x: torch.Tensor, output_size: list[int] | None = None) -> torch.Tensor:
        conv = self.conv
        if output_size is not None or not _onednn_applies(conv, x):
            return conv(x, output_size)
        x = _onednn_layout(conv, x)
        return torch.ops.mkldnn._convolution_transpose_pointwise(
            x, conv.weight, conv.bias, list(conv.padding), list(conv.output_padding), list(conv.stride),
            list(conv.dilation), conv.groups, "none", [], "")


def conv3d_on_onednn(module: nn.Module) -> int:
    """Wrap every plain ``Conv3d`` in :class:`OneDNNConv3d` and every ``ConvTranspose3d`` in
    :class:`OneDNNConvTranspose3d` (in place); returns how many."""
    wrapped = 0
    for parent in list(module.modules()):
        if isinstance(parent, (OneDNNConv3d, OneDNNConvTranspose3d)):
            continue
        for name, child in list(parent.named_children()):
            for wrapper in (OneDNNConv3d, OneDNNConvTranspose3d):
                if wrapper.applies(child):
                    setattr(parent, name, wrapper(child))
                    wrapped += 1
    return wrapped


def _to_channels_last(module: nn.Module, inputs: tuple) -> tuple:
    x = inputs[0]
    fmt = torch.channels_last if x.dim() == 4 else torch.channels_last_3d
    if x.dim() in (4, 5) and not x.is_contiguous(memory_format=fmt):
        return (x.contiguous(memory_format=fmt), *inputs[1:])
    return inputs


def use_channels_last(module: nn.Module, dims: tuple[int, ...] = (2, 3)) -> int:
    """Store the weights of the ``dims``-D convolutions (2: ``Conv2d``, 3: ``Conv3d``, transposed too)
    channels-last and make their inputs channels-last (a forward pre-hook, a no-op when the input
    already is); the layout then flows through the element-wise layers. Returns how many were switched."""
    switched = 0
    for conv in module.modules():
        if type(conv) in _CONVS and conv.weight.dim() - 2 in dims:
            fmt = torch.channels_last if conv.weight.dim() == 4 else torch.channels_last_3d
            conv.weight.data = conv.weight.data.contiguous(memory_format=fmt)
            conv.register_forward_pre_hook(_to_channels_last)
            switched += 1
    return switched


def optimize_for_inference(model, fold: bool = True, channels_last: bool = True):
    """An ``eval()`` copy of ``model`` (an :class:`~sg_stereo.SGStereoModel`) with BatchNorm folded,
    depth-strided 3D convolutions as 2D ones, channels-last convolutions (of the dimensions the backbone's
    ``channels_last_dims`` names; measured per backbone) and every 3D convolution on oneDNN; ``model``
    itself is left unchanged. The copy is marked ``is_inference_optimized`` and refuses ``train()``."""
    optimized = copy.deepcopy(model).eval()
    if fold:
        fold_batchnorm(optimized)
    depth_windows_as_2d(optimized)
    if channels_last:
        use_channels_last(optimized, getattr(model, "channels_last_dims", (2, 3)))
    conv3d_on_onednn(optimized)
    for p in optimized.parameters():
        p.requires_grad_(False)
    optimized.is_inference_optimized = True
    return optimized


def auto_dtype(device: torch.device | str) -> torch.dtype:
    """The dtype ``StereoPredictor(dtype="auto")`` runs in: bfloat16 on a CUDA device that supports it and
    on a CPU with native bf16, float32 everywhere else."""
    device = torch.device(device)
    if device.type == "cuda":
        return torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float16
    if device.type == "cpu" and cpu_has_native_bf16():
        return torch.bfloat16
    return torch.float32
