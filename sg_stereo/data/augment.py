"""Augmentation pieces of the training transform (:class:`~sg_stereo.data.transforms.StereoTransform`): the
photometric :class:`ColorJitter` and the resizing of sparse ground truth."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Optional

import numpy as np

__all__ = ["ColorJitter"]

_GRAY = np.array([0.299, 0.587, 0.114], dtype=np.float32)
# RGB <-> YIQ (used for the hue rotation).
_RGB2YIQ = np.array(
    [[0.299, 0.587, 0.114], [0.596, -0.274, -0.322], [0.211, -0.523, 0.312]], dtype=np.float64
)
_YIQ2RGB = np.linalg.inv(_RGB2YIQ)



# ============================================================================================
# Photometric augmentation
# ============================================================================================
@dataclass(frozen=True)
class ColorJitter:
    """Photometric jitter parameters (defaults: IGEV-Stereo / RAFT-Stereo).

    Each factor is drawn uniformly: brightness ``[1 - b, 1 + b]``, contrast ``[1 - c, 1 + c]``,
    saturation in ``saturation`` (a range), hue shift in ``[-hue, hue]`` (fraction of a full
    turn), then ``x = 255 * gain * (x / 255) ** gamma`` with gamma/gain from their ranges. The first
    four are applied in a random order, clipping to 0..255 after each (as torchvision does).
    """

    brightness: float = 0.4
    contrast: float = 0.4
    saturation: tuple[float, float] = (0.0, 1.4)
    hue: float = 0.5 / math.pi
    gamma: tuple[float, float] = (1.0, 1.0)
    gain: tuple[float, float] = (1.0, 1.0)

    def sample_params(self, rng: np.random.Generator) -> dict[str, Any]:
        """Draw one set of jitter parameters."""
        return {
            "order": rng.permutation(4),
            "brightness": rng.uniform(max(0.0, 1 - self.brightness), 1 + self.brightness),
            "contrast": rng.uniform(max(0.0, 1 - self.contrast), 1 + self.contrast),
            "saturation": rng.uniform(*self.saturation),
            "hue": rng.uniform(-self.hue, self.hue),
            "gamma": rng.uniform(*self.gamma),
            "gain": rng.uniform(*self.gain),
        }

    @staticmethod
    def apply(img: np.ndarray, p: dict[str, Any]) -> np.ndarray:
        """Apply parameters ``p`` to ``img`` (``[H, W, 3]``, 0..255). Returns float32 ``[H, W, 3]``."""
        x = img.astype(np.float32, copy=True)
        for op in p["order"]:
            if op == 0 and p["brightness"] != 1.0:
                x *= p["brightness"]
            elif op == 1 and p["contrast"] != 1.0:
                mean = float((x @ _GRAY).mean())
                x = (x - mean) * p["contrast"] + mean
            elif op == 2 and p["saturation"] != 1.0:
                gray = (x @ _GRAY)[:, :, None]
                x = gray + (x - gray) * p["saturation"]
            elif op == 3 and p["hue"] != 0.0:
                theta = 2.0 * math.pi * p["hue"]
                c, s = math.cos(theta), math.sin(theta)
                rot = np.array([[1, 0, 0], [0, c, -s], [0, s, c]], dtype=np.float64)
                m = (_YIQ2RGB @ rot @ _RGB2YIQ).astype(np.float32)
                x = x @ m.T
            np.clip(x, 0.0, 255.0, out=x)
        if p["gamma"] != 1.0 or p["gain"] != 1.0:
            x = 255.0 * p["gain"] * np.power(x / 255.0, p["gamma"])
            np.clip(x, 0.0, 255.0, out=x)
        return x


# ============================================================================================
# Spatial helpers
# ============================================================================================
def _resize_sparse(
    disp: np.ndarray, valid: np.ndarray, extra: Optional[np.ndarray], sx: float, sy: float,
    out_hw: tuple[int, int],
) -> tuple[np.ndarray, np.ndarray, Optional[np.ndarray]]:
    """Rescale a sparse disparity map by scattering its valid points.

    Each valid point ``(x, y)`` moves to ``(round(x * sx), round(y * sy))`` with disparity
    ``d * sx``. When several points land on one pixel the largest disparity (the closest surface)
    wins. ``extra`` (a bool map, e.g. ``valid_noc``) travels with the winning point.

    Returns:
        ``(disp [h, w] float32, valid [h, w] bool, extra [h, w] bool or None)``.
    """
    h, w = out_hw
    ys, xs = np.nonzero(valid)
    d = disp[ys, xs] * sx
    nx = np.round(xs * sx).astype(np.int64)
    ny = np.round(ys * sy).astype(np.int64)
    keep = (nx >= 0) & (nx < w) & (ny >= 0) & (ny < h)
    nx, ny, d = nx[keep], ny[keep], d[keep]
    target = ny * w + nx
    order = np.lexsort((d, target))  # by target, then disparity ascending
    t_sorted = target[order]
    last = np.ones(len(order), dtype=bool)
    if len(order) > 1:
        last[:-1] = t_sorted[1:] != t_sorted[:-1]
    win = order[last]
    out_d = np.zeros(h * w, dtype=np.float32)
    out_v = np.zeros(h * w, dtype=bool)
    out_d[target[win]] = d[win]
    out_v[target[win]] = True
    out_e = None
    if extra is not None:
        e = extra[ys, xs][keep]
        out_e = np.zeros(h * w, dtype=bool)
        out_e[target[win]] = e[win]
        out_e = out_e.reshape(h, w)
    return out_d.reshape(h, w), out_v.reshape(h, w), out_e


def _pad_to(arr: np.ndarray, h: int, w: int) -> np.ndarray:
    ph, pw = max(0, h - arr.shape[0]), max(0, w - arr.shape[1])
    if ph == 0 and pw == 0:
        return arr
    pad = [(0, ph), (0, pw)] + [(0, 0)] * (arr.ndim - 2)
    return np.pad(arr, pad, mode="constant")


