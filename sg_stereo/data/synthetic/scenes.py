"""Scene geometry of the synthetic scenes: planar shapes, textured planes and the random scene layouts.

A scene is a slanted, textured background plane plus many textured, slanted planar shapes
(ellipses, star polygons, smooth blobs) at random depths. A plane has the left-view disparity
``d(x, y) = a*x + b*y + c`` (pixel centres at integer coordinates); shapes and textures are defined
in left-view coordinates.

Versions (``generator_version``): ``"3"`` (:func:`_make_scene_v3`) is version 2's layout plus thin
structures (fences, grilles, wires, poles), curved surfaces, textureless and repeated-pattern surfaces
(:mod:`.structures`), rendered with camera effects (JPEG, vignetting, defocus, a vertical misalignment).
``"2"`` (default, :func:`_make_scene_v2`) places 6-16 objects
(``num_objects``) anywhere in ``[0, 0.95 * max_disp]``, some large, many cut by the image borders.
``"1"`` (:func:`_make_scene`) is the earlier scene layout (4-8 objects near the top of the range); with
``textures="procedural", photometric=False`` it reproduces the earlier generator's outputs bit for bit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Sequence, Union

import numpy as np

from . import structures
from .textures import TEXTURE_MODES, _surface_texture, _texture

#: Version of the default scene generator, written to ``synthetic_sceneflow.json``.
GENERATOR_VERSION = "2"
GENERATOR_VERSIONS = ("1", "2", "3")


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
        if self.kind == "lattice":
            return structures.lattice_contains(du, dv, self.params)
        if self.kind == "strip":
            return structures.strip_contains(du, dv, self.params)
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
    """A textured plane ``d = a*x + b*y + c`` (left view), optionally curved (``curve = (k, m, px, py)``
    adds ``k*(x - px)**2 + m*(y - py)**2``) and bounded by a shape."""

    a: float
    b: float
    c: float
    shape: Optional[_Shape]
    texture: np.ndarray  # float32 [th, tw, 3], left-view coords from (tx0, ty0)
    tx0: int
    ty0: int
    d_range: tuple[float, float]  # disparity extremes over the surface's extent
    curve: Optional[tuple] = None

    def disparity(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Left-view disparity at left-view ``(x, y)``."""
        return structures.curved_disparity(x, y, (self.a, self.b, self.c), self.curve)

    def right_disparity(self, xr: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Disparity seen from the right view at ``(xr, y)`` (``-inf`` where the surface does not reach)."""
        return structures.right_disparity(xr, y, (self.a, self.b, self.c), self.curve)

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


def _slanted_plane(rng: np.random.Generator, shape: _Shape, dc: float, slant: tuple[float, float], d_floor: float,
                   max_disp: float) -> tuple[float, float, float, float, float]:
    """A random plane through disparity ``dc`` at the shape's centre: ``(a, b, c, dmin, dmax)``. Its slopes are
    at most ``min(slant[0], slant[1] * dc / half-extent)``; flattened (fronto-parallel) when a corner of the
    shape's bounding box would leave ``(d_floor, 0.99 * max_disp)``."""
    u0, v0, u1, v1 = shape.bbox
    ext = max(u1 - u0, v1 - v0) / 2 + 1
    smax = min(slant[0], slant[1] * dc / ext)
    a, b = rng.uniform(-smax, smax), rng.uniform(-smax, smax)
    c = dc - a * shape.cx - b * shape.cy
    corners = [a * x + b * y + c for x in (u0, u1) for y in (v0, v1)]
    dmin, dmax = min(corners), max(corners)
    if dmin < d_floor or dmax > 0.99 * max_disp:
        return 0.0, 0.0, dc, dc, dc
    return a, b, c, dmin, dmax


def _object(rng: np.random.Generator, h: int, w: int, max_disp: float, dc: float, cx: float, cy: float,
            radius: float, d_floor: float, textures: str, clip_texture: bool = True) -> Optional[_Surface]:
    """A random slanted shape centred at ``(cx, cy)`` with disparity ``dc`` there; flattened when a
    corner of its bounding box would leave ``(d_floor, 0.99 * max_disp)``."""
    shape = _random_shape(rng, cx, cy, radius)
    u0, v0, u1, v1 = shape.bbox
    a, b, c, dmin, dmax = _slanted_plane(rng, shape, dc, (0.3, 0.15), d_floor, max_disp)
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


def _extent_range(surface: _Surface, h: int, w: int) -> tuple[float, float]:
    """Disparity extremes of a curved surface over its bounding box (evaluated on the pixel grid and at the
    box corners)."""
    u0, v0, u1, v1 = surface.shape.bbox
    xs = np.concatenate([np.arange(math.floor(u0), math.ceil(u1) + 1, dtype=np.float64), [u0, u1]])
    ys = np.concatenate([np.arange(math.floor(v0), math.ceil(v1) + 1, dtype=np.float64), [v0, v1]])
    d = surface.disparity(xs[None, :], ys[:, None])
    return float(d.min()), float(d.max())


def _thin_object(rng: np.random.Generator, h: int, w: int, max_disp: float, dc: float, d_floor: float,
                 textures: str, wire: bool) -> Optional[_Surface]:
    """A fence or grille (``wire=False``) or a wire or pole crossing much of the image (``wire=True``),
    slightly slanted, at disparity ``dc`` at its centre."""
    size = min(h, w)
    cx, cy = rng.uniform(0.0, w), rng.uniform(0.0, h)
    if wire:
        params = structures.random_strip_params(rng, rng.uniform(0.5, 1.5) * max(h, w))
        theta, half_len, half_w = params
        ex = abs(half_len * math.cos(theta)) + abs(half_w * math.sin(theta))
        ey = abs(half_len * math.sin(theta)) + abs(half_w * math.cos(theta))
        shape = _Shape("strip", cx, cy, params, (cx - ex, cy - ey, cx + ex, cy + ey))
    else:
        radius = size * rng.uniform(0.2, 0.45)
        params = structures.random_lattice_params(rng, radius)
        e = math.hypot(params[1], params[2])
        shape = _Shape("lattice", cx, cy, params, (cx - e, cy - e, cx + e, cy + e))
    u0, v0, u1, v1 = shape.bbox
    a, b, c, dmin, dmax = _slanted_plane(rng, shape, dc, (0.2, 0.1), d_floor, max_disp)
    tx0, ty0 = max(int(math.floor(u0)) - 1, -1), max(0, int(math.floor(v0)) - 1)
    tx1, ty1 = min(int(math.ceil(u1)) + 2, w + int(math.ceil(dmax)) + 2), min(h, int(math.ceil(v1)) + 2)
    if ty1 <= ty0 or tx1 <= tx0:
        return None
    tex = _surface_texture(rng, ty1 - ty0, tx1 - tx0, size / 6, textures)
    return _Surface(a, b, c, shape, tex, tx0, ty0, (dmin, dmax))


def _v3_texture(rng: np.random.Generator, surface: _Surface, share: float) -> None:
    """Replace the surface's texture by a textureless one or a repeated pattern, each with probability ``share``."""
    r = rng.random()
    th, tw = surface.texture.shape[:2]
    if r < share:
        surface.texture = structures.flat_texture(rng, th, tw)
    elif r < 2 * share:
        surface.texture = structures.periodic_texture(rng, th, tw)


def _make_scene_v3(rng: np.random.Generator, h: int, w: int, max_disp: float, textures: str,
                   num_objects: tuple[int, int]) -> list[_Surface]:
    """Version 3 scenes: version 2's layout, a third of its objects curved (bulges and hollows of up to
    8 % of their disparity), 12 % of the surfaces textureless and 12 % a repeated pattern (the background: 8 %
    each), then 1-3 fences or grilles and 0-3 wires or poles at random depths (:mod:`.structures`)."""
    surfaces = _make_scene_v2(rng, h, w, max_disp, textures, num_objects)
    background = surfaces[0]
    d_floor = background.d_range[1] + 0.005 * max_disp
    _v3_texture(rng, background, 0.08)
    for s in surfaces[1:]:
        _v3_texture(rng, s, 0.12)
        if rng.random() < 1 / 3 and s.shape is not None:
            u0, v0, u1, v1 = s.shape.bbox
            extent = max(u1 - u0, v1 - v0) / 2 + 1
            dc = s.a * s.shape.cx + s.b * s.shape.cy + s.c
            curved = _Surface(s.a, s.b, s.c, s.shape, s.texture, s.tx0, s.ty0, s.d_range,
                              structures.random_curve(rng, s.a, s.shape.cx, s.shape.cy, extent, 0.08 * dc))
            lo, hi = _extent_range(curved, h, w)
            if lo > d_floor and hi < 0.99 * max_disp and curved.tx0 + curved.texture.shape[1] >= min(u1 + 1, w + hi):
                curved.d_range = (lo, hi)
                surfaces[surfaces.index(s)] = curved
    near, top = d_floor + 0.02 * max_disp, 0.95 * max_disp
    for wire, count in ((False, int(rng.integers(1, 4))), (True, int(rng.integers(0, 4)))):
        for _ in range(count):
            thin = _thin_object(rng, h, w, max_disp, float(rng.uniform(near, top)), d_floor, textures, wire)
            if thin is not None:
                surfaces.append(thin)
    return surfaces


# ============================================================================================
# Scene options; hand-built surfaces (tests)
# ============================================================================================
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
