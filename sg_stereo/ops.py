"""Shared stereo operations: the bin mapping, cost volumes, regression, uncertainty and the row warp of a view
through a disparity map (the left-right check and the self-supervised loss share it).

The one convention (``docs/bins.md``): a cost volume has ``N = D / 4`` quarter-resolution bins; bin
``i`` is the shift ``s = shift0 + i`` with ``shift0 = -d_ext / 4``: left column ``x`` meets right column
``x - s`` (for negative ``s`` that is ``x + |s|``). Columns with no partner are zero in every channel,
exactly as the official volumes zero ``x < i``. Bin ``i`` stands for the disparity ``4 * i - d_ext``
pixels (bilinear mode); after trilinear upsampling full-resolution bin ``j`` stands for ``j - d_ext``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import torch
import torch.nn.functional as F

# --------------------------------------------------------------------------------------------------
# Bin mapping


def bin_disparities(num_bins: int, d_ext: int, interpolation: str, device=None, dtype=torch.float32) -> torch.Tensor:
    """Disparity in pixels of every bin of the regressed distribution.

    Args:
        num_bins: quarter-resolution bins ``N = D / 4`` of the cost volume.
        d_ext: range extension in pixels.
        interpolation: ``"bilinear"`` (``N`` bins, ``4 * i - d_ext``) or ``"trilinear"``
            (``4 * N`` bins, ``j - d_ext``).

    Returns:
        ``[N]`` (bilinear) or ``[4 N]`` (trilinear) float tensor.
    """
    if interpolation == "bilinear":
        return torch.arange(num_bins, device=device, dtype=dtype) * 4 - d_ext
    if interpolation == "trilinear":
        return torch.arange(4 * num_bins, device=device, dtype=dtype) - d_ext
    raise ValueError(f"interpolation must be 'bilinear' or 'trilinear', got {interpolation!r}")


def disparity_to_bin(disparity: torch.Tensor, d_ext: int, interpolation: str) -> torch.Tensor:
    """Disparity in pixels -> (fractional) bin coordinate of the supervised distribution."""
    if interpolation == "bilinear":
        return (disparity + d_ext) / 4.0
    if interpolation == "trilinear":
        return disparity + d_ext
    raise ValueError(f"interpolation must be 'bilinear' or 'trilinear', got {interpolation!r}")


def bin_to_disparity(index: torch.Tensor, d_ext: int, interpolation: str) -> torch.Tensor:
    """(Fractional) bin coordinate -> disparity in pixels; the inverse of :func:`disparity_to_bin`."""
    if interpolation == "bilinear":
        return index * 4.0 - d_ext
    if interpolation == "trilinear":
        return index - d_ext
    raise ValueError(f"interpolation must be 'bilinear' or 'trilinear', got {interpolation!r}")


# --------------------------------------------------------------------------------------------------
# Cost volumes


def _check_pair(left: torch.Tensor, right: torch.Tensor) -> None:
    if left.dim() != 4 or left.shape != right.shape:
        raise ValueError(
            f"cost volumes need left and right features of one shape [B, C, h, w], got {tuple(left.shape)} and {tuple(right.shape)}"
        )


def shifted_right(right: torch.Tensor, num_bins: int, shift0: int = 0) -> torch.Tensor:
    """The right features seen from every left column at every shift.

    Args:
        right: ``[B, C, h, w]``.
        num_bins: ``N`` shifts ``shift0 .. shift0 + N - 1``.
        shift0: the shift of bin 0 (``-d_ext / 4``; 0 for the official networks).

    Returns:
        ``[B, C, N, h, w]`` with ``out[:, :, i, :, x] = right[..., x - (shift0 + i)]`` and 0 where that
        column does not exist.
    """
    w = right.shape[-1]
    s_min, s_max = shift0, shift0 + num_bins - 1
    pad_left = max(s_max, 0)
    padded = F.pad(right.contiguous(), (pad_left, max(-s_min, 0)))
    # shift s reads right column x - s = padded column x - s + pad_left. One slice per shift: a pure
    # gather that also exports to ONNX with a symbolic width (``unfold`` does not).
    return torch.stack([padded[..., pad_left - s: pad_left - s + w] for s in range(s_min, s_max + 1)], dim=2)


def column_mask(width: int, num_bins: int, shift0: int = 0, device=None) -> torch.Tensor:
    """``[N, 1, w]`` bool: whether left column ``x`` has a right partner ``x - s`` at bin ``i``."""
    x = torch.arange(width, device=device).view(1, 1, width)
    s = (torch.arange(num_bins, device=device) + shift0).view(num_bins, 1, 1)
    return (x - s >= 0) & (x - s < width)


def _tracing() -> bool:
    """Whether the call is being traced (ONNX export or TorchScript): the volumes then take their
    slice-per-shift form, whose graph keeps the width symbolic."""
    return torch.jit.is_tracing() or torch.onnx.is_in_onnx_export()


def _overlap(s: int, w: int) -> tuple[slice, slice]:
    """The left and right columns that meet at shift ``s`` (left ``x`` with right ``x - s``)."""
    return (slice(s, w), slice(0, w - s)) if s >= 0 else (slice(0, w + s), slice(-s, w))


def concat_volume(left: torch.Tensor, right: torch.Tensor, num_bins: int, shift0: int = 0) -> torch.Tensor:
    """Concatenation volume (PSMNet): ``[B, 2C, N, h, w]``.

    Channels ``0..C-1`` hold the left features, ``C..2C-1`` the right features at ``x - s``; both
    halves are 0 at columns with no partner. Every shift's overlap is written once into the zeroed volume
    (no stacked or concatenated copies); under tracing the same values come from one slice per shift.
    """
    _check_pair(left, right)
    n = num_bins
    if _tracing():
        mask = column_mask(left.shape[-1], n, shift0, left.device).to(left.dtype)  # [N, 1, w]
        lv = left.contiguous().unsqueeze(2) * mask
        return torch.cat([lv, shifted_right(right, n, shift0)], dim=1)
    b, c, h, w = left.shape
    out = left.new_zeros(b, 2 * c, n, h, w)
    for i in range(n):
        s = shift0 + i
        if abs(s) < w:
            cols, rcols = _overlap(s, w)
            out[:, :c, i, :, cols] = left[..., cols]
            out[:, c:, i, :, cols] = right[..., rcols]
    return out


def gwc_volume(left: torch.Tensor, right: torch.Tensor, num_bins: int, num_groups: int, shift0: int = 0,
               max_chunk_elements: int = 2**26) -> torch.Tensor:
    """Group-wise correlation volume (GwcNet, MSNet3D, IGEV): ``[B, G, N, h, w]``.

    ``out[:, g, i, :, x]`` is the **mean** over group ``g``'s ``C / G`` consecutive channels of
    ``left[..., x] * right[..., x - s]``; 0 at columns with no partner. Each shift multiplies only its
    overlapping columns and writes their group means into the zeroed volume, so the largest temporary is
    one shift's ``[B, C, h, w]`` product (2.7x faster than gathering the shifted features first, at
    GwcNet-g's 320 channels and 384x1248 input, with the same values: ``docs/performance.md``). Under
    tracing the shifts are gathered in chunks whose ``[B, C, n, h, w]`` product stays under
    ``max_chunk_elements`` elements.
    """
    _check_pair(left, right)
    left = left.contiguous()  # a channels-last input would make the broadcast product below slow
    b, c, h, w = left.shape
    if c % num_groups:
        raise ValueError(f"{c} feature channels cannot be split into {num_groups} groups")
    if not _tracing():
        right = right.contiguous()
        out = left.new_zeros(b, num_groups, num_bins, h, w)
        for i in range(num_bins):
            s = shift0 + i
            if abs(s) < w:
                cols, rcols = _overlap(s, w)
                prod = left[..., cols] * right[..., rcols]  # [B, C, h, w - |s|]
                out[:, :, i, :, cols] = prod.unflatten(1, (num_groups, -1)).mean(dim=2)
        return out
    # The chunking is plain Python ints: under ONNX tracing the sizes are traced values, and a chunk length
    # derived from them would make the shifts and paddings of every chunk depend on the input size (wrong
    # values, or a failed Reshape, at any other size). An exported graph keeps its export size's chunks.
    per_shift = int(b) * int(c) * int(h) * int(w)
    chunk = max(1, min(num_bins, max_chunk_elements // max(per_shift, 1)))
    parts = []
    for start in range(0, num_bins, chunk):
        n = min(chunk, num_bins - start)
        rv = shifted_right(right, n, shift0 + start)  # [B, C, n, h, w]
        prod = left.unsqueeze(2) * rv
        parts.append(prod.unflatten(1, (num_groups, -1)).mean(dim=2))  # no traced size in the group split
    return parts[0] if len(parts) == 1 else torch.cat(parts, dim=2)


def interleave_channels(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``[B, C, ...]`` x 2 -> ``[B, 2C, ...]`` with ``a`` at even and ``b`` at odd channel indices."""
    return torch.stack([a, b], dim=2).flatten(1, 2)


def interlaced_volume(left: torch.Tensor, right: torch.Tensor, num_bins: int, shift0: int,
                      reduce: Callable[[torch.Tensor], torch.Tensor]) -> torch.Tensor:
    """Interlaced, channel-collapsed volume (MSNet2D): ``[B, N, h, w]``.

    For every shift ``s`` the overlapping columns are cropped **first** (``left[..., x]`` with
    ``right[..., x - s]``), their channels interleaved into ``[B, 1, 2C, h, w - |s|]`` and passed to
    ``reduce`` (the learned 3D convolutions) which must return ``[B, 1, h, w - |s|]``; columns with no
    partner stay 0. The crop-then-convolve order matters at the crop border, and in train mode every
    shift normalises with its own batch statistics, so this is one call per shift by design.
    """
    _check_pair(left, right)
    b, _, h, w = left.shape
    out = left.new_zeros(b, num_bins, h, w)
    for i in range(num_bins):
        s = shift0 + i
        if abs(s) >= w:
            continue
        if s >= 0:
            a, r = left[..., s:], right[..., : w - s]
        else:
            a, r = left[..., : w + s], right[..., -s:]
        cost = reduce(interleave_channels(a, r).unsqueeze(1))  # [B, 1, h, w - |s|]
        if s >= 0:
            out[:, i, :, s:] = cost[:, 0]
        else:
            out[:, i, :, : w + s] = cost[:, 0]
    return out


# --------------------------------------------------------------------------------------------------
# Regression


@dataclass
class Regression:
    """A head's distribution at full resolution and its expectation.

    Attributes:
        probability: ``[B, bins, H, W]`` softmax over bins (``N`` bins bilinear, ``4 N`` trilinear).
        log_probability: ``[B, bins, H, W]`` its log (log-softmax), only when asked for (the
            cross-entropy losses need it; inference does not pay for it).
        disparity: ``[B, H, W]`` expectation in pixels.
        bin_values: ``[bins]`` disparity in pixels of every bin.
    """

    probability: torch.Tensor
    log_probability: torch.Tensor | None
    disparity: torch.Tensor
    bin_values: torch.Tensor


def upsample_logits(logits: torch.Tensor, size: tuple[int, int], interpolation: str) -> torch.Tensor:
    """Quarter-resolution logits ``[B, N, h, w]`` -> full-resolution logits.

    ``bilinear``: ``[B, N, H, W]`` (H and W only); ``trilinear``: ``[B, 4N, H, W]`` as the official code
    (``F.interpolate(mode="trilinear", align_corners=False)`` on ``[B, 1, N, h, w]``).
    """
    if logits.dim() != 4:
        raise ValueError(f"logits must be [B, N, h, w], got shape {tuple(logits.shape)}")
    if interpolation == "bilinear":
        return F.interpolate(logits, size=size, mode="bilinear", align_corners=False)
    if interpolation == "trilinear":
        n = logits.shape[1]
        up = F.interpolate(logits.unsqueeze(1), size=(4 * n, size[0], size[1]), mode="trilinear", align_corners=False)
        return up.squeeze(1)
    raise ValueError(f"interpolation must be 'bilinear' or 'trilinear', got {interpolation!r}")


def regress(logits: torch.Tensor, size: tuple[int, int], interpolation: str, d_ext: int,
            with_log_probability: bool = False) -> Regression:
    """Upsample quarter-resolution logits ``[B, N, h, w]`` to ``size`` and soft-argmax them.

    Returns the distribution ``p = softmax(upsampled logits)`` over bins and the disparity
    ``sum_k p_k * bin_values[k]`` ``[B, H, W]`` in pixels (and ``log p`` if ``with_log_probability``).
    """
    up = upsample_logits(logits, size, interpolation)
    values = bin_disparities(logits.shape[1], d_ext, interpolation, device=up.device, dtype=up.dtype)
    prob = F.softmax(up, dim=1)
    log_prob = F.log_softmax(up, dim=1) if with_log_probability else None
    return Regression(prob, log_prob, expectation(prob, values), values)


def expectation(probability: torch.Tensor, bin_values: torch.Tensor) -> torch.Tensor:
    """``sum_k p_k * v_k`` over dim 1 of ``[B, bins, H, W]`` -> ``[B, H, W]``."""
    return torch.sum(probability * bin_values.view(1, -1, 1, 1).to(probability), dim=1)


def moments(probability: torch.Tensor, bin_values: torch.Tensor, in_place: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean and standard deviation (pixels) over dim 1 of ``[B, bins, H, W]`` -> ``[B, H, W]`` each.

    The mean is :func:`expectation`'s sum. ``in_place=True`` (the banded inference path, no autograd) writes the
    deviations over the weighted values, so one ``[B, bins, H, W]`` temporary serves both sums; the default runs
    out of place, which autograd and the ONNX exporter need.
    """
    v = bin_values.view(1, -1, 1, 1).to(probability)
    buffer = probability * v
    mean = buffer.sum(dim=1, keepdim=True)
    if in_place:
        torch.sub(v, mean, out=buffer)
        variance = buffer.square_().mul_(probability).sum(dim=1)
    else:
        variance = torch.sum(probability * (v - mean) ** 2, dim=1)
    return mean.squeeze(1), variance.clamp_min(0).sqrt()


def uncertainty(probability: torch.Tensor, bin_values: torch.Tensor) -> torch.Tensor:
    """Standard deviation (in pixels) of the distribution ``[B, bins, H, W]`` -> ``[B, H, W]``."""
    return moments(probability, bin_values)[1]


def regress_moments(logits: torch.Tensor, size: tuple[int, int], interpolation: str, d_ext: int,
                    rows_per_chunk: int = 32) -> tuple[torch.Tensor, torch.Tensor]:
    """The disparity and the std of :func:`regress`'s distribution, ``[B, H, W]`` each, computed in
    bands of output rows so that the full-resolution distribution ``[B, bins, H, W]`` never exists.

    Every band of ``4 k`` output rows is upsampled from its ``k`` quarter-resolution rows plus one halo
    row on each side; the upsampling factor stays exactly 4, so the interpolation weights and neighbours
    are those of the whole-image call (the halo's own output rows, where the band's clamping differs,
    are dropped). ``trilinear`` runs as a bilinear upsampling of the ``N`` bins followed by one
    ``[4N, N]`` matrix product over the bins (the same weights, 2x faster than ``upsample_trilinear3d`` on
    a GwcNet-g band at 384x1248; float rounding aside, the same values: ``tests/test_ops.py``); the mean
    and the variance are :func:`moments`'s, in one buffer. Inference only (no log-probability, no distribution returned).

    Args:
        logits: ``[B, N, h, w]`` quarter-resolution logits with ``size == (4 h, 4 w)``.
        rows_per_chunk: output rows per band (a multiple of 4).
    """
    h, w = logits.shape[-2:]
    if tuple(size) != (4 * h, 4 * w):
        raise ValueError(f"regress_moments needs size == 4 x the logits' size {(h, w)}, got {tuple(size)}")
    k = max(1, rows_per_chunk // 4)
    n = logits.shape[1]
    values = bin_disparities(n, d_ext, interpolation, device=logits.device, dtype=logits.dtype)
    depth = _linear_upsampling_matrix(n, 4 * n, logits.dtype, logits.device) if interpolation == "trilinear" else None
    disparities, stds = [], []
    for top in range(0, h, k):
        lo, hi = max(top - 1, 0), min(top + k + 1, h)
        rows = (4 * (hi - lo), 4 * w)
        if depth is None:
            band = upsample_logits(logits[:, :, lo:hi], rows, interpolation)
        else:  # trilinear = bilinear in (h, w), then linear in the bins: a [4N, N] matrix product
            planar = F.interpolate(logits[:, :, lo:hi], size=rows, mode="bilinear", align_corners=False)
            band = (depth @ planar.flatten(2)).unflatten(2, rows)
        keep = band[:, :, 4 * (top - lo): 4 * (top - lo) + 4 * (min(top + k, h) - top)]
        mean, std = moments(F.softmax(keep, dim=1), values, in_place=True)
        disparities.append(mean)
        stds.append(std)
    return torch.cat(disparities, dim=1), torch.cat(stds, dim=1)


def _linear_upsampling_matrix(n_in: int, n_out: int, dtype: torch.dtype, device=None) -> torch.Tensor:
    """``[n_out, n_in]``: the weights of 1D linear interpolation with ``align_corners=False``, as
    ``F.interpolate`` computes them (source position ``(i + 0.5) n_in / n_out - 0.5``, clamped at 0; the
    last sample repeats past the end)."""
    src = ((torch.arange(n_out, dtype=torch.float64) + 0.5) * (n_in / n_out) - 0.5).clamp_min(0)
    i0 = src.floor().long().clamp(max=n_in - 1)
    i1 = (i0 + 1).clamp(max=n_in - 1)
    frac = src - i0
    matrix = torch.zeros(n_out, n_in, dtype=torch.float64)
    rows = torch.arange(n_out)
    matrix.index_put_((rows, i0), 1 - frac, accumulate=True)
    matrix.index_put_((rows, i1), frac, accumulate=True)
    return matrix.to(device=device, dtype=dtype)


def warp_right_to_left(right: torch.Tensor, disparity: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``right`` ``[B, C, H, W]`` sampled at ``(x - d, y)`` for the left disparity ``d`` ``[B, H, W]``
    (bilinear, differentiable in ``d``): ``(warped [B, C, H, W], inside [B, H, W])``, ``inside`` False where
    ``x - d`` leaves the image."""
    b, _, h, w = right.shape
    xs = torch.arange(w, device=right.device, dtype=disparity.dtype).view(1, 1, w)
    ys = torch.arange(h, device=right.device, dtype=disparity.dtype).view(1, h, 1)
    x = xs - disparity
    grid = torch.stack([2 * x / max(w - 1, 1) - 1, (2 * ys / max(h - 1, 1) - 1).expand(b, h, w)], dim=-1)
    warped = F.grid_sample(right, grid.to(right.dtype), mode="bilinear", padding_mode="border", align_corners=True)
    return warped, (x >= 0) & (x <= w - 1)
