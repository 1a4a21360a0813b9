"""What generator version 3 adds to the scenes: thin structures, curved surfaces, textureless and repeated
textures, and the camera effects of real pairs.

* **Thin structures** (shape kinds ``"lattice"`` and ``"strip"``, :func:`lattice_contains`,
  :func:`strip_contains`): a lattice is a rotated grid of bars (a fence when one bar family is absent, a
  grille with square holes when both are present) inside an elliptical or rectangular outline; a strip is a
  long rotated bar, a wire or a pole, 1.5-4 px wide. The background shows through the holes, so every bar has
  depth edges on both sides.
* **Curved surfaces** (:func:`curved_disparity`): a surface's disparity may add quadratic terms,
  ``d = a*x + b*y + c + k*(x - px)**2 + m*(y - py)**2`` (cylinders and bowls); the right view then solves a
  quadratic per pixel (:func:`right_disparity`). The curvature is bounded so that ``x - d(x, y)`` stays
  increasing over the surface: each right-view point sees at most one point of it.
* **Textureless and repeated-pattern regions** (:func:`flat_texture`, :func:`periodic_texture`).
* **Camera effects** (:func:`camera_effects`): vignetting, defocus, sensor noise, JPEG compression and a
  sub-pixel vertical misalignment of the right view (|shift| <= 0.5 px, as an imperfect rectification
  leaves it). They change the images only; the ground truth stays that of the ideal rectified pair.

This module holds the formulas only (numpy and OpenCV); :mod:`.scenes` builds the surfaces from them and
:mod:`.render` renders them.
"""

from __future__ import annotations

import math
from typing import Optional

import cv2
import numpy as np

#: Shape kinds of the thin structures.
THIN_KINDS = ("lattice", "strip")
#: Largest vertical misalignment of the right view (px) that :func:`camera_effects` applies.
MAX_VERTICAL_SHIFT = 0.5


# ============================================================================================
# Thin structures
# ============================================================================================
def _rotate(du: np.ndarray, dv: np.ndarray, theta: float) -> tuple[np.ndarray, np.ndarray]:
    c, s = math.cos(theta), math.sin(theta)
    return du * c + dv * s, -du * s + dv * c


def lattice_contains(du: np.ndarray, dv: np.ndarray, params: tuple) -> np.ndarray:
    """Inside a lattice centred at the origin: ``params = (theta, rx, ry, round_outline, period_p, width_p,
    period_q, width_q)``. Bars of width ``width_p`` repeat every ``period_p`` along the rotated ``p`` axis
    (``period_p = 0``: no such bars), likewise along ``q``; the outline is the ellipse (``round_outline``) or
    the rectangle of half-axes ``rx, ry``."""
    theta, rx, ry, round_outline, period_p, width_p, period_q, width_q = params
    p, q = _rotate(du, dv, theta)
    outline = (p / rx) ** 2 + (q / ry) ** 2 <= 1.0 if round_outline else (np.abs(p) <= rx) & (np.abs(q) <= ry)
    bars = np.zeros(np.broadcast(p, q).shape, dtype=bool)
    if period_p:
        bars |= np.mod(p + rx, period_p) < width_p
    if period_q:
        bars |= np.mod(q + ry, period_q) < width_q
    return outline & bars


def strip_contains(du: np.ndarray, dv: np.ndarray, params: tuple) -> np.ndarray:
    """Inside a straight bar centred at the origin: ``params = (theta, half_length, half_width)``."""
    theta, half_length, half_width = params
    p, q = _rotate(du, dv, theta)
    return (np.abs(p) <= half_length) & (np.abs(q) <= half_width)


def random_lattice_params(rng: np.random.Generator, radius: float) -> tuple:
    """A fence (one bar family) or a grille (two), bars 1.5-5 px wide every 6-28 px."""
    theta = rng.uniform(0, np.pi) if rng.random() < 0.5 else rng.choice([0.0, np.pi / 2]) + rng.uniform(-0.15, 0.15)
    rx, ry = radius * rng.uniform(0.6, 1.0), radius * rng.uniform(0.5, 1.0)

    def family() -> tuple[float, float]:
        width = rng.uniform(1.5, 5.0)
        return float(rng.uniform(max(6.0, 2.2 * width), 28.0)), float(width)

    period_p, width_p = family()
    period_q, width_q = family() if rng.random() < 0.5 else (0.0, 0.0)
    return (float(theta), float(rx), float(ry), bool(rng.random() < 0.4), period_p, width_p, period_q, width_q)


def random_strip_params(rng: np.random.Generator, length: float) -> tuple:
    """A wire or a pole: 1.5-4 px wide, ``length`` long, any angle (a third of them near vertical)."""
    theta = rng.uniform(0, np.pi) if rng.random() < 0.67 else np.pi / 2 + rng.uniform(-0.2, 0.2)
    return (float(theta), float(length) / 2, float(rng.uniform(0.75, 2.0)))


# ============================================================================================
# Curved surfaces
# ============================================================================================
def curved_disparity(x: np.ndarray, y: np.ndarray, plane: tuple, curve: Optional[tuple]) -> np.ndarray:
    """Left-view disparity ``a*x + b*y + c (+ k*(x - px)**2 + m*(y - py)**2)``; ``plane = (a, b, c)``,
    ``curve = (k, m, px, py)`` or ``None`` (a plane)."""
    a, b, c = plane
    d = a * x + b * y + c
    if curve is not None:
        k, m, px, py = curve
        d = d + k * (x - px) ** 2 + m * (y - py) ** 2
    return d


def right_disparity(xr: np.ndarray, y: np.ndarray, plane: tuple, curve: Optional[tuple]) -> np.ndarray:
    """The surface's disparity seen from the right view at ``(xr, y)``: the ``d`` with ``xr = x - d(x, y)``.

    A plane gives ``(a*xr + b*y + c) / (1 - a)``. With curvature, ``x`` solves
    ``k*x**2 + B*x + C = 0`` (``B = a - 2*k*px - 1``, ``C = k*px**2 + b*y + c + m*(y - py)**2 + xr``) on the
    branch where ``x - d`` increases (``2*k*x + B < 0``): ``x = 2*C / (-B + sqrt(B**2 - 4*k*C))``, stable as
    ``k -> 0``. ``-inf`` where the surface does not reach ``xr`` (no real root)."""
    a, b, c = plane
    if curve is None:
        return (a * xr + b * y + c) / (1.0 - a)
    k, m, px, py = curve
    big_b = a - 2.0 * k * px - 1.0
    big_c = k * px * px + b * y + c + m * (y - py) ** 2 + xr
    disc = big_b * big_b - 4.0 * k * big_c
    with np.errstate(invalid="ignore", divide="ignore"):
        x = 2.0 * big_c / (-big_b + np.sqrt(disc))
    return np.where(disc >= 0, x - xr, -np.inf)


def random_curve(rng: np.random.Generator, a: float, cx: float, cy: float, extent: float, depth: float) -> tuple:
    """Curvature ``(k, m, px, py)`` for a surface of half-extent ``extent`` around ``(cx, cy)``: a bulge or a
    hollow of up to ``depth`` px at the edges, bounded so that ``|a| + 2*|k|*extent < 0.6`` (``x - d``
    stays increasing: one right-view point per surface point)."""
    kmax = max(0.0, (0.6 - abs(a)) / (2.0 * extent))
    k = float(np.clip(rng.uniform(-1, 1) * depth / extent ** 2, -kmax, kmax))
    m = float(rng.uniform(-1, 1) * depth / extent ** 2) if rng.random() < 0.6 else 0.0
    return (k, m, float(cx + rng.uniform(-0.3, 0.3) * extent), float(cy + rng.uniform(-0.3, 0.3) * extent))


# ============================================================================================
# Textureless and repeated textures
# ============================================================================================
def flat_texture(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """An almost uniform colour (a weak smooth shading, no detail): ``float32 [h, w, 3]`` in 0..255."""
    colour = rng.uniform(30, 225, size=3).astype(np.float32)
    ramp = (np.linspace(-1, 1, w, dtype=np.float32)[None, :] * rng.uniform(-6, 6)
            + np.linspace(-1, 1, h, dtype=np.float32)[:, None] * rng.uniform(-6, 6))
    return np.clip(colour[None, None, :] + ramp[..., None], 0, 255).astype(np.float32)


def periodic_texture(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """A repeated pattern (stripes, a checkerboard or a grid of dots) with a period of 4-20 px, the
    ambiguity that defeats local matching: ``float32 [h, w, 3]`` in 0..255."""
    period = rng.uniform(4.0, 20.0)
    theta = rng.uniform(0, np.pi)
    y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    p, q = _rotate(x, y, theta)
    kind = rng.integers(3)
    if kind == 0:
        t = 0.5 + 0.5 * np.sin(2 * np.pi * p / period)
    elif kind == 1:
        t = ((np.floor(p / period) + np.floor(q / period)) % 2).astype(np.float32)
    else:
        t = ((np.mod(p, period) - period / 2) ** 2 + (np.mod(q, period) - period / 2) ** 2 < (period / 3.5) ** 2)
        t = t.astype(np.float32)
    lo, hi = rng.uniform(20, 110, size=3), rng.uniform(140, 240, size=3)
    out = lo[None, None, :] + (hi - lo)[None, None, :] * t[..., None]
    return cv2.GaussianBlur(out.astype(np.float32), (0, 0), 0.6)


# ============================================================================================
# Camera effects
# ============================================================================================
def _vignette(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """A radial gain ``1 - v * r**2`` (``r`` 1 at the corners, ``v`` up to 0.35), ``float32 [h, w, 1]``."""
    y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    r2 = ((x - (w - 1) / 2) ** 2 + (y - (h - 1) / 2) ** 2) / (((w - 1) / 2) ** 2 + ((h - 1) / 2) ** 2 + 1e-9)
    return (1.0 - rng.uniform(0.0, 0.35) * r2)[..., None]


def _jpeg(img: np.ndarray, quality: int) -> np.ndarray:
    ok, buf = cv2.imencode(".jpg", np.clip(np.round(img), 0, 255).astype(np.uint8), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:  # pragma: no cover - OpenCV always encodes a uint8 image
        raise RuntimeError("JPEG encoding failed")
    return cv2.imdecode(buf, cv2.IMREAD_UNCHANGED).astype(np.float32)


def camera_effects(rng: np.random.Generator, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray, dict]:
    """The camera effects of generator version 3, on top of the per-view photometric changes.

    Each view gets its own vignetting (half the pairs) and defocus (a fifth: Gaussian blur, sigma 0.5-1.2
    px); the right view is shifted vertically by up to :data:`MAX_VERTICAL_SHIFT` px (bilinear, border
    replicated; the shift is drawn for every pair, up to 0.5 px on a third of them, up to 0.15 px
    otherwise); sensor noise; then both views are JPEG-compressed at one quality (55-95) in 60 % of the pairs.
    ``float32 [h, w, 3]`` views in 0..255 -> the same, and what was applied (``vertical_shift``,
    ``jpeg_quality`` (``None``: not compressed), ``vignetting``, ``defocus``)."""
    h, w = left.shape[:2]
    applied: dict = {"vignetting": [], "defocus": []}
    views = []
    for img in (left, right):
        vignetting, defocus = bool(rng.random() < 0.5), bool(rng.random() < 0.2)
        if vignetting:
            img = img * _vignette(rng, h, w)
        if defocus:
            img = cv2.GaussianBlur(img, (0, 0), rng.uniform(0.5, 1.2))
        applied["vignetting"].append(vignetting)
        applied["defocus"].append(defocus)
        views.append(img.astype(np.float32))
    left, right = views
    shift = float(rng.uniform(-MAX_VERTICAL_SHIFT, MAX_VERTICAL_SHIFT) * (1.0 if rng.random() < 1 / 3 else 0.3))
    warp = np.float32([[1, 0, 0], [0, 1, shift]])  # the content moves down by `shift` rows
    right = cv2.warpAffine(right, warp, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    sigma = rng.uniform(0.5, 3.0)
    left = left + sigma * rng.standard_normal(left.shape, dtype=np.float32)
    right = right + sigma * rng.standard_normal(right.shape, dtype=np.float32)
    quality = int(rng.integers(55, 96)) if rng.random() < 0.6 else None
    if quality is not None:
        left, right = _jpeg(left, quality), _jpeg(right, quality)
    applied.update(vertical_shift=shift, jpeg_quality=quality)
    return left, right, applied
