"""Rendering of the synthetic scenes: both views, the exact occlusion mask and photometric camera effects.

Geometry. A plane has the left-view disparity ``d(x, y) = a*x + b*y + c`` (pixel centres at
integer coordinates). A scene point at left column ``x`` appears in the right view at
``x_r = x - d``; substituting gives the same plane in right coordinates,
``d_r(x_r, y) = (a*x_r + b*y + c) / (1 - a)`` (``|a| < 1``). Both views are rendered by
*sampling*: for every pixel of a view and every surface the disparity of the surface at that pixel is
evaluated exactly, the surface covers the pixel if the corresponding left-view coordinate
``u = x`` (left) or ``u = x_r + d_r`` (right) lies inside its shape, and a z-buffer keeps the
largest disparity (the closest surface). The colour is the surface texture at ``(u, y)``; textures
are defined in left-view coordinates, so the left view samples them at integers and the right view
at sub-pixel positions (linear interpolation along x; rows are shared by rectification). The left
ground truth is the visible surface's plane evaluated at the pixel: exact and sub-pixel.

Occlusion (``SyntheticPair.occlusion``), exact from the geometry: a left pixel showing surface ``s``
at disparity ``d`` is occluded when its match ``x_r = x - d`` lies left of the right image
(``x_r < 0``; the right image spans pixel centres ``0 .. W-1``), or when some other surface covers
the right-view point ``(x_r, y)`` with a right-view disparity larger than ``d`` (closer), i.e. that
surface's plane, evaluated in right coordinates at ``x_r``, maps back to a left-view point
``x_r + d_r`` inside its shape. Sub-pixel: it is evaluated at the continuous point ``x_r``, not at
the nearest right pixel.

Photometric differences (``photometric=True``): after rendering, each view independently gets a
gamma, contrast and brightness change, per-channel colour gains, a smooth illumination gradient,
sometimes a Gaussian blur and Gaussian noise. The ground truth is unchanged (the photometric random
numbers are drawn after the scene's, so the geometry of a seed does not depend on this switch).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Sequence, Union

import cv2
import numpy as np

from .scenes import GENERATOR_VERSION, _check_options, _make_scene, _make_scene_v2, _make_scene_v3, _num_objects, _Surface
from .structures import camera_effects


# ============================================================================================
# Views, occlusion, photometric camera effects
# ============================================================================================
def _render(surfaces: Sequence[_Surface], h: int, w: int, view: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Render one view. Returns ``(image float32 [h, w, 3], disparity float64 [h, w], surface index
    int16 [h, w])`` (index -1 where no surface covers the pixel)."""
    zbuf = np.full((h, w), -np.inf, dtype=np.float64)
    ids = np.full((h, w), -1, dtype=np.int16)
    img = np.zeros((h, w, 3), dtype=np.float32)
    for k, s in enumerate(surfaces):
        if s.shape is None:
            x0, x1, y0, y1 = 0, w, 0, h
        else:
            u0, v0, u1, v1 = s.shape.bbox
            if view == "right":  # a point at left column u appears at u - d
                u0, u1 = u0 - s.d_range[1], u1 - s.d_range[0]
            x0, x1 = max(0, int(math.floor(u0))), min(w, int(math.ceil(u1)) + 1)
            y0, y1 = max(0, int(math.floor(v0))), min(h, int(math.ceil(v1)) + 1)
        if x1 <= x0 or y1 <= y0:
            continue
        xs = np.arange(x0, x1, dtype=np.float64)[None, :]
        ys = np.arange(y0, y1, dtype=np.float64)[:, None]
        if view == "left":
            d = s.disparity(xs, ys)
            u = np.broadcast_to(xs, d.shape)
        else:
            d = s.right_disparity(xs, ys)
            u = xs + d
        z = zbuf[y0:y1, x0:x1]
        upd = d > z
        if s.shape is not None:
            upd &= s.shape.contains(u, ys)
        if not upd.any():
            continue
        np.copyto(z, d, where=upd)
        ids[y0:y1, x0:x1][upd] = k
        block = img[y0:y1, x0:x1]
        if view == "left":  # integer texture coordinates: a plain slice of the texture
            tex = s.texture[y0 - s.ty0 : y1 - s.ty0, x0 - s.tx0 : x1 - s.tx0]
            np.copyto(block, tex, where=upd[:, :, None])
        else:
            rows, cols = np.nonzero(upd)
            block[rows, cols] = s.sample(u[rows, cols], y0 + rows)
    return img, zbuf, ids


def _occlusion(surfaces: Sequence[_Surface], disp: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """Exact occlusion of the left view (see the module docstring): ``bool [h, w]``, True where the
    left pixel's scene point is not seen by the right view (outside it, or behind a closer surface)."""
    h, w = disp.shape
    xr = np.arange(w, dtype=np.float64)[None, :] - disp  # match in the right view (continuous)
    occ = ~(xr >= 0.0)  # also catches uncovered pixels (disp = -inf -> xr = +inf is caught below)
    occ |= ids < 0
    tol = 1e-9 * (1.0 + float(np.abs(disp[np.isfinite(disp)]).max(initial=0.0)))
    for k, s in enumerate(surfaces):
        if s.shape is None:
            y0, y1, lo_x, hi_x = 0, h, -np.inf, np.inf
        else:
            u0, v0, u1, v1 = s.shape.bbox
            y0, y1 = max(0, int(math.floor(v0))), min(h, int(math.ceil(v1)) + 1)
            lo_x, hi_x = u0 - s.d_range[1] - 1e-6, u1 - s.d_range[0] + 1e-6  # right-view extent
        if y1 <= y0:
            continue
        sub_x, sub_d = xr[y0:y1], disp[y0:y1]
        cand = ((sub_x >= lo_x) & (sub_x <= hi_x) & (sub_d < s.d_range[1] + 1e-6) & (ids[y0:y1] != k)
                & ~occ[y0:y1])
        if not cand.any():
            continue
        rows, cols = np.nonzero(cand)
        x, y = sub_x[rows, cols], (y0 + rows).astype(np.float64)
        d_r = s.right_disparity(x, y)  # the surface in right coordinates at (x, y)
        hit = d_r > sub_d[rows, cols] + tol
        if s.shape is not None:
            hit &= s.shape.contains(x + d_r, y)
        occ[y0 + rows[hit], cols[hit]] = True
    return occ


def _photometric(rng: np.random.Generator, img: np.ndarray) -> np.ndarray:
    """One view's camera: gamma, contrast, brightness, per-channel gains, a smooth illumination
    gradient, sometimes a Gaussian blur (sigma 0.3-1 px), Gaussian noise (sigma 0-4 grey levels).
    ``float32 [h, w, 3]`` in 0..255 -> the same."""
    h, w = img.shape[:2]
    x = np.clip(img / 255.0, 0.0, 1.0)
    x = x ** math.exp(rng.uniform(math.log(0.85), math.log(1.18)))
    x = (x - 0.5) * rng.uniform(0.87, 1.15) + 0.5 + rng.uniform(-0.06, 0.06)
    gains = rng.uniform(0.88, 1.12, size=3) * rng.uniform(0.9, 1.1)
    gx, gy = rng.uniform(-0.15, 0.15, size=2)
    ramp = (1.0 + gx * (np.arange(w, dtype=np.float32) / max(w - 1, 1) - 0.5)[None, :]
            + gy * (np.arange(h, dtype=np.float32) / max(h - 1, 1) - 0.5)[:, None])
    x = x.astype(np.float32) * (ramp[..., None] * gains.astype(np.float32)) * 255.0
    if rng.random() < 0.3:
        x = cv2.GaussianBlur(x, (0, 0), rng.uniform(0.3, 1.0))
    sigma = rng.uniform(0.0, 4.0)
    x = x + sigma * rng.standard_normal(x.shape, dtype=np.float32)
    return x


# ============================================================================================
# Stereo pairs
# ============================================================================================
@dataclass
class SyntheticPair:
    """One rendered stereo pair.

    Attributes:
        left, right: ``uint8 [H, W, 3]`` RGB.
        disparity: ``float32 [H, W]`` exact left-view disparity (pixels, >= 0).
        disparity_right: ``float32 [H, W]`` exact right-view disparity.
        occlusion: ``bool [H, W]``, True where the left pixel is not visible in the right view (its
            match ``x - d`` is left of the right image, or a closer surface covers it there).
        camera: the camera effects applied (generator version 3 with ``photometric=True``:
            ``vertical_shift`` in px, ``jpeg_quality``, ``vignetting``, ``defocus``); ``None`` otherwise.
    """

    left: np.ndarray
    right: np.ndarray
    disparity: np.ndarray
    disparity_right: np.ndarray
    occlusion: Optional[np.ndarray] = None
    camera: Optional[dict] = None


def _render_surfaces(surfaces: Sequence[_Surface], h: int, w: int, rng: Optional[np.random.Generator] = None,
                     photometric: bool = False, camera: bool = False) -> SyntheticPair:
    """Render explicit surfaces into both views (+ occlusion); photometric effects (and with ``camera`` the
    camera effects of :func:`~sg_stereo.data.synthetic.structures.camera_effects`) drawn from ``rng``."""
    left, disp, ids = _render(surfaces, h, w, "left")
    right, disp_r, _ = _render(surfaces, h, w, "right")
    occ = _occlusion(surfaces, disp, ids)
    applied = None
    if photometric:
        left, right = _photometric(rng, left), _photometric(rng, right)
        if camera:
            left, right, applied = camera_effects(rng, left, right)
    to8 = lambda x: np.clip(np.round(x), 0, 255).astype(np.uint8)  # noqa: E731
    return SyntheticPair(to8(left), to8(right), disp.astype(np.float32), disp_r.astype(np.float32), occ, applied)


def render_pair(height: int = 256, width: int = 512, max_disp: float = 192,
                seed: Union[int, Sequence[int], np.random.Generator] = 0, *, textures: str = "mixed",
                photometric: bool = True, num_objects: Union[None, int, Sequence[int]] = None,
                generator_version: str = GENERATOR_VERSION) -> SyntheticPair:
    """Render one random scene into both views.

    Args:
        height, width: image size.
        max_disp: disparities lie in ``(0, 0.95 * max_disp]``; the background starts near 0, one object
            is in ``[0.8, 0.95] * max_disp`` (version 1: the nearest at 0.85-0.95, the others above the
            background).
        seed: an int, a sequence of ints (``SeedSequence`` entropy) or a Generator.
        textures: ``"mixed"`` (65 % natural photographs, the rest procedural), ``"natural"`` or
            ``"procedural"``. Natural textures need scikit-image (ImportError otherwise).
        photometric: independent camera effects per view (the ground truth does not change; the same
            seed gives the same geometry with either value). ``False``: the clean render.
        num_objects: number of foreground shapes, an int or an inclusive range ``(lo, hi)``; default
            ``(6, 16)`` (version 1: ``(4, 8)``).
        generator_version: ``"2"`` (default), ``"3"`` (version 2 plus thin structures, curved, textureless
            and repeated-pattern surfaces, and with ``photometric`` the camera effects: JPEG, vignetting,
            defocus, a vertical misalignment of up to 0.5 px) or ``"1"`` (the earlier scene layout; with
            ``textures="procedural", photometric=False`` identical to the earlier generator).

    Returns:
        A :class:`SyntheticPair` (with ``occlusion``).
    """
    version = str(generator_version)
    _check_options(textures, version)
    n_obj = _num_objects(num_objects, version)
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(np.random.SeedSequence(seed))
    if version == "1":
        surfaces = _make_scene(rng, height, width, float(max_disp), textures, n_obj)
    elif version == "2":
        surfaces = _make_scene_v2(rng, height, width, float(max_disp), textures, n_obj)
    else:
        surfaces = _make_scene_v3(rng, height, width, float(max_disp), textures, n_obj)
    return _render_surfaces(surfaces, height, width, rng, photometric, camera=version == "3")
