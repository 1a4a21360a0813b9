"""Sampling-Gaussian targets and the losses the paper compares.

Everything works on distributions laid out ``[B, bins, H, W]`` and ground truth in *bin coordinates*
``mu`` ``[B, H, W]`` (see :func:`sg_stereo.ops.disparity_to_bin`). Pixels outside the valid mask never
contribute, and a batch with no valid pixel gives a loss of exactly 0 (with a zero gradient), never NaN.

* :func:`sampling_gaussian` -- the SG target: a Gaussian sampled at the bin positions, normalised
  (``target="unbiased"``: re-centred so that its mean is exactly ``mu``, see :func:`unbiased_center`).
* :func:`sg_loss` -- ``mean_i |p_i - q_i| - sg_lambda * cos(p, q)`` averaged over valid pixels.
* :func:`smooth_l1_loss`, :func:`cross_entropy_loss`, :func:`laplacian_target` -- the comparisons.
* :func:`head_loss` -- the one entry point the models call with their :class:`~sg_stereo.SGConfig`.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import torch
import torch.nn.functional as F

from .configuration_sg import SG_TARGET_MODES

if TYPE_CHECKING:  # pragma: no cover
    from .configuration_sg import SGConfig
    from .ops import Regression


def _bin_positions(num_bins: int, like: torch.Tensor) -> torch.Tensor:
    """Bin indices ``0 .. num_bins-1`` shaped ``[1, num_bins, 1, 1]`` in ``like``'s dtype/device."""
    dtype = like.dtype if like.is_floating_point() else torch.float32
    return torch.arange(num_bins, device=like.device, dtype=dtype).view(1, num_bins, 1, 1)


def _safe_mu(mu: torch.Tensor) -> torch.Tensor:
    """Replace non-finite centres by 0 so masked pixels cannot produce NaN."""
    return torch.where(torch.isfinite(mu), mu, torch.zeros_like(mu))


SG_TARGETS = SG_TARGET_MODES  # the Sampling-Gaussian targets, as SGConfig.sg_target names them


def _gaussian_logits(center: torch.Tensor, num_bins: int, sigma: float) -> torch.Tensor:
    d = _bin_positions(num_bins, center) - center.unsqueeze(1)
    return -(d * d) / (2.0 * sigma * sigma)


def sampling_gaussian(mu: torch.Tensor, num_bins: int, sigma: float, target: str = "sampled") -> torch.Tensor:
    """The Sampling-Gaussian target.

    ``q_i = exp(-(i - c)^2 / (2 sigma^2)) / sum_j exp(-(j - c)^2 / (2 sigma^2))`` with the centre
    ``c = mu`` (``target="sampled"``, the paper's target) or ``c = unbiased_center(mu, num_bins, sigma)``
    (``target="unbiased"``). The sampled target's mean ``sum_i q_i i`` is not ``mu``: the sampling at
    integer bins moves it by up to 2.26e-2 bins at ``sigma = 0.5`` (periodically in ``mu``) and the
    truncation at the range ends pulls it inward by much more. The unbiased target has mean ``mu``
    (to float precision) for every ``mu`` in ``[0, num_bins - 1]`` (``mu`` outside is clamped in first).

    Args:
        mu: ``[B, H, W]`` centres in bin coordinates (non-finite entries are treated as 0; mask them).
        num_bins: number of bins of the distribution.
        sigma: width in bins, ``> 0``.
        target: ``"sampled"`` (default) or ``"unbiased"``.

    Returns:
        ``[B, num_bins, H, W]`` float tensor summing to 1 over dim 1.
    """
    if not sigma > 0:
        raise ValueError(f"sigma must be > 0, got {sigma!r}")
    if mu.dim() != 3:
        raise ValueError(f"mu must be [B, H, W], got shape {tuple(mu.shape)}")
    if target not in SG_TARGETS:
        raise ValueError(f"target must be one of {list(SG_TARGETS)}, got {target!r}")
    mu = _safe_mu(mu.float() if not mu.is_floating_point() else mu)
    if target == "unbiased":
        mu = unbiased_center(mu, num_bins, sigma).to(mu.dtype)
    # Normalising with a log-sum-exp keeps q well defined even far outside the range.
    return torch.softmax(_gaussian_logits(mu, num_bins, sigma), dim=1)


def target_mean(q: torch.Tensor) -> torch.Tensor:
    """The mean bin coordinate ``sum_i q_i i`` of distributions ``[B, bins, H, W]`` -> ``[B, H, W]``."""
    return (q * _bin_positions(q.shape[1], q)).sum(dim=1)


@torch.no_grad()
def unbiased_center(mu: torch.Tensor, num_bins: int, sigma: float, max_iter: int = 30) -> torch.Tensor:
    """The centre ``c`` whose normalised sampled Gaussian (:func:`sampling_gaussian` at ``c``) has mean ``mu``.

    The mean ``m(c) = sum_i q_i(c) i`` is strictly increasing in ``c``: ``dm/dc = Var_q(i) / sigma^2`` (the
    derivative of ``log q_i`` is ``(i - m) / sigma^2``), and it runs from bin 0 (``c -> -inf``) to bin
    ``N - 1`` (``c -> +inf``). So every ``mu`` strictly inside ``(0, N - 1)`` has exactly one centre. ``mu``
    outside ``[0, N - 1]`` cannot be reached: it is clamped into ``[eps, N - 1 - eps]`` first, ``eps = 1e-6``
    bins (an end bin's target is then the one-sided Gaussian whose mean is ``1e-6`` bins inside that end).

    The solve, per pixel and vectorised, starts at ``c = mu`` and takes Newton steps on the *logit* of the
    mean's place in the range, ``h(c) = log(m / (N - 1 - m)) - log(mu / (N - 1 - mu))``, with
    ``h'(c) = Var_q / sigma^2 * (1 / m + 1 / (N - 1 - m))``. In the interior this is Newton on
    ``m(c) - mu`` up to a smooth monotone change of variable (quadratic convergence from the sampled
    target's bias of <= 2.26e-2 bins at ``sigma = 0.5``: 2-3 steps); near the ends, where ``m`` approaches
    its limit exponentially in ``c`` and plain Newton would creep by ``~sigma^2`` per step, ``h`` stays close
    to linear in ``c``. Every step is safeguarded by a bracket ``[lo, hi]`` that holds the root (a bisection
    replaces any step leaving it), so the solve cannot diverge. It stops when every pixel's ``|m - mu|``
    is below ``1e-12`` bins (float64) / ``1e-6`` (float32), when the bracket or every step has shrunk to the
    float resolution of ``c`` (in float32 that resolution, ~1.5e-5 at bin 200, and the rounding of the
    softmax bound the error at a few 1e-5 bins), or after ``max_iter`` steps (float64: ~5 steps at
    ``sigma >= 0.5``, ~12 at ``sigma = 0.3`` where the mean is a near-staircase in ``c``).

    Args:
        mu: ``[B, H, W]`` target means in bin coordinates (non-finite entries are treated as 0: mask them).
        num_bins: number of bins ``N``.
        sigma: width in bins, ``> 0``.
        max_iter: the most steps.

    Returns:
        ``[B, H, W]`` centres, float64 for float64 ``mu`` and float32 otherwise; no gradient.
    """
    if not sigma > 0:
        raise ValueError(f"sigma must be > 0, got {sigma!r}")
    if mu.dim() != 3:
        raise ValueError(f"mu must be [B, H, W], got shape {tuple(mu.shape)}")
    work = torch.float64 if mu.dtype == torch.float64 else torch.float32
    mu = _safe_mu(mu.to(work))
    if num_bins < 2:  # one bin: the target is that bin whatever the centre
        return torch.zeros_like(mu)
    info = torch.finfo(work)
    tol = 1e-12 if work == torch.float64 else 1e-6
    eps = 1e-6
    last = float(num_bins - 1)
    mu = mu.clamp(0.0, last)
    lower = mu.clamp_min(eps)  # the goal's distance from bin 0 (> 0)
    upper = (last - mu).clamp_min(eps)  # the goal's distance from bin N - 1 (> 0)
    near_bottom = (lower <= 2.0) & (lower <= upper)
    near_top = (upper <= 2.0) & ~near_bottom
    s2 = sigma * sigma
    # A bracket of every root: the root for a goal eps above bin 0 is c ~ 1/2 + sigma^2 log(eps) (the
    # two-bin tail), well above -width; symmetrically at the top.
    width = 2.0 + 4.0 * sigma + 2.0 * s2 * math.log(1.0 / eps)
    lo = torch.full_like(mu, -width)
    hi = torch.full_like(mu, last + width)
    idx = _bin_positions(num_bins, mu)
    c = mu.clone()
    for _ in range(max_iter):
        q = torch.softmax(_gaussian_logits(c, num_bins, sigma), dim=1)
        above0 = (q * idx).sum(dim=1)  # m - 0: all terms >= 0, accurate near bin 0
        below_last = (q * (last - idx)).sum(dim=1)  # N - 1 - m: accurate near the top
        shift = (q * (idx - c.unsqueeze(1))).sum(dim=1)  # m - c: accurate where c is close to m
        # r = m - goal, each way computed where it is accurate (the interior goal is mu itself)
        r = torch.where(near_bottom, above0 - lower, torch.where(near_top, upper - below_last, shift + (c - mu)))
        resolution = 2.0 * info.eps * (1.0 + c.abs())  # ~1-2 ulps of c
        done = (r.abs() <= tol) | ((hi - lo) <= resolution)
        if bool(done.all()):
            break
        lo = torch.where(r < 0, torch.maximum(lo, c), lo)
        hi = torch.where(r > 0, torch.minimum(hi, c), hi)
        m = torch.where(above0 <= below_last, above0, last - below_last)
        var = (q * (idx - m.unsqueeze(1)).square()).sum(dim=1)
        a = above0.clamp_min(info.tiny)
        b = below_last.clamp_min(info.tiny)
        x_lo, x_hi = r / lower, -r / upper  # m / goal - 1 and (N - 1 - m) / (N - 1 - goal) - 1
        h = (torch.where(x_lo > -0.5, torch.log1p(x_lo.clamp_min(-0.5)), torch.log(a) - torch.log(lower))
             - torch.where(x_hi > -0.5, torch.log1p(x_hi.clamp_min(-0.5)), torch.log(b) - torch.log(upper)))
        delta = h / (var / s2 * (1.0 / a + 1.0 / b))
        done = done | (delta.abs() <= 0.5 * resolution)  # the Newton step is below the float resolution
        if bool(done.all()):
            break
        newton = c - delta
        ok = torch.isfinite(newton) & (newton > lo) & (newton < hi)
        c = torch.where(done, c, torch.where(ok, newton, 0.5 * (lo + hi)))
    return c


def laplacian_target(mu: torch.Tensor, num_bins: int, b: float) -> torch.Tensor:
    """A discrete Laplacian target ``q_i ∝ exp(-|i - mu| / b)``, ``[B, num_bins, H, W]`` summing to 1."""
    if not b > 0:
        raise ValueError(f"b must be > 0, got {b!r}")
    mu = _safe_mu(mu.float() if not mu.is_floating_point() else mu)
    d = _bin_positions(num_bins, mu) - mu.unsqueeze(1)
    return torch.softmax(-d.abs() / b, dim=1)


def _masked_mean(per_pixel: torch.Tensor, valid: torch.Tensor | None) -> torch.Tensor:
    """Mean of ``per_pixel`` ``[B, H, W]`` over ``valid``; 0 (keeping the graph) when nothing is valid.

    ``valid`` is a bool mask, or non-negative float weights (:func:`pixel_weights`): then the weighted mean
    ``sum(w * x) / sum(w)`` over the pixels with ``w > 0``.
    """
    if valid is None:
        return per_pixel.mean()
    if valid.shape != per_pixel.shape:
        raise ValueError(f"valid mask shape {tuple(valid.shape)} does not match the loss map {tuple(per_pixel.shape)}")
    zeros = torch.zeros_like(per_pixel)
    if valid.is_floating_point():
        weight = valid.to(per_pixel.dtype)
        total = (torch.where(weight > 0, per_pixel, zeros) * weight).sum()
        return total / weight.sum().clamp_min(torch.finfo(weight.dtype).tiny)
    valid = valid.to(torch.bool)
    total = torch.where(valid, per_pixel, zeros).sum()
    return total / valid.sum().clamp_min(1).to(per_pixel.dtype)


def sg_loss(p: torch.Tensor, q: torch.Tensor, valid: torch.Tensor | None = None, sg_lambda: float = 0.5) -> torch.Tensor:
    """The SG loss: ``mean_i |p_i - q_i| - sg_lambda * cos(p, q)`` per pixel, averaged over valid pixels.

    Args:
        p: predicted distribution ``[B, bins, H, W]``.
        q: target distribution ``[B, bins, H, W]`` (e.g. :func:`sampling_gaussian`).
        valid: optional bool mask ``[B, H, W]``.
        sg_lambda: weight of the cosine term (``sg_lambda = 0`` is the plain L1 variant).

    Returns:
        A scalar tensor. ``sg_loss(q, q) == -sg_lambda``; 0 when no pixel is valid.
    """
    if p.shape != q.shape:
        raise ValueError(f"p and q must have the same shape, got {tuple(p.shape)} and {tuple(q.shape)}")
    l1 = (p - q).abs().mean(dim=1)
    per_pixel = l1
    if sg_lambda:
        per_pixel = l1 - sg_lambda * F.cosine_similarity(p, q, dim=1, eps=1e-12)
    return _masked_mean(per_pixel, valid)


def cross_entropy_loss(log_p: torch.Tensor, q: torch.Tensor, valid: torch.Tensor | None = None) -> torch.Tensor:
    """``-sum_i q_i log p_i`` per pixel, averaged over valid pixels. ``log_p`` ``[B, bins, H, W]``."""
    if log_p.shape != q.shape:
        raise ValueError(f"log_p and q must have the same shape, got {tuple(log_p.shape)} and {tuple(q.shape)}")
    return _masked_mean(-(q * log_p).sum(dim=1), valid)


def capped_disparity_loss(pred: torch.Tensor, gt: torch.Tensor, valid: torch.Tensor | None, kind: str,
                          truncation: float = 0.0) -> torch.Tensor:
    """A disparity loss on ``[B, H, W]`` over valid pixels (the guided refinement's, and the final head's capped
    term): ``kind`` ``"l1"`` (``|e|``) or ``"smooth_l1"`` (``e^2 / 2`` below 1 px, ``|e| - 1/2`` above, so pixels
    that are nearly right pull little); with ``truncation > 0`` each pixel's error is first capped there, so
    pixels off by more give no gradient."""
    error = _capped_error(pred, gt, truncation)
    if kind == "l1":
        return _masked_mean(error, valid)
    return _masked_mean(torch.where(error < 1, 0.5 * error * error, error - 0.5), valid)


def smooth_l1_loss(pred: torch.Tensor, gt: torch.Tensor, valid: torch.Tensor | None = None, beta: float = 1.0) -> torch.Tensor:
    """Smooth-L1 (Huber, ``beta``) between disparities ``[B, H, W]``, mean over valid pixels."""
    gt = torch.where(torch.isfinite(gt), gt, torch.zeros_like(gt))
    return _masked_mean(F.smooth_l1_loss(pred, gt, beta=beta, reduction="none"), valid)


def l1_loss(pred: torch.Tensor, gt: torch.Tensor, valid: torch.Tensor | None = None,
            truncation: float = 0.0) -> torch.Tensor:
    """Mean absolute error between disparities ``[B, H, W]`` over valid pixels; with ``truncation > 0`` each
    pixel's error is capped there, ``min(|pred - gt|, truncation)``, so pixels off by more give no gradient."""
    return _masked_mean(_capped_error(pred, gt, truncation), valid)


def _capped_error(pred: torch.Tensor, gt: torch.Tensor, truncation: float = 0.0) -> torch.Tensor:
    """``|pred - gt|`` per pixel (non-finite ground truth read as 0: the mask drops it), capped at ``truncation`` when > 0."""
    gt = torch.where(torch.isfinite(gt), gt, torch.zeros_like(gt))
    error = (pred - gt).abs()
    return error.clamp(max=truncation) if truncation > 0 else error


class LossSettings:
    """A model config seen through one step's own loss fields, without changing the config.

    The training loop's warm-up loss and sigma schedule change ``loss`` and ``sigma`` from step to step;
    the model's config (what ``save_pretrained`` writes) keeps the run's final values. Reads any config
    attribute; the fields of :data:`sg_stereo.configuration_sg.LOSS_FIELDS` may be replaced::

        settings = LossSettings(model.config, loss="smooth_l1", sigma=2.0)
        head_loss(settings, head, gt, mask)
    """

    def __init__(self, config: "SGConfig", **overrides) -> None:
        from .configuration_sg import check_loss_fields

        overrides = check_loss_fields(**overrides)  # the config's own rules
        self._config = config
        self._overrides = dict(overrides)

    def __getattr__(self, name: str):
        overrides, config = self.__dict__.get("_overrides"), self.__dict__.get("_config")
        if overrides is None or config is None:  # not set up yet (copy, pickle)
            raise AttributeError(name)
        if name in overrides:
            return overrides[name]
        return getattr(config, name)

    def __repr__(self) -> str:
        return f"LossSettings({self._config.backbone!r}, {self._overrides})"


def valid_mask(config: "SGConfig", gt: torch.Tensor, valid: torch.Tensor | None = None) -> torch.Tensor:
    """Training pixels: finite ``gt`` with ``min_valid_disp < gt < max_valid_disp`` and the dataset's mask."""
    mask = torch.isfinite(gt) & (gt > config.min_valid_disp) & (gt < config.max_valid_disp)
    if valid is not None:
        if valid.shape != gt.shape:
            raise ValueError(f"valid mask shape {tuple(valid.shape)} does not match disparity {tuple(gt.shape)}")
        mask = mask & valid.to(torch.bool)
    return mask


def pixel_weights(config: "SGConfig", gt: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """The per-pixel loss weights of ``config.edge_weight``: ``mask`` itself when it is 1, otherwise a float
    ``[B, H, W]`` map, ``edge_weight`` on the valid pixels near a ground-truth depth edge, 1 on the other
    valid pixels and 0 elsewhere.

    "Near an edge" is :func:`sg_stereo.metrics.edge_regions` (within 4 px of a jump of more than 2 px, or
    of a pixel outside ``mask``) on the ground truth restricted to ``mask``: the same regions as the
    benchmarks' near-edge scores, found on each training crop.
    """
    weight = float(getattr(config, "edge_weight", 1.0))
    if weight == 1.0:
        return mask
    from .metrics import edge_regions

    with torch.no_grad():
        masked = torch.where(mask, gt.double(), torch.full_like(gt, float("nan"), dtype=torch.float64))
        near = edge_regions(masked)["edge"]
        out = mask.to(gt.dtype if gt.is_floating_point() else torch.float32)
        return torch.where(near, torch.full_like(out, weight), out)


def head_loss(config: "SGConfig", head: "Regression", gt: torch.Tensor, mask: torch.Tensor, disparity: torch.Tensor | None = None) -> torch.Tensor:
    """The configured loss of one head.

    Args:
        config: picks ``loss``, ``sigma``, ``sg_lambda``, ``laplace_b``, ``sg_target`` (the Sampling-Gaussian
            target of ``"sg"``, ``"l1"`` and ``"ce"``: ``"sampled"`` or ``"unbiased"``), ``disparity_weight``
            and the bin convention.
        head: the head's :class:`~sg_stereo.ops.Regression` (distribution over bins at full resolution).
        gt: ground-truth disparity in pixels ``[B, H, W]``.
        mask: bool ``[B, H, W]`` from :func:`valid_mask`, or float per-pixel weights from :func:`pixel_weights`.
        disparity: the head's disparity when it is not the expectation of ``head`` (IGEV's
            context-upsampled initial disparity); defaults to ``head.disparity``. ``"smooth_l1"`` supervises
            it alone; the distribution losses add ``disparity_weight * smooth_l1`` on it when that is > 0.
    """
    d = head.disparity if disparity is None else disparity
    if config.loss == "smooth_l1":
        return smooth_l1_loss(d, gt, mask)
    loss = _distribution_loss(config, head, gt, mask)
    weight = getattr(config, "disparity_weight", 0.0)
    if weight:
        loss = loss + weight * smooth_l1_loss(d, gt, mask)
    return loss


def _distribution_loss(config: "SGConfig", head: "Regression", gt: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """The distribution part of :func:`head_loss`: ``"sg"``, ``"l1"``, ``"ce"`` or ``"laplacian_ce"``."""
    from .ops import disparity_to_bin

    num_bins = head.probability.shape[1]
    mu = disparity_to_bin(gt, config.d_ext, config.interpolation)
    target = getattr(config, "sg_target", "sampled")
    if config.loss in ("sg", "l1"):
        q = sampling_gaussian(mu, num_bins, config.sigma, target)
        return sg_loss(head.probability, q, mask, config.sg_lambda if config.loss == "sg" else 0.0)
    if config.loss in ("ce", "laplacian_ce") and head.log_probability is None:
        raise ValueError("cross-entropy losses need the head's log-probability: regress(..., with_log_probability=True)")
    if config.loss == "ce":
        return cross_entropy_loss(head.log_probability, sampling_gaussian(mu, num_bins, config.sigma, target), mask)
    if config.loss == "laplacian_ce":
        return cross_entropy_loss(head.log_probability, laplacian_target(mu, num_bins, config.laplace_b), mask)
    raise ValueError(f"unknown loss {config.loss!r}")  # pragma: no cover - SGConfig validates
