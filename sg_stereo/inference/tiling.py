"""Big images in bounded memory: the pair cut into overlapping tiles, each run alone, blended back.

A network's peak memory grows with the pixel count (the cost volume is ``[B, C, D/4, H/4, W/4]``), so a
20-megapixel pair needs tens of GB in one pass. :func:`plan_tiles` cuts the left image into a grid of *cores*
that cover it; each tile's network input is its core grown by ``overlap`` pixels on every inner side (the
blending band) plus ``context`` more (so that the band is predicted with context of its own), and on the left
by the model's disparity reach (``max_disp + d_ext``): a left pixel at column ``x`` matches right columns down
to ``x - max_disp``, so the right crop must extend that far. Rows need no such reach (the pair is rectified).

:func:`predict_tiled` runs every tile through a ``run(left, right) -> (disparity, uncertainty)`` callable
(the predictor's own padded forward) and blends the outputs: inside each overlap band the two tiles' weights
ramp linearly (they sum to one), elsewhere one tile's output is kept as it is. Peak memory is that of one
tile's forward plus the full-size output maps, whatever the image size.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Optional

import torch

__all__ = ["Tile", "plan_tiles", "predict_tiled", "tile_pixels"]

#: Default band (px) over which two neighbouring tiles are blended, and the extra context beyond it.
DEFAULT_OVERLAP = 32
DEFAULT_CONTEXT = 32


@dataclass(frozen=True)
class Tile:
    """One tile: ``core`` (rows ``y0:y1``, columns ``x0:x1``) is the part it owns, ``band`` the core grown by
    the blending overlap on inner sides, ``window`` the network input (band plus context, plus the disparity
    reach on the left). All ``(y0, y1, x0, x1)`` in image pixels, end-exclusive."""

    core: tuple[int, int, int, int]
    band: tuple[int, int, int, int]
    window: tuple[int, int, int, int]

    @property
    def input_pixels(self) -> int:
        y0, y1, x0, x1 = self.window
        return (y1 - y0) * (x1 - x0)


def _cuts(length: int, parts: int) -> list[tuple[int, int]]:
    edges = [round(i * length / parts) for i in range(parts + 1)]
    return [(a, b) for a, b in zip(edges[:-1], edges[1:])]


def _grid(height: int, width: int, rows: int, cols: int, reach: int, overlap: int, context: int) -> list[Tile]:
    tiles = []
    for y0, y1 in _cuts(height, rows):
        for x0, x1 in _cuts(width, cols):
            by0, by1 = max(0, y0 - overlap), min(height, y1 + overlap)
            bx0, bx1 = max(0, x0 - overlap), min(width, x1 + overlap)
            wy0, wy1 = max(0, by0 - context), min(height, by1 + context)
            wx0, wx1 = max(0, bx0 - context - reach), min(width, bx1 + context)
            tiles.append(Tile((y0, y1, x0, x1), (by0, by1, bx0, bx1), (wy0, wy1, wx0, wx1)))
    return tiles


def plan_tiles(height: int, width: int, max_pixels: int, reach: int, overlap: int = DEFAULT_OVERLAP,
               context: int = DEFAULT_CONTEXT, pixels: Optional[Callable[[int, int], int]] = None) -> list[Tile]:
    """The fewest tiles whose network inputs each hold at most ``max_pixels`` pixels.

    Args:
        height, width: the image size.
        max_pixels: the largest network input per tile (pixels, as counted by ``pixels``).
        reach: the model's disparity reach in pixels (``max_disp + d_ext``).
        overlap, context: the blending band and the context beyond it (px).
        pixels: ``(h, w) -> pixels`` of a window as the network sees it (e.g. after padding to the model's
            input multiple); default ``h * w``.

    Returns:
        One :class:`Tile` when the whole image fits; otherwise a grid, rows by columns, the fewest tiles
        first. ``ValueError`` when even a tile of one ``input_multiple``-high row band cannot fit (the
        disparity reach alone is too wide for ``max_pixels``), naming the smallest budget that works.
    """
    count = pixels or (lambda h, w: h * w)
    if height < 1 or width < 1:
        raise ValueError(f"image size must be positive, got {height}x{width}")
    if count(height, width) <= max_pixels:
        return _grid(height, width, 1, 1, reach, overlap, context)
    best: Optional[list[Tile]] = None
    max_rows = max(1, math.ceil(height / 16))
    max_cols = max(1, math.ceil(width / 16))
    for n in range(2, max_rows * max_cols + 1):
        for rows in range(1, min(n, max_rows) + 1):
            if n % rows:
                continue
            cols = n // rows
            if cols > max_cols:
                continue
            tiles = _grid(height, width, rows, cols, reach, overlap, context)
            if all(count(t.window[1] - t.window[0], t.window[3] - t.window[2]) <= max_pixels for t in tiles):
                area = sum(t.input_pixels for t in tiles)
                if best is None or area < sum(t.input_pixels for t in best):
                    best = tiles
        if best is not None:
            return best
        if n > 4096:
            break
    smallest = count(min(height, 16 + 2 * (overlap + context)), min(width, 16 + reach + 2 * (overlap + context)))
    raise ValueError(f"max_megapixels={max_pixels / 1e6:g} is too small for a {height}x{width} image with a disparity "
                     f"reach of {reach} px: a tile needs at least {smallest / 1e6:.3f} MP")


def _ramp(length: int, start: int, stop: int, lo_inner: bool, hi_inner: bool, overlap: int) -> torch.Tensor:
    """1D blending weights over ``start:stop`` (a band): rising over the first ``2 * overlap`` pixels on an
    inner low side, falling over the last ``2 * overlap`` on an inner high side, 1 elsewhere."""
    x = torch.arange(start, stop, dtype=torch.float32) + 0.5
    w = torch.ones(stop - start)
    if lo_inner and overlap:
        w = torch.minimum(w, ((x - start) / (2 * overlap)).clamp(0, 1))
    if hi_inner and overlap:
        w = torch.minimum(w, ((stop - x) / (2 * overlap)).clamp(0, 1))
    return w


def predict_tiled(left: torch.Tensor, right: torch.Tensor, run: Callable[[torch.Tensor, torch.Tensor], tuple],
                  tiles: list[Tile], overlap: int = DEFAULT_OVERLAP,
                  progress: Optional[Callable[[int, int], None]] = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Disparity and uncertainty of ``[B, 3, H, W]`` pairs from tiles.

    ``run(left_crop, right_crop)`` returns ``(disparity, uncertainty)``, float ``[B, h, w]`` for the crop;
    ``tiles`` come from :func:`plan_tiles`. Returns float32 ``[B, H, W]`` maps on the CPU."""
    b, _, height, width = left.shape
    disparity = torch.zeros(b, height, width)
    uncertainty = torch.zeros(b, height, width)
    weight = torch.zeros(height, width)
    for k, tile in enumerate(tiles):
        wy0, wy1, wx0, wx1 = tile.window
        by0, by1, bx0, bx1 = tile.band
        d, u = run(left[..., wy0:wy1, wx0:wx1], right[..., wy0:wy1, wx0:wx1])
        wy = _ramp(height, by0, by1, by0 > 0, by1 < height, overlap)
        wx = _ramp(width, bx0, bx1, bx0 > 0, bx1 < width, overlap)
        w = wy[:, None] * wx[None, :]
        rows, cols = slice(by0 - wy0, by1 - wy0), slice(bx0 - wx0, bx1 - wx0)
        disparity[:, by0:by1, bx0:bx1] += w * d[:, rows, cols].float().cpu()
        uncertainty[:, by0:by1, bx0:bx1] += w * u[:, rows, cols].float().cpu()
        weight[by0:by1, bx0:bx1] += w
        if progress is not None:
            progress(k + 1, len(tiles))
    return disparity / weight, uncertainty / weight


def tile_pixels(multiple: int, least: int) -> Callable[[int, int], int]:
    """A window's pixel count as the network sees it: padded to ``multiple``, each side at least ``least``."""
    def count(h: int, w: int) -> int:
        return (math.ceil(max(h, least) / multiple) * multiple) * (math.ceil(max(w, least) / multiple) * multiple)
    return count
