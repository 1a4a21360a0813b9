"""Image loading: paths, PIL images, numpy arrays and tensors to ``float32 [3, H, W]`` in 0..255.

One image is any of:

* a path (``str`` / ``os.PathLike``) to any format OpenCV decodes;
* a ``PIL.Image.Image`` (any mode: converted to RGB);
* a numpy array ``[H, W]`` (grey), ``[H, W, 1]``, ``[H, W, 3]`` (RGB) or ``[H, W, 4]`` (RGBA, alpha
  dropped);
* a torch tensor ``[H, W]``, ``[1, H, W]`` or ``[3, H, W]`` (RGB); a ``[B, 3, H, W]`` (or
  ``[B, 1, H, W]``) tensor is a batch of ``B`` images.

Value ranges: ``uint8`` is 0..255 and ``uint16`` 0..65535 (rescaled to 0..255); other integer types
must hold values in 0..255. Floating-point images are, with ``value_range="auto"`` (the default),
taken as 0..1 when their maximum is ``<= 1`` and as 0..255 otherwise (so a very dark 0..255 image
whose maximum is ``<= 1`` would be misread: pass ``value_range="0-255"`` or ``"0-1"`` to be
explicit). Grey images are repeated to three channels. NaN/inf values, empty images, arrays that are
not images, pairs of different sizes and unreadable files raise ``ValueError`` / ``TypeError``
naming the problem (and the file).
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np
import torch

__all__ = ["VALUE_RANGES", "ImageInput", "check_value_range", "is_batch", "load_image", "load_pair", "split_images"]

ImageInput = str | os.PathLike | np.ndarray | torch.Tensor | Any

VALUE_RANGES = ("auto", "0-1", "0-255")


def check_value_range(value_range: str) -> str:
    if value_range not in VALUE_RANGES:
        raise ValueError(f"value_range must be one of {VALUE_RANGES}, got {value_range!r}")
    return value_range


def _is_pil(x: Any) -> bool:
    return type(x).__module__.startswith("PIL.") and hasattr(x, "convert") and hasattr(x, "mode")


def is_batch(x: Any) -> bool:
    """A list/tuple of images, or a 4-D tensor ``[B, C, H, W]``."""
    return isinstance(x, (list, tuple)) or (isinstance(x, torch.Tensor) and x.dim() == 4)


def _integer_to_255(t: torch.Tensor, what: str) -> torch.Tensor:
    if t.dtype == torch.uint8:
        return t.float()
    if t.dtype == torch.uint16:
        return t.to(torch.int32).to(torch.float32) * (255.0 / 65535.0)
    t = t.to(torch.float32)
    lo, hi = float(t.min()), float(t.max())
    if lo < 0 or hi > 255:
        raise ValueError(f"{what}: integer images must hold values in 0..255 (or be uint8/uint16), got {lo:g}..{hi:g}")
    return t


def _scale_to_255(t: torch.Tensor, what: str, value_range: str) -> torch.Tensor:
    """Any numeric image tensor -> float32 with values in 0..255 (``value_range`` already checked)."""
    if t.dtype == torch.bool or t.is_complex():
        raise TypeError(f"{what}: images must be real numbers, got dtype {t.dtype}")
    if not t.is_floating_point():
        return _integer_to_255(t, what)
    t = t.to(torch.float32)
    if not bool(torch.isfinite(t).all()):
        n = int((~torch.isfinite(t)).sum())
        raise ValueError(f"{what}: image contains NaN or inf values ({n} of them)")
    lo, hi = float(t.min()), float(t.max())
    if value_range == "auto":
        value_range = "0-1" if hi <= 1.0 else "0-255"
    top = 1.0 if value_range == "0-1" else 255.0
    if lo < 0 or hi > top * (1 + 1e-6):
        raise ValueError(
            f"{what}: float image values {lo:g}..{hi:g} are outside {value_range.replace('-', '..')} "
            "(float images must be 0..1 or 0..255; see value_range)"
        )
    return t * 255.0 if value_range == "0-1" else t


def _numpy_to_chw(a: np.ndarray, what: str) -> torch.Tensor:
    if a.dtype == object or a.dtype.kind not in "buif":
        raise TypeError(f"{what}: expected a numeric image array, got dtype {a.dtype}")
    if a.ndim == 2:
        a = a[:, :, None]
    elif a.ndim == 3:
        if a.shape[2] == 4:
            a = a[:, :, :3]
        elif a.shape[2] not in (1, 3):
            hint = " (this looks like [C, H, W]; numpy images must be [H, W, C] -- transpose it or pass a torch tensor)" if a.shape[0] in (1, 3) else ""
            raise ValueError(f"{what}: a numpy image must be [H, W], [H, W, 1], [H, W, 3] or [H, W, 4], got shape {a.shape}{hint}")
    else:
        raise ValueError(
            f"{what}: a numpy image must be [H, W] or [H, W, 3], got {a.ndim} dimensions {a.shape} "
            "(pass a list of images for a batch)"
        )
    chw = np.ascontiguousarray(a.transpose(2, 0, 1))
    if a.dtype == np.uint16:  # torch's uint16 support is partial: go through int32
        return torch.from_numpy(chw.astype(np.int32)).to(torch.uint16)
    if a.dtype.kind == "u" and a.dtype.itemsize > 1:  # uint32/uint64: no torch equivalent needed
        return torch.from_numpy(chw.astype(np.int64))
    return torch.from_numpy(chw)


def _tensor_to_chw(t: torch.Tensor, what: str) -> torch.Tensor:
    if t.dim() == 2:
        return t.unsqueeze(0)
    if t.dim() == 3:
        if t.shape[0] in (1, 3):
            return t
        hint = " (this looks like [H, W, C]; tensors must be [C, H, W] -- permute it or pass a numpy array)" if t.shape[-1] in (1, 3) else ""
        raise ValueError(f"{what}: an image tensor must be [3, H, W], [1, H, W] or [H, W], got shape {tuple(t.shape)}{hint}")
    raise ValueError(f"{what}: an image tensor must be [3, H, W] or a batch [B, 3, H, W], got shape {tuple(t.shape)}")


def _read_file(path: str | os.PathLike, what: str) -> torch.Tensor:
    if isinstance(path, str) and not path:
        raise ValueError(f"{what}: empty path")
    from ..data.formats import StereoDataError, read_image

    try:
        rgb = read_image(path)
    except StereoDataError as exc:
        raise StereoDataError(f"{what}: cannot read image file: {exc}") from None
    return torch.from_numpy(np.ascontiguousarray(rgb.transpose(2, 0, 1)))


def _to_chw(image: ImageInput, what: str) -> torch.Tensor:
    if isinstance(image, (str, os.PathLike)):
        return _read_file(image, what)
    if _is_pil(image):
        if image.mode in ("I", "I;16", "I;16B", "I;16L", "F"):
            return _numpy_to_chw(np.asarray(image), what)
        return _numpy_to_chw(np.asarray(image.convert("RGB")), what)
    if isinstance(image, np.ndarray):
        return _numpy_to_chw(image, what)
    if isinstance(image, torch.Tensor):
        return _tensor_to_chw(image.detach(), what)
    if image is None:
        raise TypeError(f"{what}: got None instead of an image")
    raise TypeError(f"{what}: expected a path, PIL image, numpy array or torch tensor, got {type(image).__name__}")


def _load(image: ImageInput, what: str, value_range: str) -> torch.Tensor:
    chw = _to_chw(image, what)
    if chw.shape[-1] == 0 or chw.shape[-2] == 0:
        raise ValueError(f"{what}: empty image of size {chw.shape[-1]}x{chw.shape[-2]}")
    chw = _scale_to_255(chw, what, value_range)
    return chw.expand(3, -1, -1) if chw.shape[0] == 1 else chw


def load_image(image: ImageInput, what: str = "image", value_range: str = "auto") -> torch.Tensor:
    """Convert one image (path, PIL image, numpy array or tensor) to ``float32 [3, H, W]`` in 0..255.

    See the module docstring for the accepted forms and value ranges.

    Raises:
        TypeError: not an image type (or a non-numeric dtype).
        ValueError: wrong shape/channels, empty image, NaN/inf, values out of range, unreadable file
            (a :class:`~sg_stereo.data.formats.StereoDataError`, naming the path).
    """
    return _load(image, what, check_value_range(value_range))


def load_pair(left: ImageInput, right: ImageInput, index: int | None = None, value_range: str = "auto",
              checked: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """Load and check one stereo pair: ``(left, right)`` ``float32 [3, H, W]`` in 0..255.

    ``index`` names the pair in error messages (``left[3]``); ``checked=True`` skips the check of
    ``value_range`` (done once by callers that load many pairs).
    """
    if not checked:
        check_value_range(value_range)
    tag = "" if index is None else f"[{index}]"
    lt = _load(left, f"left{tag}", value_range)
    rt = _load(right, f"right{tag}", value_range)
    if lt.shape != rt.shape:
        raise ValueError(
            f"left{tag} and right{tag} images differ in size: {lt.shape[-1]}x{lt.shape[-2]} vs "
            f"{rt.shape[-1]}x{rt.shape[-2]} (W x H); a stereo pair must have the same size"
        )
    return lt, rt


def split_images(images: Any, side: str) -> tuple[list[Any], bool]:
    """``(list of single images, was_batch)`` of a ``left`` or ``right`` argument."""
    if isinstance(images, (list, tuple)):
        if len(images) == 0:
            raise ValueError(f"empty input: the list of {side} images is empty")
        for i, img in enumerate(images):
            if is_batch(img):
                raise ValueError(f"{side}[{i}]: a list must hold single images, got a nested batch")
        return list(images), True
    if isinstance(images, torch.Tensor) and images.dim() == 4:
        if images.shape[0] == 0:
            raise ValueError(f"empty input: the {side} batch tensor has 0 images")
        if images.shape[1] not in (1, 3):
            raise ValueError(f"{side}: a batch tensor must be [B, 3, H, W], got shape {tuple(images.shape)}")
        return list(images.unbind(0)), True
    return [images], False
