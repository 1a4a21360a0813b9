"""Procedural stereo scenes written in the SceneFlow (FlyingThings3D) layout.

Each scene is a slanted, textured background plane plus several textured, slanted planar shapes
(ellipses, star polygons, smooth blobs) at different depths, seen by a rectified stereo pair.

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

Textures are procedural (numpy, deterministic by seed): multi-octave value noise, 1/f ("natural
image statistics") noise, smooth stripes, checkers and blobs, with a colour map, shading and fine
detail noise, low-pass filtered so that they are smooth at the pixel scale.

Output layout (read unchanged by :func:`sg_stereo.data.loaders.load_sceneflow`)::

    out/FlyingThings3D/frames_finalpass/{TRAIN,TEST}/A/<seq>/{left,right}/<frame>.png
    out/FlyingThings3D/frames_cleanpass/...             (same images, hard-linked when possible)
    out/FlyingThings3D/disparity/{TRAIN,TEST}/A/<seq>/left/<frame>.pfm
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

__all__ = ["SyntheticPair", "render_pair", "generate_synthetic_sceneflow"]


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


def _make_scene(rng: np.random.Generator, h: int, w: int, max_disp: float) -> list[_Surface]:
    surfaces: list[_Surface] = []
    # ---- background: a gently slanted plane with low disparity, covering everything the right
    # view can see (left-view x up to w + its largest disparity).
    lo = rng.uniform(0.0, 0.03) * max_disp
    hi = lo + rng.uniform(0.05, 0.2) * max_disp
    wext = w + hi + 4
    d00, d10, d01 = (rng.uniform(lo, hi) for _ in range(3))
    d11 = d10 + d01 - d00
    if not lo <= d11 <= hi:  # keep all four corners in [lo, hi]
        d01 = d00
    a, b, c = (d10 - d00) / wext, (d01 - d00) / h, d00
    tw = int(math.ceil(wext)) + 2
    tex = _texture(rng, h, tw, scale=min(h, w) / 3)
    corners = [c, a * wext + c, b * h + c, a * wext + b * h + c]
    surfaces.append(_Surface(a, b, c, None, tex, 0, 0, (min(corners), max(corners))))

    # ---- foreground shapes, sorted far to near; the nearest one reaches ~0.9 max_disp.
    n = int(rng.integers(4, 9))
    dcs = np.sort(rng.uniform(hi + 0.05 * max_disp, 0.9 * max_disp, size=n))
    dcs[-1] = rng.uniform(0.85, 0.95) * max_disp
    size = min(h, w)
    for dc in dcs:
        radius = size * rng.uniform(0.08, 0.28)
        cx, cy = rng.uniform(0.05 * w, 0.95 * w), rng.uniform(0.05 * h, 0.95 * h)
        shape = _random_shape(rng, cx, cy, radius)
        u0, v0, u1, v1 = shape.bbox
        ext = max(u1 - u0, v1 - v0) / 2 + 1
        smax = min(0.3, 0.15 * dc / ext)
        a, b = rng.uniform(-smax, smax), rng.uniform(-smax, smax)
        c = dc - a * cx - b * cy
        corners = [a * x + b * y + c for x in (u0, u1) for y in (v0, v1)]
        dmin, dmax = min(corners), max(corners)
        if dmin < 0.5 or dmax > 0.99 * max_disp:  # flatten if a corner leaves (0, max_disp)
            a = b = 0.0
            c = dc
            dmin = dmax = dc
        tx0, ty0 = int(math.floor(u0)) - 1, max(0, int(math.floor(v0)) - 1)
        tx1, ty1 = int(math.ceil(u1)) + 2, min(h, int(math.ceil(v1)) + 2)
        if ty1 <= ty0:
            continue
        tex = _texture(rng, ty1 - ty0, tx1 - tx0, scale=radius)
        surfaces.append(_Surface(a, b, c, shape, tex, tx0, ty0, (dmin, dmax)))
    return surfaces


def _render(surfaces: Sequence[_Surface], h: int, w: int, view: str) -> tuple[np.ndarray, np.ndarray]:
    """Render one view. Returns ``(image float32 [h, w, 3], disparity float32 [h, w])``."""
    zbuf = np.full((h, w), -np.inf, dtype=np.float64)
    img = np.zeros((h, w, 3), dtype=np.float32)
    for s in surfaces:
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
        block = img[y0:y1, x0:x1]
        if view == "left":  # integer texture coordinates: a plain slice of the texture
            tex = s.texture[y0 - s.ty0 : y1 - s.ty0, x0 - s.tx0 : x1 - s.tx0]
            np.copyto(block, tex, where=upd[:, :, None])
        else:
            rows, cols = np.nonzero(upd)
            block[rows, cols] = s.sample(u[rows, cols], y0 + rows)
    return img, zbuf.astype(np.float32)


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
    """

    left: np.ndarray
    right: np.ndarray
    disparity: np.ndarray
    disparity_right: np.ndarray


def render_pair(height: int = 256, width: int = 512, max_disp: float = 192,
                seed: Union[int, Sequence[int], np.random.Generator] = 0) -> SyntheticPair:
    """Render one random scene into both views.

    Args:
        height, width: image size.
        max_disp: disparities lie in ``[0, 0.95 * max_disp]``; the nearest object is at about
            0.85-0.95 ``max_disp`` and the background starts near 0.
        seed: an int, a sequence of ints (``SeedSequence`` entropy) or a Generator.

    Returns:
        A :class:`SyntheticPair`.
    """
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(np.random.SeedSequence(seed))
    surfaces = _make_scene(rng, height, width, float(max_disp))
    left, disp = _render(surfaces, height, width, "left")
    right, disp_r = _render(surfaces, height, width, "right")
    to8 = lambda x: np.clip(np.round(x), 0, 255).astype(np.uint8)  # noqa: E731
    return SyntheticPair(to8(left), to8(right), disp, disp_r)


def _link_or_copy(src: Path, dst: Path) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    if dst.exists():
        dst.unlink()
    try:
        os.link(src, dst)
    except OSError:
        shutil.copyfile(src, dst)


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
) -> dict:
    """Write a synthetic SceneFlow-layout dataset (FlyingThings3D ``TRAIN`` / ``TEST``, subset ``A``).

    Args:
        out_dir: output root; ``load_sceneflow(out_dir, "train" | "test")`` reads it.
        num_pairs: total number of pairs (train + test).
        height, width: image size.
        max_disp: disparity range (see :func:`render_pair`).
        seed: base seed. Pair ``i`` of split ``s`` uses ``SeedSequence([seed, s, i])``, so a pair does
            not depend on ``num_pairs``; the same seed writes identical bytes.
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

    Returns:
        ``{"root": str, "train": n_train, "test": n_test, ...parameters}`` (all but ``root`` also
        written to ``out_dir/synthetic_sceneflow.json``).
    """
    if num_pairs < 1:
        raise ValueError(f"num_pairs must be >= 1, got {num_pairs}")
    if not passes or any(p not in ("finalpass", "cleanpass") for p in passes):
        raise ValueError(f"passes must be a non-empty subset of ('finalpass', 'cleanpass'), got {passes}")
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

    jobs = [("TRAIN", 0, i) for i in range(num_train)] + [("TEST", 1, i) for i in range(num_test)]
    if progress is None:
        progress = len(jobs) > 20
    iterator = jobs
    if progress:
        from tqdm.auto import tqdm

        iterator = tqdm(jobs, desc="synthetic SceneFlow", unit="pair")
    for part, code, i in iterator:
        pair = render_pair(height, width, max_disp, seed=[int(seed), code, i])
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

    meta = {
        "train": num_train, "test": num_test, "height": height, "width": width,
        "max_disp": max_disp, "seed": seed, "frames_per_sequence": frames_per_sequence,
        "passes": list(passes), "generator": "sg_stereo.data.synthetic",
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
    p.add_argument("--right-disparity", action="store_true", help="also write right-view disparities")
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
    if Path(args.out).exists() and not Path(args.out).is_dir():
        p.error(f"OUT {args.out} exists and is not a folder")
    try:
        meta = generate_synthetic_sceneflow(
            args.out, args.num, height=args.height, width=args.width, max_disp=args.max_disp,
            seed=args.seed, test_fraction=args.test_fraction, num_test=args.num_test,
            write_right_disparity=args.right_disparity, overwrite=args.overwrite,
            progress=False if args.no_progress else None,
        )
    except (ValueError, FileExistsError) as error:
        return fail(error)
    print(f"wrote {meta['train']} train + {meta['test']} test pairs ({args.height}x{args.width}) to {args.out}")
    return 0
