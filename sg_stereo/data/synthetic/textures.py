"""Surface textures of the synthetic scenes (``textures=``), all ``float32 [h, w, 3]`` in 0..255.

Procedural textures (numpy, deterministic by seed): multi-octave value noise, 1/f noise, stripes,
checkers, blobs with a colour map, shading and fine detail noise. Natural textures: random crops of the
photographs bundled with scikit-image, :data:`NATURAL_TEXTURE_FILES` (random scale 0.5-2x, rotation,
flips, colour jitter, grey photographs tinted or colourised), loaded once per process
(:func:`_photos`). ``"mixed"`` (the default of :func:`~sg_stereo.data.synthetic.render_pair`) draws
natural textures with probability :data:`NATURAL_SHARE` (65 %). The motorcycle stereo pair of
scikit-image (an evaluation pair) is never used. All textures are low-pass filtered slightly so that
they are smooth at the pixel scale.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Optional

import cv2
import numpy as np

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
