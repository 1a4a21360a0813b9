"""Stereo metrics: EPE, D1 and bad-k, per image and over a set.

* ``epe``: mean absolute disparity error in pixels.
* ``d1``: percentage of pixels whose error is > 3 px **and** > 5 % of the ground truth (the KITTI
  2015 outlier rule: ``|e| > 3 and |e| / |gt| > 0.05``).
* ``bad1``, ``bad2``, ``bad3``: percentage of pixels with error > 1, 2, 3 px.

Every metric is taken over a valid mask. Over a set, :class:`MetricAccumulator` reports both the mean
of the per-image values (GwcNet/MSNet style) and the pooled value over all valid pixels of all images
(the KITTI devkit style, ``*_pooled``).

Beyond the headline metrics: :func:`range_breakdown` / :class:`RangeAccumulator` split them by the
ground truth's place in the model's range (near 0, middle, last ``10`` px and beyond);
:func:`edge_breakdown` / :class:`EdgeAccumulator` split them into the pixels near a ground-truth depth edge
and the others; :func:`sparsification` scores an uncertainty estimate (sparsification curve, oracle, AUSE) and
:func:`multimodality` measures how much of a predicted distribution lies away from its mode.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

METRIC_NAMES = ("epe", "d1", "bad1", "bad2", "bad3")
THRESHOLDS = {"bad1": 1.0, "bad2": 2.0, "bad3": 3.0}


def _as_tensor(x) -> torch.Tensor:
    if isinstance(x, np.ndarray):
        return torch.from_numpy(np.ascontiguousarray(x))
    if isinstance(x, torch.Tensor):
        return x
    raise TypeError(f"expected a numpy array or torch tensor, got {type(x).__name__}")


def error_counts(pred, gt, valid=None) -> dict[str, float]:
    """Sums over one image's valid pixels: ``n`` (valid pixels), ``abs_err`` and the outlier counts.

    Args:
        pred, gt: ``[H, W]`` disparities in pixels (numpy or torch).
        valid: optional bool ``[H, W]``; pixels with non-finite ``gt`` are never valid.

    A non-finite prediction on a valid pixel counts as an infinite error (an outlier for every
    threshold, and an infinite EPE): a broken model must not score well.
    """
    pred, gt = _as_tensor(pred).double(), _as_tensor(gt).double()
    if pred.shape != gt.shape:
        raise ValueError(f"prediction {tuple(pred.shape)} and ground truth {tuple(gt.shape)} differ in shape")
    mask = torch.isfinite(gt)
    if valid is not None:
        valid = _as_tensor(valid).to(torch.bool)
        if valid.shape != gt.shape:
            raise ValueError(f"valid mask {tuple(valid.shape)} does not match ground truth {tuple(gt.shape)}")
        mask &= valid
    err = (pred[mask] - gt[mask]).abs()
    err = torch.where(torch.isnan(err), torch.full_like(err, float("inf")), err)
    g = gt[mask].abs()
    counts = {"n": float(mask.sum()), "abs_err": float(err.sum()), "d1": float(((err > 3.0) & (err > 0.05 * g)).sum())}
    for name, t in THRESHOLDS.items():
        counts[name] = float((err > t).sum())
    return counts


def _from_counts(c: dict[str, float]) -> dict[str, float]:
    n = c["n"]
    if n == 0:
        return {k: float("nan") for k in METRIC_NAMES}
    out = {"epe": c["abs_err"] / n}
    for k in ("d1", "bad1", "bad2", "bad3"):
        out[k] = 100.0 * c[k] / n
    return out


def _zero_counts() -> dict[str, float]:
    """The :func:`error_counts` of no pixel."""
    return {"n": 0.0, "abs_err": 0.0, "d1": 0.0, "bad1": 0.0, "bad2": 0.0, "bad3": 0.0}


def _pool_regions(totals: dict[str, dict[str, float]], counts_by_region: dict[str, dict[str, float]]) -> None:
    """Add one image's per-region :func:`error_counts` into ``totals`` (in place), region by region."""
    for name, counts in counts_by_region.items():
        total = totals.setdefault(name, _zero_counts())
        for k, v in counts.items():
            total[k] += v


def image_metrics(pred, gt, valid=None) -> dict[str, float]:
    """EPE (px), D1, bad-1/2/3 (%) of one image ``[H, W]``; NaN when no pixel is valid."""
    return _from_counts(error_counts(pred, gt, valid))


@dataclass
class MetricAccumulator:
    """Collects per-image metrics and summarises a set.

    ``update(pred, gt, valid, name)`` takes ``[H, W]`` or batched ``[B, H, W]`` arrays. Images with no
    valid pixel are recorded (with ``valid_pixels = 0``) but left out of the means.
    """

    per_image: list[dict] = field(default_factory=list)
    _totals: dict[str, float] = field(default_factory=_zero_counts)

    def update(self, pred, gt, valid=None, name: str | None = None) -> dict[str, float]:
        pred, gt = _as_tensor(pred), _as_tensor(gt)
        if pred.dim() == 3:
            vs = [None] * pred.shape[0] if valid is None else list(_as_tensor(valid))
            names = [None] * pred.shape[0] if name is None else list(name)
            return [self.update(p, g, v, n) for p, g, v, n in zip(pred, gt, vs, names)]
        counts = error_counts(pred, gt, valid)
        for k in self._totals:
            self._totals[k] += counts[k]
        record = {"name": name if name is not None else f"{len(self.per_image):06d}", "valid_pixels": int(counts["n"])}
        record.update(_from_counts(counts))
        self.per_image.append(record)
        return record

    def summary(self) -> dict[str, float]:
        """Means over images with valid pixels, the pooled values (``*_pooled``) and the image count."""
        scored = [r for r in self.per_image if r["valid_pixels"] > 0]
        out: dict[str, float] = {"images": float(len(scored))}
        for k in METRIC_NAMES:
            out[k] = float(np.mean([r[k] for r in scored])) if scored else float("nan")
        for k, v in _from_counts(self._totals).items():
            out[f"{k}_pooled"] = v
        return out


# --------------------------------------------------------------------------------------------------
# Errors by ground-truth disparity range

#: The three ground-truth ranges of :func:`range_breakdown`, in order.
RANGE_NAMES = ("low", "mid", "high")


def range_edges(max_disp: float, low: float = 10.0, high_margin: float = 10.0) -> dict[str, tuple[float, float]]:
    """The ground-truth intervals of :func:`range_breakdown`: ``low = [-inf, low)``,
    ``mid = [low, max_disp - high_margin)`` and ``high = [max_disp - high_margin, inf)`` (the last
    ``high_margin`` px of the model's range *and beyond*). When ``max_disp - high_margin < low`` the
    middle bin is empty and ``high`` starts at ``low``."""
    top = max(float(low), float(max_disp) - float(high_margin))
    return {"low": (float("-inf"), float(low)), "mid": (float(low), top), "high": (top, float("inf"))}


def range_counts(pred, gt, valid=None, max_disp: float = 192.0, low: float = 10.0,
                 high_margin: float = 10.0) -> dict[str, dict[str, float]]:
    """:func:`error_counts` of one image for each range of :func:`range_edges` (sums, to pool over images)."""
    gt_t = _as_tensor(gt)
    base = torch.ones_like(gt_t, dtype=torch.bool) if valid is None else _as_tensor(valid).to(torch.bool)
    out = {}
    for name, (lo, hi) in range_edges(max_disp, low, high_margin).items():
        out[name] = error_counts(pred, gt_t, base & (gt_t >= lo) & (gt_t < hi))
    return out


def _range_record(counts: dict[str, float], edges: tuple[float, float]) -> dict[str, float]:
    record = {"range": [None if not np.isfinite(e) else e for e in edges], "pixels": int(counts["n"])}
    record.update(_from_counts(counts))
    return record


def range_breakdown(pred, gt, valid=None, max_disp: float = 192.0, low: float = 10.0,
                    high_margin: float = 10.0) -> dict[str, dict[str, float]]:
    """EPE (px), D1, bad-1/2/3 (%) and the pixel count for the ground truth in three ranges.

    ``low``: ``gt < low``; ``mid``: ``low <= gt < max_disp - high_margin``; ``high``:
    ``gt >= max_disp - high_margin``, the last ``high_margin`` px of the model's range **and** anything
    beyond it that ``valid`` lets through (see :func:`range_edges`). Only pixels of ``valid`` with a
    finite ``gt`` count, so with an evaluation mask that already requires ``0 < gt < max_disp`` the
    ``low`` bin is ``(0, low)`` and ``high`` is ``[max_disp - high_margin, max_disp)``.

    Args:
        pred, gt: ``[H, W]`` (or any equal shape) disparities in pixels, numpy or torch.
        valid: optional bool mask of the same shape.
        max_disp: the model's range (``config.max_disp``).

    Returns:
        ``{"low" | "mid" | "high": {"range": [lo, hi], "pixels", "epe", "d1", "bad1", "bad2", "bad3"}}``
        (``None`` for an infinite end; metrics NaN for an empty bin).
    """
    edges = range_edges(max_disp, low, high_margin)
    counts = range_counts(pred, gt, valid, max_disp, low, high_margin)
    return {name: _range_record(counts[name], edges[name]) for name in RANGE_NAMES}


@dataclass
class RangeAccumulator:
    """Pools :func:`range_counts` over images: ``update(pred, gt, valid)`` per image, ``summary()`` gives
    :func:`range_breakdown`'s dict over every pixel of every image (the ``*_pooled`` convention)."""

    max_disp: float = 192.0
    low: float = 10.0
    high_margin: float = 10.0
    _totals: dict[str, dict[str, float]] = field(default_factory=dict)

    def update(self, pred, gt, valid=None) -> None:
        _pool_regions(self._totals, range_counts(pred, gt, valid, self.max_disp, self.low, self.high_margin))

    def summary(self) -> dict[str, dict[str, float]]:
        edges = range_edges(self.max_disp, self.low, self.high_margin)
        return {name: _range_record(self._totals.get(name, _zero_counts()), edges[name]) for name in RANGE_NAMES}


# --------------------------------------------------------------------------------------------------
# Errors near ground-truth discontinuities

#: The two regions of :func:`edge_breakdown`, in order.
EDGE_NAMES = ("edge", "interior")
#: :func:`edge_regions`' default radius (px): one cell of the quarter-resolution cost volume, the distance
#: over which the bilinear upsampling of the volume mixes the two sides of an edge.
EDGE_RADIUS = 4
#: :func:`discontinuities`' default jump (px) between 4-neighbours: a plane must be slanted by more than
#: 2 px of disparity per pixel to reach it, so only depth edges do.
EDGE_JUMP = 2.0


def discontinuities(gt, jump: float = EDGE_JUMP, holes_are_edges: bool = True) -> torch.Tensor:
    """The pixels on a ground-truth depth edge: bool ``[H, W]`` (or ``[..., H, W]`` for a batch of maps).

    A pixel with finite ground truth is on an edge when a 4-neighbour with finite ground truth differs
    from it by more than ``jump`` px, or (``holes_are_edges``) when a 4-neighbour has none: in a dense
    ground truth (Middlebury, the synthetic sets) a hole is an occlusion, which lies beside a depth edge.
    Pass ``holes_are_edges=False`` for a sparse ground truth (KITTI's LiDAR), whose holes are not edges.
    The image border is not an edge.

    Args:
        gt: ``[H, W]`` or ``[..., H, W]`` disparities in pixels (numpy or torch), non-finite where there is
            none (a map that marks missing pixels with 0 must set them to NaN first).
        jump: the largest difference (px) between 4-neighbours that is not an edge.
    """
    g = _as_tensor(gt).double()
    if g.dim() < 2:
        raise ValueError(f"expected a [H, W] (or [..., H, W]) ground truth, got shape {tuple(g.shape)}")
    has = torch.isfinite(g)
    edge = torch.zeros_like(has)
    for dim in (g.dim() - 2, g.dim() - 1):
        n = g.shape[dim] - 1
        a, b = g.narrow(dim, 0, n), g.narrow(dim, 1, n)
        ha, hb = has.narrow(dim, 0, n), has.narrow(dim, 1, n)
        step = ha & hb & ((a - b).abs() > jump)
        if holes_are_edges:
            step_a = step | (ha & ~hb)  # a is on an edge when b is a hole
            step_b = step | (hb & ~ha)
        else:
            step_a = step_b = step
        edge.narrow(dim, 0, n).logical_or_(step_a)
        edge.narrow(dim, 1, n).logical_or_(step_b)
    return edge & has


def edge_regions(gt, valid=None, radius: int = EDGE_RADIUS, jump: float = EDGE_JUMP,
                 holes_are_edges: bool = True) -> dict[str, torch.Tensor]:
    """``{"edge", "interior"}`` bool ``[H, W]`` (or ``[..., H, W]``) masks: the pixels with ground truth (and
    in ``valid``) within ``radius`` px (a ``(2 * radius + 1)``-square) of a :func:`discontinuities` pixel, and
    the others."""
    if radius < 0:
        raise ValueError(f"radius must be >= 0, got {radius}")
    g = _as_tensor(gt)
    edges = discontinuities(g, jump, holes_are_edges)
    flat = edges.reshape(-1, 1, *edges.shape[-2:]).float()
    near = (torch.nn.functional.max_pool2d(flat, 2 * radius + 1, stride=1, padding=radius) > 0).reshape(edges.shape)
    base = torch.isfinite(g.double())
    if valid is not None:
        valid = _as_tensor(valid).to(torch.bool)
        if valid.shape != g.shape:
            raise ValueError(f"valid mask {tuple(valid.shape)} does not match ground truth {tuple(g.shape)}")
        base &= valid
    return {"edge": base & near, "interior": base & ~near}


def edge_counts(pred, gt, valid=None, radius: int = EDGE_RADIUS, jump: float = EDGE_JUMP,
                holes_are_edges: bool = True) -> dict[str, dict[str, float]]:
    """:func:`error_counts` of one image for each region of :func:`edge_regions` (sums, to pool over images)."""
    regions = edge_regions(gt, valid, radius, jump, holes_are_edges)
    return {name: error_counts(pred, gt, regions[name]) for name in EDGE_NAMES}


def _edge_record(counts: dict[str, float], total: float) -> dict[str, float]:
    record = {"pixels": int(counts["n"]), "share": 100.0 * counts["n"] / total if total else float("nan")}
    record.update(_from_counts(counts))
    return record


def edge_breakdown(pred, gt, valid=None, radius: int = EDGE_RADIUS, jump: float = EDGE_JUMP,
                   holes_are_edges: bool = True) -> dict[str, dict[str, float]]:
    """EPE (px), D1, bad-1/2/3 (%) near ground-truth depth edges and away from them.

    ``edge``: the pixels within ``radius`` px of a :func:`discontinuities` pixel (a jump of more than
    ``jump`` px to a 4-neighbour, or, with ``holes_are_edges``, a neighbour without ground truth);
    ``interior``: the other pixels. Only pixels of ``valid`` with a finite ``gt`` count.

    Returns:
        ``{"edge" | "interior": {"pixels", "share" (% of the scored pixels), "epe", "d1", "bad1", "bad2",
        "bad3"}}`` (metrics NaN for an empty region).
    """
    counts = edge_counts(pred, gt, valid, radius, jump, holes_are_edges)
    total = sum(c["n"] for c in counts.values())
    return {name: _edge_record(counts[name], total) for name in EDGE_NAMES}


@dataclass
class EdgeAccumulator:
    """Pools :func:`edge_counts` over images: ``update(pred, gt, valid)`` per image, ``summary()`` gives
    :func:`edge_breakdown`'s dict over every pixel of every image."""

    radius: int = EDGE_RADIUS
    jump: float = EDGE_JUMP
    holes_are_edges: bool = True
    _totals: dict[str, dict[str, float]] = field(default_factory=dict)

    def update(self, pred, gt, valid=None) -> None:
        _pool_regions(self._totals, edge_counts(pred, gt, valid, self.radius, self.jump, self.holes_are_edges))

    def summary(self) -> dict[str, dict[str, float]]:
        totals = {name: self._totals.get(name, _zero_counts()) for name in EDGE_NAMES}
        n = sum(c["n"] for c in totals.values())
        return {name: _edge_record(totals[name], n) for name in EDGE_NAMES}


# --------------------------------------------------------------------------------------------------
# Confidence: sparsification curves and AUSE; multimodality of the predicted distribution

#: The default removal fractions of :func:`sparsification`: 0, 0.01, ..., 0.99.
SPARSIFICATION_FRACTIONS = np.linspace(0.0, 0.99, 100)


def _remaining_means(errors_in_keep_order: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """Mean of the first ``keep[j]`` entries, for every ``j``."""
    csum = np.concatenate([[0.0], np.cumsum(errors_in_keep_order, dtype=np.float64)])
    return csum[keep] / keep


def sparsification(errors, uncertainty, fractions=None, normalize: bool = False) -> dict[str, object]:
    """Sparsification curve of an uncertainty estimate, its oracle, and the AUSE.

    For every fraction ``f`` the ``k = floor(f * n)`` pixels of highest ``uncertainty`` are removed and the
    mean ``errors`` of the ``n - k`` others is the curve's value; the oracle removes the ``k`` largest
    errors instead (the best any ordering can do). Ties in ``uncertainty`` are broken by position (a
    stable sort), so the result is deterministic. ``AUSE = trapz(curve - oracle, fractions)``; it is 0
    exactly when the uncertainty orders the pixels as their errors do, and ``>= 0`` always.

    **Normalisation.** By default (``normalize=False``) the curves are the plain mean EPE (px) of the
    remaining pixels and the AUSE is in pixels (times the unit of ``fractions``). With ``normalize=True``
    both curves are divided by the full-set mean error (``curve[f = 0]``, the convention of Ilg et al.
    2018), making the AUSE unitless and comparable across models of different accuracy. Either way the
    result holds ``ause`` for the chosen convention and ``ause_normalized`` / ``epe`` to convert.

    Args:
        errors: per-pixel errors (e.g. ``|pred - gt|`` over the valid pixels), any shape (flattened).
        uncertainty: per-pixel uncertainties of the same size (larger = less certain).
        fractions: increasing removal fractions in ``[0, 1)`` (default :data:`SPARSIFICATION_FRACTIONS`).
        normalize: divide the curves by the full-set mean error (see above).

    Returns:
        ``{"fractions", "curve", "oracle"}`` (numpy float64 arrays), ``"ause"``, ``"ause_normalized"``,
        ``"epe"`` (the full-set mean error) and ``"pixels"``.
    """
    e = np.asarray(errors, dtype=np.float64).ravel()
    u = np.asarray(uncertainty, dtype=np.float64).ravel()
    if e.shape != u.shape:
        raise ValueError(f"errors ({e.size}) and uncertainty ({u.size}) differ in size")
    if e.size == 0:
        raise ValueError("sparsification needs at least one pixel")
    if not (np.isfinite(e).all() and np.isfinite(u).all()):
        raise ValueError("errors and uncertainty must be finite (mask the non-finite pixels out first)")
    f = SPARSIFICATION_FRACTIONS if fractions is None else np.asarray(fractions, dtype=np.float64).ravel()
    if f.size < 2 or (f < 0).any() or (f >= 1).any() or (np.diff(f) <= 0).any():
        raise ValueError("fractions must be at least two increasing values in [0, 1)")
    n = e.size
    keep = n - np.floor(f * n + 1e-9).astype(np.int64)  # the 1e-9 keeps 0.3 * 10 from flooring to 2
    keep = np.maximum(keep, 1)
    by_certainty = e[np.argsort(u, kind="stable")]  # most certain first: the kept pixels are a prefix
    curve = _remaining_means(by_certainty, keep)
    oracle = _remaining_means(np.sort(e), keep)
    epe = float(e.mean())
    gap = curve - oracle
    ause_px = float(np.sum(0.5 * (gap[1:] + gap[:-1]) * np.diff(f)))  # the trapezoid rule
    ause_norm = ause_px / epe if epe > 0 else 0.0
    if normalize:
        scale = epe if epe > 0 else 1.0
        curve, oracle = curve / scale, oracle / scale
    return {"fractions": f, "curve": curve, "oracle": oracle, "ause": ause_norm if normalize else ause_px,
            "ause_normalized": ause_norm, "epe": epe, "pixels": int(n), "normalized": bool(normalize)}


def multimodality(probability: torch.Tensor, bin_values: torch.Tensor | None = None, valid=None,
                  radius: float | None = None) -> tuple[torch.Tensor, float]:
    """Share of the predicted probability mass away from the mode: ``1 - mass(|v - v_mode| <= radius)``.

    The mode is the argmax bin (the first one on ties); the window is the mode and its neighbours within
    ``radius`` (default: one bin width, i.e. the bins ``mode - 1 .. mode + 1``), cut at the range ends (a
    mode in the first bin keeps only bins 0 and 1). The mass is relative to the pixel's total mass. 0 for a
    distribution inside three adjacent bins; close to 1 - (mode's peak) for a second, distant peak.

    Args:
        probability: ``[B, D, H, W]`` distributions over ``D`` bins.
        bin_values: ``[D]`` disparity of every bin (e.g. ``Regression.bin_values``); with ``None`` the
            bins are ``0 .. D - 1``. Must be evenly spaced when ``radius`` is left to its default.
        valid: optional bool ``[B, H, W]`` pixels for the mean.
        radius: half-width of the window around the mode, in the unit of ``bin_values``.

    Returns:
        ``(share, mean)``: the per-pixel share ``[B, H, W]`` (float32 or float64) and its mean over the
        valid pixels (NaN when none is valid).
    """
    p = _as_tensor(probability)
    if p.dim() != 4:
        raise ValueError(f"probability must be [B, D, H, W], got shape {tuple(p.shape)}")
    p = p.float() if p.dtype not in (torch.float32, torch.float64) else p
    d = p.shape[1]
    values = torch.arange(d, dtype=p.dtype, device=p.device) if bin_values is None else \
        _as_tensor(bin_values).to(device=p.device, dtype=p.dtype).reshape(-1)
    if values.numel() != d:
        raise ValueError(f"bin_values has {values.numel()} entries for {d} bins")
    if radius is None:
        if d > 1:
            steps = values[1:] - values[:-1]
            if not torch.allclose(steps, steps[:1].expand_as(steps), rtol=1e-5, atol=1e-6):
                raise ValueError("bin_values are not evenly spaced: pass radius explicitly")
            radius = float(steps[0].abs())
        else:
            radius = 0.0
    mode = p.argmax(dim=1, keepdim=True)  # [B, 1, H, W]
    v = values.view(1, d, 1, 1)
    v_mode = torch.gather(v.expand(p.shape[0], d, *p.shape[2:]), 1, mode)
    tol = 1e-6 * max(1.0, float(radius))
    window = (v - v_mode).abs() <= radius + tol
    total = p.sum(dim=1)
    inside = torch.where(window, p, torch.zeros_like(p)).sum(dim=1)
    share = (1.0 - inside / total.clamp_min(torch.finfo(p.dtype).tiny)).clamp(0.0, 1.0)
    if valid is None:
        mask = torch.ones_like(share, dtype=torch.bool)
    else:
        mask = _as_tensor(valid).to(device=share.device, dtype=torch.bool)
        if mask.shape != share.shape:
            raise ValueError(f"valid mask {tuple(mask.shape)} does not match the distribution's pixels {tuple(share.shape)}")
    mean = float(share[mask].double().mean()) if bool(mask.any()) else float("nan")
    return share, mean
