"""Outputs of a prediction: the colour map, depth and :class:`PredictionResult`.

``depth = focal_length * baseline / disparity`` (in the unit of ``baseline`` when ``focal_length`` is
in pixels); pixels with ``disparity <= 0`` (the SG range extension allows slightly negative values)
get ``inf`` (infinitely far), NaN stays NaN.

Every option is checked by one function here (:func:`check_colormap`, :func:`check_depth_parameters`)
and :class:`OutputOptions` holds the checked options of one pair, so a caller that makes many
results checks them once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
import torch

__all__ = [
    "COLORMAPS",
    "OutputOptions",
    "PredictionResult",
    "check_colormap",
    "check_depth_parameters",
    "colorize",
    "disparity_to_depth",
    "make_prediction_result",
]

#: Colour maps accepted by :func:`colorize` (OpenCV's ``COLORMAP_*``).
COLORMAPS = {
    "turbo": cv2.COLORMAP_TURBO,
    "magma": cv2.COLORMAP_MAGMA,
    "inferno": cv2.COLORMAP_INFERNO,
    "plasma": cv2.COLORMAP_PLASMA,
    "viridis": cv2.COLORMAP_VIRIDIS,
    "jet": cv2.COLORMAP_JET,
    "bone": cv2.COLORMAP_BONE,
}


@dataclass
class PredictionResult:
    """The prediction for one stereo pair (all arrays at the input image size ``[H, W]``).

    Attributes:
        disparity: ``float32 [H, W]`` left-view disparity in pixels.
        uncertainty: ``float32 [H, W]`` standard deviation (pixels) of the predicted distribution
            over disparity bins (:func:`sg_stereo.ops.uncertainty`); large where the network is unsure.
        colored: ``uint8 [H, W, 3]`` RGB visualisation of ``disparity`` (see :func:`colorize`).
        depth: ``float32 [H, W]`` ``focal_length * baseline / disparity`` (``inf`` where
            ``disparity <= 0``), or ``None`` when ``focal_length`` / ``baseline`` were not given.
        left_image: ``uint8 [H, W, 3]`` RGB left image the prediction was made for (the colours of
            :meth:`point_cloud`), or ``None`` when the result was built without it. With ``rectify=`` it
            is the *rectified* left view, the frame every map of the result is in.
        valid: ``bool [H, W]`` from the left-right consistency check (``lr_check=True``,
            :mod:`sg_stereo.inference.consistency`): True where the left and right views' disparities agree;
            ``None`` without the check.
        rectification: the :class:`~sg_stereo.rectify.RectifiedPair` the prediction was made on
            (``rectify=``), with the rectified views and, from a calibration, the rectified intrinsics and
            baseline; ``None`` for a pair predicted as given.
    """

    disparity: np.ndarray
    uncertainty: np.ndarray
    colored: np.ndarray
    depth: np.ndarray | None = None
    left_image: np.ndarray | None = None
    valid: np.ndarray | None = None
    rectification: Any = None

    def point_cloud(self, fx: float | None = None, fy: float | None = None, cx: float | None = None,
                    cy: float | None = None, baseline: float | None = None, doffs: float = 0.0,
                    max_depth: float | None = None):
        """The left view's 3D points: a :class:`~sg_stereo.inference.pointcloud.PointCloud` (``xyz`` float32
        ``[N, 3]`` in the unit of ``baseline``, ``rgb`` uint8 ``[N, 3]`` from :attr:`left_image`).

        ``Z = fx * baseline / (disparity + doffs)``, ``X = (u - cx) Z / fx``, ``Y = (v - cy) Z / fy`` (pixel
        ``(u, v)`` = (column, row)); pixels with a non-finite disparity, ``disparity + doffs <= 0``,
        ``Z > max_depth`` or, after a left-right check, ``valid`` False are dropped, the others kept in
        row-major order. ``write_ply(path)`` saves it. Without ``fx`` (and the rest), the intrinsics,
        baseline and ``doffs`` of a calibrated rectification (:attr:`rectification`) are used.
        """
        from .pointcloud import disparity_to_point_cloud

        if fx is None:
            calib = None if self.rectification is None else self.rectification.calibration
            if calib is None:
                raise ValueError("point_cloud needs fx, fy, cx, cy and baseline (the result has no calibrated "
                                 "rectification to take them from)")
            fx, fy, cx, cy, baseline, doffs = calib.fx, calib.fy, calib.cx, calib.cy, calib.baseline, calib.doffs
        missing = [n for n, v in (("fy", fy), ("cx", cx), ("cy", cy), ("baseline", baseline)) if v is None]
        if missing:
            raise ValueError(f"point_cloud: {', '.join(missing)} missing (give fx, fy, cx, cy and baseline)")
        disparity = self.disparity if self.valid is None else np.where(self.valid, self.disparity, np.nan)
        return disparity_to_point_cloud(disparity, fx, fy, cx, cy, baseline, doffs=doffs, max_depth=max_depth,
                                        image=self.left_image)

    @property
    def size(self) -> tuple[int, int]:
        """``(H, W)``."""
        return tuple(self.disparity.shape)  # type: ignore[return-value]

    def to_dict(self) -> dict[str, np.ndarray | None]:
        """``{"disparity", "uncertainty", "colored", "depth"}`` (what the pipeline returns), and ``"valid"``
        after a left-right check."""
        out = {"disparity": self.disparity, "uncertainty": self.uncertainty, "colored": self.colored, "depth": self.depth}
        if self.valid is not None:
            out["valid"] = self.valid
        return out


# ============================================================================================
# Checks
# ============================================================================================
def check_colormap(colormap: str) -> str:
    if colormap not in COLORMAPS:
        raise ValueError(f"colormap must be one of {sorted(COLORMAPS)}, got {colormap!r}")
    return colormap


def _positive_number(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name} must be a number, got {type(value).__name__}")
    value = float(value)
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a positive finite number, got {value}")
    return value


def check_depth_parameters(focal_length: Any, baseline: Any) -> tuple[float, float] | None:
    """``(focal_length, baseline)`` as positive floats, or ``None`` when neither is given."""
    if (focal_length is None) != (baseline is None):
        raise ValueError("depth needs both focal_length and baseline (got only one)")
    if focal_length is None:
        return None
    return _positive_number("focal_length", focal_length), _positive_number("baseline", baseline)


@dataclass(frozen=True)
class OutputOptions:
    """Checked output options of one pair; build it with :meth:`create`."""

    colormap: str = "turbo"
    color_range: tuple[float, float] | None = None
    depth: tuple[float, float] | None = None

    @classmethod
    def create(cls, focal_length: Any = None, baseline: Any = None, colormap: str = "turbo",
               color_range: tuple[float, float] | None = None) -> OutputOptions:
        return cls(check_colormap(colormap), color_range, check_depth_parameters(focal_length, baseline))

    def with_depth(self, focal_length: Any, baseline: Any) -> OutputOptions:
        """The same colour options with other depth parameters (checked)."""
        return OutputOptions(self.colormap, self.color_range, check_depth_parameters(focal_length, baseline))


# ============================================================================================
# Colour and depth
# ============================================================================================
def _apply_colormap(v: np.ndarray, vmin: float | None, vmax: float | None, colormap: str) -> np.ndarray:
    if v.ndim != 2:
        raise ValueError(f"colorize expects a [H, W] map, got shape {v.shape}")
    finite = np.isfinite(v)
    vals = v[finite]
    if vmin is None:
        vmin = 0.0 if vals.size == 0 or vals.max() > 0 else float(vals.min())
    if vmax is None:
        vmax = float(np.percentile(vals, 99)) if vals.size else vmin + 1.0
    if not (math.isfinite(vmin) and math.isfinite(vmax)):
        raise ValueError(f"colorize: vmin and vmax must be finite, got {vmin}, {vmax}")
    if vmax <= vmin:
        vmax = vmin + 1e-6 if vals.size == 0 or vals.max() <= vmin else float(vals.max())
    t = np.clip((np.where(finite, v, vmin) - vmin) / (vmax - vmin), 0.0, 1.0)
    u8 = np.round(t * 255.0).astype(np.uint8)
    bgr = cv2.applyColorMap(u8, COLORMAPS[colormap])
    rgb = np.ascontiguousarray(bgr[:, :, ::-1])
    rgb[~finite] = 0
    return rgb


def colorize(
    values: np.ndarray | torch.Tensor,
    vmin: float | None = None,
    vmax: float | None = None,
    colormap: str = "turbo",
) -> np.ndarray:
    """Colour a disparity (or uncertainty) map.

    Args:
        values: ``[H, W]`` map.
        vmin: value mapped to the first colour (default ``0``, or the minimum if the map is all
            negative).
        vmax: value mapped to the last colour (default: the 99th percentile of the finite values,
            a robust per-image range; pass a fixed value, e.g. ``max_disp``, to compare images).
        colormap: one of :data:`COLORMAPS` (``"turbo"``, ``"magma"``, ...).

    Returns:
        ``uint8 [H, W, 3]`` **RGB**; non-finite values are black.
    """
    check_colormap(colormap)
    v = values.detach().float().cpu().numpy() if isinstance(values, torch.Tensor) else np.asarray(values, dtype=np.float32)
    return _apply_colormap(v, vmin, vmax, colormap)


def _depth(disparity: np.ndarray, focal_length: float, baseline: float) -> np.ndarray:
    d = np.asarray(disparity, dtype=np.float64)
    depth = np.full(d.shape, np.inf)
    pos = d > 0
    depth[pos] = focal_length * baseline / d[pos]
    depth[np.isnan(d)] = np.nan
    return depth.astype(np.float32)


def disparity_to_depth(disparity: np.ndarray, focal_length: float, baseline: float) -> np.ndarray:
    """``depth = focal_length * baseline / disparity`` as float32.

    ``focal_length`` in pixels and ``baseline`` in metres give metres. Pixels with ``disparity <= 0``
    get ``inf``; NaN disparities give NaN.
    """
    return _depth(disparity, _positive_number("focal_length", focal_length), _positive_number("baseline", baseline))


def _as_float32(x: torch.Tensor | np.ndarray) -> np.ndarray:
    a = x.numpy() if isinstance(x, torch.Tensor) else np.asarray(x)
    return np.ascontiguousarray(a, dtype=np.float32)


def _as_rgb_uint8(image: torch.Tensor | np.ndarray | None) -> np.ndarray | None:
    """A ``[3, H, W]`` (tensor/array) or ``[H, W, 3]`` image with values 0..255 as ``uint8 [H, W, 3]``."""
    if image is None:
        return None
    a = image.detach().cpu().numpy() if isinstance(image, torch.Tensor) else np.asarray(image)
    if a.ndim == 3 and a.shape[0] == 3 and a.shape[-1] != 3:
        a = a.transpose(1, 2, 0)
    if a.dtype != np.uint8:
        a = np.clip(np.rint(a), 0, 255).astype(np.uint8)
    return np.ascontiguousarray(a)


def make_prediction_result(disparity: torch.Tensor | np.ndarray, uncertainty: torch.Tensor | np.ndarray,
                           options: OutputOptions, left_image: torch.Tensor | np.ndarray | None = None,
                           valid: torch.Tensor | np.ndarray | None = None, rectification: Any = None) -> PredictionResult:
    """The :class:`PredictionResult` of ``[H, W]`` CPU maps with checked options (``left_image``: 0..255,
    ``[3, H, W]`` or ``[H, W, 3]``, kept as ``uint8 [H, W, 3]``; ``valid``: a bool mask)."""
    d, u = _as_float32(disparity), _as_float32(uncertainty)
    vmin, vmax = (None, None) if options.color_range is None else options.color_range
    colored = _apply_colormap(d, vmin, vmax, options.colormap)
    depth = None if options.depth is None else _depth(d, *options.depth)
    if valid is not None:
        valid = np.ascontiguousarray(valid.cpu().numpy() if isinstance(valid, torch.Tensor) else valid, dtype=bool)
    return PredictionResult(disparity=d, uncertainty=u, colored=colored, depth=depth, left_image=_as_rgb_uint8(left_image),
                            valid=valid, rectification=rectification)
