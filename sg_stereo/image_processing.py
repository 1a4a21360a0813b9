"""Image preparation for the stereo networks: normalise, pad, unpad.

The one place that knows how a pair of images (float ``[B, 3, H, W]`` tensors with values 0..255)
becomes a network input, used by :class:`~sg_stereo.StereoPredictor`, the ``"stereo-matching"``
pipeline, evaluation and training:

* **normalise** for the backbone (``SGConfig.normalization``): ``"imagenet"`` mean/std on [0, 1]
  (PSMNet, GwcNet, MobileStereoNet) or ``"0-255"``, the raw values (IGEV-Stereo normalises itself);
* **pad at the top and on the right** to a multiple of ``SGConfig.input_multiple`` and to at least
  the model's minimum input size, with ``"replicate"`` (edge pixels repeated, the default) or
  ``"zeros"`` (zeros in the *normalised* images: the official PSMNet/GwcNet/MobileStereoNet KITTI
  test protocol). Top/right padding never changes the disparity of a pixel: both images are padded
  alike and the cost volume only looks left;
* **unpad** any network output ``[..., H + top, W + right]`` back to ``[..., H, W]``.

:class:`StereoImageProcessor` bundles the settings of one model (as a transformers image processor
does)::

    processor = StereoImageProcessor.from_model(model, padding_mode="zeros")
    left_in, right_in, padding = processor.preprocess(left, right)   # [B, 3, H', W'] each
    out = model(left_in, right_in)
    disparity = processor.postprocess(out.disparity, padding)          # [B, H, W]
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np
import torch
import torch.nn.functional as F

__all__ = [
    "IMAGENET_MEAN",
    "IMAGENET_STD",
    "NORMALIZATION_MODES",
    "PADDING_MODES",
    "Padding",
    "StereoImageProcessor",
    "denormalize",
    "normalize",
    "normalize_hwc",
    "pad",
    "padded_size",
    "unpad",
]

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
NORMALIZATION_MODES = ("imagenet", "0-255")
PADDING_MODES = ("replicate", "zeros")


# --------------------------------------------------------------------------------------------------
# Normalisation


def _check_mode(func: str, mode: str) -> None:
    if mode not in NORMALIZATION_MODES:
        raise ValueError(f"{func}: mode must be one of {NORMALIZATION_MODES}, got {mode!r}")


def _imagenet_stats(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    shape = (3, 1, 1) if x.dim() == 3 else (1, 3, 1, 1)
    mean = torch.tensor(IMAGENET_MEAN, dtype=x.dtype, device=x.device).view(shape) * 255.0
    std = torch.tensor(IMAGENET_STD, dtype=x.dtype, device=x.device).view(shape) * 255.0
    return mean, std


def normalize(images: torch.Tensor, mode: str = "imagenet") -> torch.Tensor:
    """Normalise images with values 0..255 for a backbone (``SGConfig.normalization``).

    Args:
        images: ``[3, H, W]`` or ``[B, 3, H, W]``, uint8 or float, values 0..255.
        mode: ``"imagenet"``: ``(x / 255 - mean) / std`` with the ImageNet mean/std (PSMNet, GwcNet,
            MobileStereoNet); ``"0-255"``: the values unchanged (IGEV-Stereo normalises itself).

    Returns:
        A float tensor of the same shape (float32 for integer input, else the input's dtype), never a view.
    """
    _check_mode("normalize", mode)
    if images.dim() not in (3, 4) or images.shape[-3] != 3:
        raise ValueError(f"normalize: expected [3, H, W] or [B, 3, H, W], got {tuple(images.shape)}")
    x = images if images.is_floating_point() else images.float()
    if mode == "0-255":
        return x.clone() if x is images else x
    mean, std = _imagenet_stats(x)
    return (x - mean) / std


_MEAN_255 = np.array(IMAGENET_MEAN, dtype=np.float32) * 255.0
_INV_STD_255 = 1.0 / (np.array(IMAGENET_STD, dtype=np.float32) * 255.0)


def normalize_hwc(image: np.ndarray, mode: str = "imagenet") -> torch.Tensor:
    """:func:`normalize` for one numpy image ``[H, W, 3]`` (uint8 or float, 0..255) -> ``float32 [3, H, W]``.

    Computed in numpy: the data loaders use it so that DataLoader workers run no torch intra-op
    threads (slow when workers and the trainer compete for cores). Equal to :func:`normalize` up to
    float32 rounding.
    """
    _check_mode("normalize_hwc", mode)
    x = np.asarray(image, dtype=np.float32)
    if mode == "imagenet":
        x = (x - _MEAN_255) * _INV_STD_255
    return torch.from_numpy(np.ascontiguousarray(x.transpose(2, 0, 1)))


def denormalize(images: torch.Tensor, mode: str = "imagenet") -> torch.Tensor:
    """Inverse of :func:`normalize`: images with values 0..255 (not clipped)."""
    _check_mode("denormalize", mode)
    x = images if images.is_floating_point() else images.float()
    if mode == "0-255":
        return x
    mean, std = _imagenet_stats(x)
    return x * std + mean


# --------------------------------------------------------------------------------------------------
# Padding


class Padding(NamedTuple):
    """Rows added at the top and columns added on the right by :func:`pad`."""

    top: int
    right: int


def padded_size(height: int, width: int, multiple: int, least: int = 0) -> tuple[int, int]:
    """The padded size of an ``H x W`` image: multiples of ``multiple``, each side at least ``least``."""
    return (math.ceil(max(height, least) / multiple) * multiple, math.ceil(max(width, least) / multiple) * multiple)


def pad(images: torch.Tensor, multiple: int, least: int = 0, mode: str = "replicate") -> tuple[torch.Tensor, Padding]:
    """Pad ``[B, C, H, W]`` at the top and on the right to :func:`padded_size`.

    Returns:
        ``(padded, Padding(top, right))``; ``images`` itself when no padding is needed.
    """
    if mode not in PADDING_MODES:
        raise ValueError(f"padding_mode must be one of {PADDING_MODES}, got {mode!r}")
    h, w = images.shape[-2:]
    ph, pw = padded_size(h, w, multiple, least)
    padding = Padding(ph - h, pw - w)
    if padding == (0, 0):
        return images, padding
    if mode == "zeros":
        return F.pad(images, (0, padding.right, padding.top, 0), mode="constant", value=0.0), padding
    return F.pad(images, (0, padding.right, padding.top, 0), mode="replicate"), padding


def unpad(values: torch.Tensor, padding: tuple[int, int]) -> torch.Tensor:
    """Crop the padding of :func:`pad` from ``[..., H + top, W + right]`` (any leading dimensions)."""
    top, right = padding
    return values[..., top:, : values.shape[-1] - right]


# --------------------------------------------------------------------------------------------------
# Processor


class StereoImageProcessor:
    """Normalises and pads stereo pairs for one model, and crops its outputs back.

    Args:
        normalization: ``"imagenet"`` or ``"0-255"`` (``SGConfig.normalization``).
        input_multiple: the network input height and width are multiples of it.
        min_input_size: the network input height and width are at least this.
        padding_mode: ``"replicate"`` or ``"zeros"`` (see the module docstring).
    """

    def __init__(self, normalization: str = "imagenet", input_multiple: int = 16, min_input_size: int = 0,
                 padding_mode: str = "replicate") -> None:
        _check_mode("StereoImageProcessor", normalization)
        if padding_mode not in PADDING_MODES:
            raise ValueError(f"padding_mode must be one of {PADDING_MODES}, got {padding_mode!r}")
        for name, value, low in (("input_multiple", input_multiple, 1), ("min_input_size", min_input_size, 0)):
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
        self.normalization = normalization
        self.input_multiple = input_multiple
        self.min_input_size = min_input_size
        self.padding_mode = padding_mode

    @classmethod
    def from_model(cls, model: Any, padding_mode: str = "replicate") -> StereoImageProcessor:
        """The processor of an :class:`~sg_stereo.SGStereoModel` (its config and minimum input size)."""
        config = model.config
        return cls(config.normalization, config.input_multiple, config.min_input_size, padding_mode)

    def padded_size(self, height: int, width: int) -> tuple[int, int]:
        """The network input size for an ``H x W`` image."""
        return padded_size(height, width, self.input_multiple, self.min_input_size)

    def pad(self, images: torch.Tensor) -> tuple[torch.Tensor, Padding]:
        """Pad normalised ``[B, C, H, W]`` images at the top and on the right."""
        return pad(images, self.input_multiple, self.min_input_size, self.padding_mode)

    def preprocess(self, left: torch.Tensor, right: torch.Tensor, device: torch.device | str | None = None,
                   dtype: torch.dtype | None = None) -> tuple[torch.Tensor, torch.Tensor, Padding]:
        """Network inputs from a batch of same-size pairs.

        Args:
            left, right: ``[B, 3, H, W]`` (or ``[3, H, W]``) images with values 0..255.
            device: move the images there first (default: where they are).
            dtype: the network dtype (normalisation and padding are done in float32 first).

        Returns:
            ``(left, right, padding)``: ``[B, 3, H', W']`` normalised, padded images and the padding.
        """
        if left.shape != right.shape:
            raise ValueError(f"left and right differ in shape: {tuple(left.shape)} vs {tuple(right.shape)}")
        x = torch.cat([left, right], 0) if left.dim() == 4 else torch.stack([left, right])
        x = x.to(device=device, dtype=torch.float32)
        x, padding = self.pad(normalize(x, self.normalization))
        lx, rx = x.to(dtype or torch.float32).chunk(2, 0)
        return lx, rx, padding

    __call__ = preprocess

    def postprocess(self, values: torch.Tensor, padding: tuple[int, int]) -> torch.Tensor:
        """Network output ``[..., H', W']`` cropped back to the input size (:func:`unpad`)."""
        return unpad(values, padding)

    def to_dict(self) -> dict[str, Any]:
        return {"normalization": self.normalization, "input_multiple": self.input_multiple,
                "min_input_size": self.min_input_size, "padding_mode": self.padding_mode}

    def __repr__(self) -> str:
        return f"StereoImageProcessor({', '.join(f'{k}={v!r}' for k, v in self.to_dict().items())})"
