"""Procedural stereo scenes written in the SceneFlow (FlyingThings3D) layout.

Each scene is a slanted, textured background plane plus many textured, slanted planar shapes
(ellipses, star polygons, smooth blobs) at random depths, seen by a rectified stereo pair.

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

Textures (``textures=``): procedural (numpy, deterministic by seed: multi-octave value noise, 1/f
noise, stripes, checkers, blobs with a colour map, shading and fine detail noise), natural (random
crops of the photographs bundled with scikit-image, :data:`NATURAL_TEXTURE_FILES`: random scale
0.5-2x, rotation, flips, colour jitter, grey photographs tinted or colourised) or ``"mixed"``
(default: 65 % natural). The motorcycle stereo pair of scikit-image (an evaluation pair) is never
used. All textures are low-pass filtered slightly so that they are smooth at the pixel scale.

Photometric differences (``photometric=True``): after rendering, each view independently gets a
gamma, contrast and brightness change, per-channel colour gains, a smooth illumination gradient,
sometimes a Gaussian blur and Gaussian noise. The ground truth is unchanged (the photometric random
numbers are drawn after the scene's, so the geometry of a seed does not depend on this switch).

Versions (``generator_version``): ``"2"`` (default) places 6-16 objects (``num_objects``) anywhere in
``[0, 0.95 * max_disp]``, some large, many cut by the image borders. ``"1"`` is the earlier scene
layout (4-8 objects near the top of the range); with ``textures="procedural", photometric=False``
it reproduces the earlier generator's outputs bit for bit.

Output layout (read unchanged by :func:`sg_stereo.data.loaders.load_sceneflow`)::

    out/FlyingThings3D/frames_finalpass/{TRAIN,TEST}/A/<seq>/{left,right}/<frame>.png
    out/FlyingThings3D/frames_cleanpass/...             (same images, hard-linked when possible)
    out/FlyingThings3D/disparity/{TRAIN,TEST}/A/<seq>/left/<frame>.pfm
    out/FlyingThings3D/disparity_occlusions/.../left/<frame>.png  (write_occlusion=True: 255 = occluded)
    out/synthetic_sceneflow.json                        (parameters and counts)
"""

from __future__ import annotations

import json
import math
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Sequence, Union

import cv2
import numpy as np

from .formats import write_image, write_pfm

PathLike = Union[str, os.PathLike]

__all__ = ["GENERATOR_VERSION", "NATURAL_TEXTURE_FILES", "TEXTURE_MODES", "SyntheticPair", "render_pair",
           "generate_synthetic_sceneflow", "natural_texture_paths"]

#: Version of the default scene generator, written to ``synthetic_sceneflow.json``.
GENERATOR_VERSION = "2"
GENERATOR_VERSIONS = ("1", "2")
TEXTURE_MODES = ("mixed", "natural", "procedural")
#: Share of natural (photograph) textures with ``textures="mixed"``.
NATURAL_SHARE = 0.65


# ============================================================================================
# Textures
# ============================================================================================
def _value_noise(rng: np.random.Generator, h: int, w: int, cell: float, octaves: int = 4,
                 persistence: float = 0.5) -> np.ndarray:
    """Multi-octave value noise, ``float32 [h, w]`` roughly in [-1, 1]."""
    out = np.zeros((h, w), dtype=np.float32)
    amp, total = 1.0, 0.0
    for _ in range(octaves):
        gh, gw = int(math.ceil(h / cell)) + 2, int(math.ceil(w / cell)) + 2
        grid = rng.uniform(-1.0, 1.0, size=(gh, gw)).astype(np.float32)
        up = cv2.resize(grid, (int(round(gw * cell)), int(round(gh * cell))), interpolation=cv2.INTER_CUBIC)
        out += amp * up[:h, :w]
        total += amp
        amp *= persistence
        cell = max(cell / 2.0, 1.5)
    return out / total


def _pink_noise(rng: np.random.Generator, h: int, w: int, beta: float) -> np.ndarray:
    """Noise with a ``1 / f**beta`` power spectrum (natural-image-like), ``float32 [h, w]``, std 1."""
    fy = np.fft.fftfreq(h)[:, None]
    fx = np.fft.rfftfreq(w)[None, :]
    f = np.sqrt(fx * fx + fy * fy)
    f[0, 0] = 1.0
    amp = f ** (-beta / 2.0)
    amp[0, 0] = 0.0
    amp *= np.exp(-((f / 0.3) ** 2))  # suppress the very highest frequencies
    spec = amp * np.exp(2j * np.pi * rng.random((h, w // 2 + 1)))
    out = np.fft.irfft2(spec, s=(h, w)).astype(np.float32)
    return out / (out.std() + 1e-8)


def _palette(rng: np.random.Generator, n: int) -> np.ndarray:
    """``n`` random RGB colours, ``float32 [n, 3]`` in 0..255."""
    return rng.uniform(20.0, 235.0, size=(n, 3)).astype(np.float32)


def _colorize(t: np.ndarray, colors: np.ndarray) -> np.ndarray:
    """Map a scalar field ``t`` in [0, 1] ``[h, w]`` through a piecewise-linear colour ramp
    (tabulated at 1024 levels). Returns ``float32 [h, w, 3]``."""
    levels = np.linspace(0.0, 1.0, 1024)
    knots = np.linspace(0.0, 1.0, len(colors))
    lut = np.stack([np.interp(levels, knots, colors[:, k]) for k in range(3)], axis=1).astype(np.float32)
    idx = np.clip(t * 1023.0 + 0.5, 0, 1023).astype(np.int32)
    return np.take(lut, idx, axis=0)


def _texture(rng: np.random.Generator, h: int, w: int, scale: float) -> np.ndarray:
    """A random procedural texture ``float32 [h, w, 3]`` in 0..255.

    ``scale`` is a typical feature size in pixels (e.g. the size of the surface).
    """
    kind = rng.choice(["value", "pink", "stripes", "checker", "blobs"], p=[0.3, 0.25, 0.15, 0.15, 0.15])
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    if kind == "value":
        t = _value_noise(rng, h, w, cell=rng.uniform(6.0, max(8.0, scale / 3)), octaves=5)
        t = 0.5 + 0.5 * t / (np.abs(t).max() + 1e-6)
    elif kind == "pink":
        t = _pink_noise(rng, h, w, beta=rng.uniform(1.6, 2.4))
        t = 0.5 + 0.18 * t
    elif kind == "stripes":
        th = rng.uniform(0, np.pi)
        period = rng.uniform(6.0, 40.0)
        s = np.sin(2 * np.pi * (xx * np.cos(th) + yy * np.sin(th)) / period + rng.uniform(0, 2 * np.pi))
        t = 0.5 + 0.5 * np.tanh(rng.uniform(1.0, 3.0) * s)
    elif kind == "checker":
        th = rng.uniform(0, np.pi)
        period = rng.uniform(8.0, 48.0)
        u = xx * np.cos(th) + yy * np.sin(th)
        v = -xx * np.sin(th) + yy * np.cos(th)
        s = np.sin(2 * np.pi * u / period) * np.sin(2 * np.pi * v / period)
        t = 0.5 + 0.5 * np.tanh(rng.uniform(1.5, 4.0) * s)
    else:  # blobs
        imp = np.zeros((h, w), dtype=np.float32)
        radius = rng.uniform(3.0, 12.0)
        n = max(1, int(h * w / (radius * radius * rng.uniform(6.0, 20.0))))
        imp[rng.integers(0, h, n), rng.integers(0, w, n)] = rng.choice([-1.0, 1.0], size=n)
        b = cv2.GaussianBlur(imp, (0, 0), radius)
        t = 0.5 + 0.5 * np.tanh(2.5 * b / (np.abs(b).max() + 1e-8))
    rgb = _colorize(t, _palette(rng, int(rng.integers(2, 5))))
    # Low-frequency shading (a lit, slightly curved surface) and fine detail noise.
    shade = 1.0 + 0.25 * _value_noise(rng, h, w, cell=max(16.0, scale), octaves=2)
    detail = 10.0 * _value_noise(rng, h, w, cell=rng.uniform(2.0, 4.0), octaves=2)
    rgb = rgb * shade[..., None] + detail[..., None] * rng.uniform(0.5, 1.0, size=3).astype(np.float32)
    rgb = cv2.GaussianBlur(np.clip(rgb, 0, 255).astype(np.float32), (0, 0), 0.7)
    return rgb


# ============================================================================================
# Natural textures: crops of the photographs bundled with scikit-image
# ============================================================================================
#: Allow-list of ``skimage.data`` files used as natural textures, with their sampling weights
#: (low-texture or synthetic-looking images are drawn less often). Stereo pairs (the motorcycle
#: pair of ``skimage.data.stereo_motorcycle``, an evaluation pair) and non-photographs
#: (chessboards, phantom, the horse silhouette) are deliberately absent.
NATURAL_TEXTURE_FILES: dict[str, float] = {
    "astronaut.png": 1.0, "brick.png": 1.0, "camera.png": 1.0, "cell.png": 0.6, "chelsea.png": 1.0,
    "clock_motion.png": 0.5, "coffee.png": 1.0, "coins.png": 1.0, "color.png": 0.3, "grass.png": 1.0,
    "gravel.png": 1.0, "hubble_deep_field.jpg": 0.5, "ihc.png": 1.0, "logo.png": 0.3,
    "microaneurysms.png": 0.3, "moon.png": 0.7, "page.png": 0.7, "retina.jpg": 0.8, "rocket.jpg": 1.0,
    "text.png": 0.7,
}
_FORBIDDEN_TEXTURE_WORDS = ("motorcycle", "stereo", "disp")

# Per process: name -> uint8 [H, W, 3] (colour) or [H, W] (grey); loaded once, shared by fork.
_PHOTOS: Optional[tuple[list[np.ndarray], np.ndarray]] = None


def natural_texture_paths() -> list[Path]:
    """The allow-listed scikit-image photographs present in this installation.

    Raises:
        ImportError: scikit-image is not installed.
    """
    try:
        import skimage.data
    except ImportError as error:  # pragma: no cover - depends on the environment
        raise ImportError(
            "natural textures need the photographs bundled with scikit-image: `pip install scikit-image`, "
            'or use textures="procedural"') from error
    root = Path(skimage.data.data_dir)
    paths = []
    for name in NATURAL_TEXTURE_FILES:
        if any(word in name.lower() for word in _FORBIDDEN_TEXTURE_WORDS):  # belt and braces
            raise RuntimeError(f"{name} must not be a texture")
        if (root / name).is_file():
            paths.append(root / name)
    return paths


def _load_photo(path: Path) -> np.ndarray:
    from PIL import Image  # a dependency of scikit-image (imageio); quiet on odd PNG profiles

    with Image.open(path) as im:
        im.load()
        if im.mode in ("RGBA", "LA", "P"):
            rgba = np.asarray(im.convert("RGBA"), dtype=np.float32)
            alpha = rgba[..., 3:] / 255.0
            rgb = rgba[..., :3] * alpha + 128.0 * (1.0 - alpha)  # composite on mid grey
            arr = np.clip(np.round(rgb), 0, 255).astype(np.uint8)
        elif im.mode in ("L", "I", "I;16", "F", "1"):
            arr = np.asarray(im.convert("L"), dtype=np.uint8)
        else:
            arr = np.asarray(im.convert("RGB"), dtype=np.uint8)
    if arr.ndim == 3 and np.abs(arr[..., 0].astype(np.int16) - arr[..., 2]).max() <= 2 and \
            np.abs(arr[..., 0].astype(np.int16) - arr[..., 1]).max() <= 2:
        arr = arr[..., 0]  # a grey photograph stored as RGB
    return np.ascontiguousarray(arr)


def _photos() -> tuple[list[np.ndarray], np.ndarray]:
    """The allow-listed photographs (loaded on first use, then cached in the process) and their
    normalised sampling weights."""
    global _PHOTOS
    if _PHOTOS is None:
        paths = natural_texture_paths()
        if not paths:
            raise FileNotFoundError("none of the scikit-image photographs of NATURAL_TEXTURE_FILES is installed; "
                                    'use textures="procedural"')
        images = [_load_photo(q) for q in paths]
        weights = np.array([NATURAL_TEXTURE_FILES[q.name] for q in paths], dtype=np.float64)
        _PHOTOS = (images, weights / weights.sum())
    return _PHOTOS


def _natural_texture(rng: np.random.Generator, h: int, w: int, scale: float) -> np.ndarray:
    """A random crop of a photograph, ``float32 [h, w, 3]`` in 0..255: random zoom (0.5-2x, more
    when the photograph is too small to cover the crop), rotation, mirror and colour jitter."""
    images, weights = _photos()
    for attempt in range(4):
        img = images[int(rng.choice(len(images), p=weights))]
        ih, iw = img.shape[:2]
        theta = rng.uniform(-math.pi, math.pi) if rng.random() < 0.4 else rng.uniform(-0.35, 0.35)
        zoom = math.exp(rng.uniform(math.log(0.5), math.log(2.0)))
        flip = rng.random() < 0.5
        c, sn = abs(math.cos(theta)), abs(math.sin(theta))
        need = max((w * c + h * sn) / max(iw - 4, 1), (w * sn + h * c) / max(ih - 4, 1))
        zoom = max(zoom, need * 1.001)
        fw, fh = (w * c + h * sn) / zoom, (w * sn + h * c) / zoom  # footprint in the photograph
        cx = rng.uniform(fw / 2 + 1, max(fw / 2 + 1, iw - 1 - fw / 2 - 1))
        cy = rng.uniform(fh / 2 + 1, max(fh / 2 + 1, ih - 1 - fh / 2 - 1))
        # the source window (with a margin), low-passed before minification
        x0, y0 = max(0, int(cx - fw / 2) - 4), max(0, int(cy - fh / 2) - 4)
        x1, y1 = min(iw, int(math.ceil(cx + fw / 2)) + 5), min(ih, int(math.ceil(cy + fh / 2)) + 5)
        src = img[y0:y1, x0:x1].astype(np.float32)
        if zoom < 1.0:
            src = cv2.GaussianBlur(src, (0, 0), 0.5 * math.sqrt(1.0 / (zoom * zoom) - 1.0) + 1e-3)
        # output (x, y) -> source: centre + R(theta) F (p - centre_out) / zoom
        cos_t, sin_t = math.cos(theta) / zoom, math.sin(theta) / zoom
        f = -1.0 if flip else 1.0
        a = np.array([[cos_t * f, -sin_t], [sin_t * f, cos_t]], dtype=np.float64)
        t = np.array([cx - x0, cy - y0]) - a @ np.array([(w - 1) / 2.0, (h - 1) / 2.0])
        m = np.concatenate([a, t[:, None]], axis=1)
        out = cv2.warpAffine(src, m, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                             borderMode=cv2.BORDER_REFLECT_101)
        if out.std() > 6.0:  # reject nearly flat crops (dark sky, retina border, page margin)
            break
    out = out.astype(np.float32)
    if out.ndim == 2:  # grey photograph: tint it or map it through a random colour ramp
        g = out
        if rng.random() < 0.5:
            tint = rng.uniform(0.55, 1.15, size=3).astype(np.float32)
            rgb = g[..., None] * (tint / tint.max())[None, None, :] * rng.uniform(0.9, 1.1)
        else:
            lo, hi = np.percentile(g, 1), np.percentile(g, 99)
            ramp = _colorize(np.clip((g - lo) / max(hi - lo, 1.0), 0.0, 1.0), _palette(rng, int(rng.integers(2, 5))))
            mix = rng.uniform(0.4, 1.0)
            rgb = mix * ramp + (1.0 - mix) * g[..., None]
    else:
        rgb = out
        if rng.random() < 0.3:
            rgb = rgb[..., rng.permutation(3)]
        grey = rgb.mean(axis=-1, keepdims=True)
        rgb = grey + rng.uniform(0.5, 1.3) * (rgb - grey)  # saturation
        rgb = rgb * rng.uniform(0.85, 1.15, size=3).astype(np.float32)
    if rng.random() < 0.1:
        rgb = 255.0 - rgb
    mean = rgb.mean()
    rgb = (rgb - mean) * rng.uniform(0.75, 1.3) + mean + rng.uniform(-25.0, 25.0)
    return cv2.GaussianBlur(np.clip(rgb, 0, 255).astype(np.float32), (0, 0), 0.5)


def _surface_texture(rng: np.random.Generator, h: int, w: int, scale: float, textures: str) -> np.ndarray:
    """A texture of the requested kind; ``"procedural"`` draws exactly what the earlier generator drew."""
    if textures == "procedural" or (textures == "mixed" and rng.random() >= NATURAL_SHARE):
        return _texture(rng, h, w, scale)
    return _natural_texture(rng, h, w, scale)


# ============================================================================================
# Shapes and surfaces
# ============================================================================================
@dataclass
class _Shape:
    """A planar shape in left-view coordinates (``u`` = column, ``v`` = row)."""

    kind: str
    cx: float
    cy: float
    params: tuple
    bbox: tuple[float, float, float, float]  # u0, v0, u1, v1

    def contains(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        du, dv = u - self.cx, v - self.cy
        if self.kind == "ellipse":
            rx, ry, th = self.params
            c, s = math.cos(th), math.sin(th)
            p, q = du * c + dv * s, -du * s + dv * c
            return (p / rx) ** 2 + (q / ry) ** 2 <= 1.0
        if self.kind == "blob":
            r0, coefs = self.params
            phi = np.arctan2(dv, du)
            r = np.full(np.broadcast(du, dv).shape, r0, dtype=np.float64)
            for k, a, ph in coefs:
                r = r + r0 * a * np.cos(k * phi + ph)
            return du * du + dv * dv <= r * r
        # polygon: even-odd rule
        (verts,) = self.params
        inside = np.zeros(np.broadcast(u, v).shape, dtype=bool)
        n = len(verts)
        for i in range(n):
            x1, y1 = verts[i]
            x2, y2 = verts[(i + 1) % n]
            if y1 == y2:
                continue
            crosses = (y1 > v) != (y2 > v)
            xint = x1 + (v - y1) * (x2 - x1) / (y2 - y1)
            inside ^= crosses & (u < xint)
        return inside


def _random_shape(rng: np.random.Generator, cx: float, cy: float, radius: float) -> _Shape:
    kind = rng.choice(["ellipse", "polygon", "blob"])
    if kind == "ellipse":
        rx, ry = radius * rng.uniform(0.5, 1.0), radius * rng.uniform(0.3, 1.0)
        th = rng.uniform(0, np.pi)
        ex = math.sqrt((rx * math.cos(th)) ** 2 + (ry * math.sin(th)) ** 2)
        ey = math.sqrt((rx * math.sin(th)) ** 2 + (ry * math.cos(th)) ** 2)
        return _Shape("ellipse", cx, cy, (rx, ry, th), (cx - ex, cy - ey, cx + ex, cy + ey))
    if kind == "blob":
        coefs = []
        budget = 0.45
        for k in (2, 3, 4, 5):
            a = rng.uniform(0, budget)
            budget -= a
            coefs.append((k, a, rng.uniform(0, 2 * np.pi)))
        e = radius * 1.45
        return _Shape("blob", cx, cy, (radius, tuple(coefs)), (cx - e, cy - e, cx + e, cy + e))
    n = int(rng.integers(3, 9))
    # keep the vertices spread out so the polygon contains its centre
    angles = np.sort((np.arange(n) + rng.uniform(0.1, 0.9, size=n)) * (2 * np.pi / n) + rng.uniform(0, 2 * np.pi))
    radii = radius * rng.uniform(0.45, 1.0, size=n)
    verts = tuple((cx + r * math.cos(a), cy + r * math.sin(a)) for r, a in zip(radii, angles))
    xs, ys = [p[0] for p in verts], [p[1] for p in verts]
    return _Shape("polygon", cx, cy, (verts,), (min(xs), min(ys), max(xs), max(ys)))


@dataclass
class _Surface:
    """A textured plane ``d = a*x + b*y + c`` (left view), optionally bounded by a shape."""

    a: float
    b: float
    c: float
    shape: Optional[_Shape]
    texture: np.ndarray  # float32 [th, tw, 3], left-view coords from (tx0, ty0)
    tx0: int
    ty0: int
    d_range: tuple[float, float]  # disparity extremes over the surface's extent

    def sample(self, u: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Texture at left-view coordinates ``(u, y)`` (``y`` integer rows), linear in ``u``:
        ``float32 [N, 3]`` for ``N`` points."""
        th, tw = self.texture.shape[:2]
        flat = self.texture.reshape(th * tw, 3)
        cu = np.clip(u - self.tx0, 0.0, tw - 1.000001)
        i0 = cu.astype(np.int64)
        f = (cu - i0).astype(np.float32)[:, None]
        idx = np.clip(y - self.ty0, 0, th - 1).astype(np.int64) * tw + i0
        v0 = np.take(flat, idx, axis=0)
        v1 = np.take(flat, idx + 1, axis=0)
        return v0 + (v1 - v0) * f


def _make_scene(rng: np.random.Generator, h: int, w: int, max_disp: float, textures: str = "procedural",
                num_objects: tuple[int, int] = (4, 8)) -> list[_Surface]:
    """Version 1 scenes: a low-disparity background and 4-8 shapes in the upper part of the range."""
    surfaces: list[_Surface] = []
    # ---- background: a gently slanted plane with low disparity, covering everything the right
    # view can see (left-view x up to w + its largest disparity).
    lo = rng.uniform(0.0, 0.03) * max_disp
    hi = lo + rng.uniform(0.05, 0.2) * max_disp
    surfaces.append(_background(rng, h, w, lo, hi, textures))

    # ---- foreground shapes, sorted far to near; the nearest one reaches ~0.9 max_disp.
    n = int(rng.integers(num_objects[0], num_objects[1] + 1))
    dcs = np.sort(rng.uniform(hi + 0.05 * max_disp, 0.9 * max_disp, size=n))
    if n:
        dcs[-1] = rng.uniform(0.85, 0.95) * max_disp
    size = min(h, w)
    for dc in dcs:
        radius = size * rng.uniform(0.08, 0.28)
        cx, cy = rng.uniform(0.05 * w, 0.95 * w), rng.uniform(0.05 * h, 0.95 * h)
        surface = _object(rng, h, w, max_disp, dc, cx, cy, radius, 0.5, textures, clip_texture=False)
        if surface is not None:
            surfaces.append(surface)
    return surfaces


def _background(rng: np.random.Generator, h: int, w: int, lo: float, hi: float, textures: str) -> _Surface:
    """A plane with disparities in ``[lo, hi]`` covering the whole left view and everything the right
    view sees (left-view x up to ``w + hi``)."""
    wext = w + hi + 4
    d00, d10, d01 = (rng.uniform(lo, hi) for _ in range(3))
    d11 = d10 + d01 - d00
    if not lo <= d11 <= hi:  # keep all four corners in [lo, hi]
        d01 = d00
    a, b, c = (d10 - d00) / wext, (d01 - d00) / h, d00
    tw = int(math.ceil(wext)) + 2
    tex = _surface_texture(rng, h, tw, min(h, w) / 3, textures)
    corners = [c, a * wext + c, b * h + c, a * wext + b * h + c]
    return _Surface(a, b, c, None, tex, 0, 0, (min(corners), max(corners)))


def _object(rng: np.random.Generator, h: int, w: int, max_disp: float, dc: float, cx: float, cy: float,
            radius: float, d_floor: float, textures: str, clip_texture: bool = True) -> Optional[_Surface]:
    """A random slanted shape centred at ``(cx, cy)`` with disparity ``dc`` there; flattened when a
    corner of its bounding box would leave ``(d_floor, 0.99 * max_disp)``."""
    shape = _random_shape(rng, cx, cy, radius)
    u0, v0, u1, v1 = shape.bbox
    ext = max(u1 - u0, v1 - v0) / 2 + 1
    smax = min(0.3, 0.15 * dc / ext)
    a, b = rng.uniform(-smax, smax), rng.uniform(-smax, smax)
    c = dc - a * cx - b * cy
    corners = [a * x + b * y + c for x in (u0, u1) for y in (v0, v1)]
    dmin, dmax = min(corners), max(corners)
    if dmin < d_floor or dmax > 0.99 * max_disp:
        a = b = 0.0
        c = dc
        dmin = dmax = dc
    tx0, ty0 = int(math.floor(u0)) - 1, max(0, int(math.floor(v0)) - 1)
    tx1, ty1 = int(math.ceil(u1)) + 2, min(h, int(math.ceil(v1)) + 2)
    if clip_texture:  # the views only see left-view columns 0 .. w - 1 + d
        tx0, tx1 = max(tx0, -1), min(tx1, w + int(math.ceil(dmax)) + 2)
    if ty1 <= ty0 or tx1 <= tx0:
        return None
    tex = _surface_texture(rng, ty1 - ty0, tx1 - tx0, radius, textures)
    return _Surface(a, b, c, shape, tex, tx0, ty0, (dmin, dmax))


def _make_scene_v2(rng: np.random.Generator, h: int, w: int, max_disp: float, textures: str,
                   num_objects: tuple[int, int]) -> list[_Surface]:
    """Version 2 scenes (FlyingThings3D-like): a far background and ``num_objects`` shapes at
    disparities spread over the whole range up to ``0.95 * max_disp`` (one of them in the top fifth),
    in random order, a fifth of them large, centres up to 10 % outside the image (cut by its borders)."""
    lo = rng.uniform(0.003, 0.05) * max_disp
    hi = lo + rng.uniform(0.02, 0.15) * max_disp
    surfaces = [_background(rng, h, w, lo, hi, textures)]
    n = int(rng.integers(num_objects[0], num_objects[1] + 1))
    near, top = hi + 0.02 * max_disp, 0.95 * max_disp
    dcs = rng.uniform(near, top, size=n)
    if n:
        dcs[int(rng.integers(n))] = rng.uniform(0.8, 0.95) * max_disp
    size = min(h, w)
    for dc in dcs:
        big = rng.random() < 0.2
        radius = size * (rng.uniform(0.3, 0.55) if big else rng.uniform(0.06, 0.28))
        cx, cy = rng.uniform(-0.1 * w, 1.1 * w), rng.uniform(-0.1 * h, 1.1 * h)
        surface = _object(rng, h, w, max_disp, float(dc), cx, cy, radius, hi + 0.005 * max_disp, textures)
        if surface is not None:
            surfaces.append(surface)
    return surfaces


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
            d = s.a * xs + s.b * ys + s.c
            u = np.broadcast_to(xs, d.shape)
        else:
            d = (s.a * xs + s.b * ys + s.c) / (1.0 - s.a)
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
        d_r = (s.a * x + s.b * y + s.c) / (1.0 - s.a)  # the surface in right coordinates at (x, y)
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
# Public API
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
    """

    left: np.ndarray
    right: np.ndarray
    disparity: np.ndarray
    disparity_right: np.ndarray
    occlusion: Optional[np.ndarray] = None


def _num_objects(num_objects: Union[None, int, Sequence[int]], version: str) -> tuple[int, int]:
    if num_objects is None:
        return (4, 8) if version == "1" else (6, 16)
    if isinstance(num_objects, (int, np.integer)):
        lo = hi = int(num_objects)
    else:
        lo, hi = (int(v) for v in num_objects)
    if not 0 <= lo <= hi:
        raise ValueError(f"num_objects must be an int >= 0 or (lo, hi) with 0 <= lo <= hi, got {num_objects}")
    return lo, hi


def _check_options(textures: str, generator_version: str) -> None:
    if textures not in TEXTURE_MODES:
        raise ValueError(f"textures must be one of {TEXTURE_MODES}, got {textures!r}")
    if str(generator_version) not in GENERATOR_VERSIONS:
        raise ValueError(f"generator_version must be one of {GENERATOR_VERSIONS}, got {generator_version!r}")


def _fronto_surface(disparity: float, h: int, w: int, box: Optional[tuple[float, float, float, float]] = None,
                    seed: int = 0) -> _Surface:
    """A fronto-parallel surface at a constant disparity with a procedural texture: the whole plane
    (``box=None``) or the rectangle ``box = (u0, v0, u1, v1)`` of left-view coordinates (pixel
    centres with ``u0 < x < u1`` and ``v0 < y < v1`` are inside). For hand-built test scenes."""
    rng = np.random.default_rng(seed)
    d = float(disparity)
    if box is None:
        tw = w + int(math.ceil(d)) + 4
        return _Surface(0.0, 0.0, d, None, _texture(rng, h, tw, min(h, w) / 3), 0, 0, (d, d))
    u0, v0, u1, v1 = box
    shape = _Shape("polygon", (u0 + u1) / 2, (v0 + v1) / 2, (((u0, v0), (u1, v0), (u1, v1), (u0, v1)),), box)
    tx0, ty0 = int(math.floor(u0)) - 1, max(0, int(math.floor(v0)) - 1)
    tx1, ty1 = int(math.ceil(u1)) + 2, min(h, int(math.ceil(v1)) + 2)
    return _Surface(0.0, 0.0, d, shape, _texture(rng, ty1 - ty0, tx1 - tx0, 10.0), tx0, ty0, (d, d))


def _render_surfaces(surfaces: Sequence[_Surface], h: int, w: int, rng: Optional[np.random.Generator] = None,
                     photometric: bool = False) -> SyntheticPair:
    """Render explicit surfaces into both views (+ occlusion); photometric effects drawn from ``rng``."""
    left, disp, ids = _render(surfaces, h, w, "left")
    right, disp_r, _ = _render(surfaces, h, w, "right")
    occ = _occlusion(surfaces, disp, ids)
    if photometric:
        left, right = _photometric(rng, left), _photometric(rng, right)
    to8 = lambda x: np.clip(np.round(x), 0, 255).astype(np.uint8)  # noqa: E731
    return SyntheticPair(to8(left), to8(right), disp.astype(np.float32), disp_r.astype(np.float32), occ)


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
        generator_version: ``"2"`` (default) or ``"1"`` (the earlier scene layout; with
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
    else:
        surfaces = _make_scene_v2(rng, height, width, float(max_disp), textures, n_obj)
    return _render_surfaces(surfaces, height, width, rng, photometric)


def _link_or_copy(src: Path, dst: Path) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    if dst.exists():
        dst.unlink()
    try:
        os.link(src, dst)
    except OSError:
        shutil.copyfile(src, dst)


def _write_job(job: tuple) -> None:
    """Render and write one pair (runs in the generator's worker processes or in-process)."""
    (ft, part, code, i, height, width, max_disp, seed, frames_per_sequence, passes, write_right_disparity,
     write_occlusion, options) = job
    pair = render_pair(height, width, max_disp, seed=[int(seed), code, i], **options)
    seq, frame = f"{i // frames_per_sequence:04d}", f"{i % frames_per_sequence:04d}"
    rel = Path(part) / "A" / seq
    first = ft / f"frames_{passes[0]}" / rel
    write_image(first / "left" / f"{frame}.png", pair.left)
    write_image(first / "right" / f"{frame}.png", pair.right)
    for other in passes[1:]:
        for side in ("left", "right"):
            _link_or_copy(first / side / f"{frame}.png", ft / f"frames_{other}" / rel / side / f"{frame}.png")
    write_pfm(ft / "disparity" / rel / "left" / f"{frame}.pfm", pair.disparity)
    if write_right_disparity:
        write_pfm(ft / "disparity" / rel / "right" / f"{frame}.pfm", pair.disparity_right)
    if write_occlusion:
        path = ft / "disparity_occlusions" / rel / "left" / f"{frame}.png"
        path.parent.mkdir(parents=True, exist_ok=True)
        if not cv2.imwrite(str(path), pair.occlusion.astype(np.uint8) * 255):
            raise OSError(f"could not write {path}")


def _worker_init() -> None:
    cv2.setNumThreads(1)  # one pair per process; no nested thread pools


def default_workers() -> int:
    """The CPUs this process may use (``os.cpu_count()`` where that is unknown)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def generate_synthetic_sceneflow(
    out_dir: PathLike,
    num_pairs: int,
    height: int = 256,
    width: int = 512,
    max_disp: float = 192,
    seed: int = 0,
    test_fraction: float = 0.1,
    num_test: Optional[int] = None,
    frames_per_sequence: int = 10,
    passes: Sequence[str] = ("finalpass", "cleanpass"),
    write_right_disparity: bool = False,
    overwrite: bool = False,
    progress: Optional[bool] = None,
    *,
    textures: str = "mixed",
    photometric: bool = True,
    num_objects: Union[None, int, Sequence[int]] = None,
    generator_version: str = GENERATOR_VERSION,
    write_occlusion: bool = False,
    workers: Optional[int] = None,
) -> dict:
    """Write a synthetic SceneFlow-layout dataset (FlyingThings3D ``TRAIN`` / ``TEST``, subset ``A``).

    Args:
        out_dir: output root; ``load_sceneflow(out_dir, "train" | "test")`` reads it.
        num_pairs: total number of pairs (train + test).
        height, width: image size.
        max_disp: disparity range (see :func:`render_pair`).
        seed: base seed. Pair ``i`` of split ``s`` uses ``SeedSequence([seed, s, i])``, so a pair does
            not depend on ``num_pairs`` nor on ``workers``; the same seed writes identical bytes.
        test_fraction: share of ``num_pairs`` written to ``TEST`` (at least one pair when > 0 and
            ``num_pairs >= 2``), unless ``num_test`` is given.
        num_test: explicit number of test pairs.
        frames_per_sequence: frames per ``<seq>`` folder (names ``0000``, ``0001``, ...).
        passes: which ``frames_<pass>`` folders to write; the first is written, the others are
            hard links (or copies) of the same files.
        write_right_disparity: also write ``disparity/.../right/<frame>.pfm``.
        overwrite: remove an existing ``out_dir/FlyingThings3D`` first (otherwise a non-empty one is
            an error, so that stale pairs never mix in).
        progress: show a tqdm progress bar (default: when more than 20 pairs).
        textures, photometric, num_objects, generator_version: scene options of :func:`render_pair`
            (all written to the metadata, so that sets of other options are told apart).
        write_occlusion: also write ``disparity_occlusions/.../left/<frame>.png`` (255 = occluded).
        workers: render in this many processes (default: the CPUs available; ``1``: in-process).

    Returns:
        ``{"root": str, "train": n_train, "test": n_test, ...parameters}`` (all but ``root`` also
        written to ``out_dir/synthetic_sceneflow.json``).
    """
    if num_pairs < 1:
        raise ValueError(f"num_pairs must be >= 1, got {num_pairs}")
    if not passes or any(p not in ("finalpass", "cleanpass") for p in passes):
        raise ValueError(f"passes must be a non-empty subset of ('finalpass', 'cleanpass'), got {passes}")
    version = str(generator_version)
    _check_options(textures, version)
    n_obj = _num_objects(num_objects, version)
    if workers is not None and int(workers) < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if textures != "procedural":
        _photos()  # fail early without scikit-image; forked workers inherit the loaded photographs
    if num_test is None:
        num_test = int(round(num_pairs * test_fraction))
        if test_fraction > 0 and num_pairs >= 2:
            num_test = max(1, num_test)
    num_test = min(max(0, int(num_test)), num_pairs)
    num_train = num_pairs - num_test
    out = Path(out_dir)
    ft = out / "FlyingThings3D"
    if ft.exists() and any(ft.iterdir()):
        if not overwrite:
            raise FileExistsError(f"{ft} is not empty; pass overwrite=True to replace it")
        shutil.rmtree(ft)
    out.mkdir(parents=True, exist_ok=True)

    options = {"textures": textures, "photometric": bool(photometric), "num_objects": n_obj,
               "generator_version": version}
    common = (height, width, max_disp, seed, frames_per_sequence, tuple(passes), write_right_disparity,
              write_occlusion, options)
    jobs = ([(ft, "TRAIN", 0, i, *common) for i in range(num_train)]
            + [(ft, "TEST", 1, i, *common) for i in range(num_test)])
    if progress is None:
        progress = len(jobs) > 20
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(jobs), desc="synthetic SceneFlow", unit="pair")
    n_workers = min(default_workers() if workers is None else int(workers), len(jobs))
    try:
        if n_workers <= 1:
            for job in jobs:
                _write_job(job)
                if bar is not None:
                    bar.update(1)
        else:
            import multiprocessing as mp

            # fork: workers start at once and share the loaded photographs; spawn elsewhere
            ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else None)
            chunk = max(1, min(8, len(jobs) // (4 * n_workers)))
            with ctx.Pool(n_workers, initializer=_worker_init) as pool:
                for _ in pool.imap_unordered(_write_job, jobs, chunksize=chunk):
                    if bar is not None:
                        bar.update(1)
                pool.close()
                pool.join()
    finally:
        if bar is not None:
            bar.close()

    meta = {
        "train": num_train, "test": num_test, "height": height, "width": width,
        "max_disp": max_disp, "seed": seed, "frames_per_sequence": frames_per_sequence,
        "passes": list(passes), "generator": "sg_stereo.data.synthetic", "generator_version": version,
        "textures": textures, "photometric": bool(photometric), "num_objects": list(n_obj),
        "occlusion": bool(write_occlusion),
    }
    (out / "synthetic_sceneflow.json").write_text(json.dumps(meta, indent=2) + "\n")
    return {"root": str(out), **meta}


# ============================================================================================
# Command line: sg-stereo make-synthetic / scripts/make_synthetic.py
# ============================================================================================
CLI_DOC = """Write a synthetic SceneFlow-layout stereo dataset.

    sg-stereo make-synthetic data/synthetic --num 200 --height 256 --width 512 --max-disp 192

The output is read by ``sg_stereo.data.load_sceneflow(OUT, "train" | "test")``, by
``build_dataset("synthetic", OUT, split)`` and by ``sg-stereo train --dataset synthetic --data-root OUT``.
Textures are crops of scikit-image's photographs mixed with procedural ones (``--textures``); each view
gets its own camera effects unless ``--no-photometric``; pairs are rendered in ``--workers`` processes.
"""


def main(argv: Optional[Sequence[str]] = None) -> int:
    """``sg-stereo make-synthetic`` / ``scripts/make_synthetic.py``: 0 on success, 2 (one ``error:`` line) on a
    bad argument or an output folder that already holds pairs."""
    import argparse

    from ..cli import ArgumentParser, _prog, fail

    summary, epilog = CLI_DOC.split("\n\n", 1)
    p = ArgumentParser(prog=_prog("make-synthetic"), description=summary, epilog=epilog,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("out", help="output folder (root of the SceneFlow-style tree)")
    p.add_argument("--num", type=int, required=True, help="total number of pairs (train + test)")
    p.add_argument("--height", type=int, default=256)
    p.add_argument("--width", type=int, default=512)
    p.add_argument("--max-disp", type=float, default=192)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--test-fraction", type=float, default=0.1, help="share of pairs written to TEST")
    p.add_argument("--num-test", type=int, default=None, help="explicit number of TEST pairs")
    p.add_argument("--textures", choices=TEXTURE_MODES, default="mixed",
                   help="surface textures: photographs and procedural (mixed), photographs only, procedural only")
    p.add_argument("--no-photometric", action="store_true", help="no per-view camera effects (clean renders)")
    p.add_argument("--num-objects", type=int, nargs=2, default=None, metavar=("LO", "HI"),
                   help="foreground shapes per scene (inclusive range; default 6 16)")
    p.add_argument("--generator-version", choices=GENERATOR_VERSIONS, default=GENERATOR_VERSION,
                   help="scene layout (1: the earlier, fewer objects near the top of the range)")
    p.add_argument("--workers", type=int, default=None, help="rendering processes (default: the CPUs available)")
    p.add_argument("--right-disparity", action="store_true", help="also write right-view disparities")
    p.add_argument("--occlusion", action="store_true", help="also write occlusion masks (disparity_occlusions/)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing FlyingThings3D folder")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    for name in ("num", "height", "width"):
        if getattr(args, name) < 1:
            p.error(f"--{name} must be at least 1, got {getattr(args, name)}")
    if not (args.max_disp > 0 and math.isfinite(args.max_disp)):
        p.error(f"--max-disp must be a positive number, got {args.max_disp:g}")
    if not 0 <= args.test_fraction <= 1:
        p.error(f"--test-fraction must be in [0, 1], got {args.test_fraction:g}")
    if args.workers is not None and args.workers < 1:
        p.error(f"--workers must be at least 1, got {args.workers}")
    if args.num_objects is not None and not 0 <= args.num_objects[0] <= args.num_objects[1]:
        p.error(f"--num-objects needs 0 <= LO <= HI, got {args.num_objects[0]} {args.num_objects[1]}")
    if Path(args.out).exists() and not Path(args.out).is_dir():
        p.error(f"OUT {args.out} exists and is not a folder")
    try:
        meta = generate_synthetic_sceneflow(
            args.out, args.num, height=args.height, width=args.width, max_disp=args.max_disp,
            seed=args.seed, test_fraction=args.test_fraction, num_test=args.num_test,
            write_right_disparity=args.right_disparity, overwrite=args.overwrite,
            progress=False if args.no_progress else None, textures=args.textures,
            photometric=not args.no_photometric, num_objects=args.num_objects,
            generator_version=args.generator_version, write_occlusion=args.occlusion, workers=args.workers,
        )
    except (ValueError, FileExistsError, ImportError, FileNotFoundError) as error:
        return fail(error)
    print(f"wrote {meta['train']} train + {meta['test']} test pairs ({args.height}x{args.width}) to {args.out}")
    return 0
