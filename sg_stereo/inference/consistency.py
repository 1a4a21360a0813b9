"""The left-right consistency check: which pixels of a left-view disparity map to trust.

The network is run a second time on the mirrored, swapped pair ``(flip(right), flip(left))``: a rectified
pair again, whose left view is the mirrored right image, so its output mirrored back is the right view's
disparity ``D_R``. A left pixel ``(x, y)`` with disparity ``D_L`` matches the right pixel ``x - D_L``; where
both views see the same surface, ``D_R`` there is ``D_L`` again. The pixel is kept when

    |D_L(x, y) - D_R(x - D_L(x, y), y)| <= threshold        (D_R interpolated linearly along the row)

and the match lies inside the right image. Occluded pixels (seen by the left camera only), the left
border band that the right camera does not see, and gross errors fail it.
"""

from __future__ import annotations

import torch

from ..ops import warp_right_to_left

__all__ = ["DEFAULT_LR_THRESHOLD", "left_right_check", "right_view_input"]

#: Pixels whose two disparities differ by more than this (px) are marked invalid.
DEFAULT_LR_THRESHOLD = 1.0


def right_view_input(left: torch.Tensor, right: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The pair whose disparity, mirrored back (``flip(-1)``), is the right view's: ``(flip(right), flip(left))``."""
    return right.flip(-1), left.flip(-1)


def left_right_check(disparity_left: torch.Tensor, disparity_right: torch.Tensor,
                     threshold: float = DEFAULT_LR_THRESHOLD) -> torch.Tensor:
    """``bool [..., H, W]``: True where the left disparity agrees with the right view's (module docstring).

    Args:
        disparity_left: ``[..., H, W]`` left-view disparity (px).
        disparity_right: ``[..., H, W]`` right-view disparity (px), on the right image's pixel grid.
        threshold: the largest accepted difference (px, > 0).
    """
    if not (isinstance(threshold, (int, float)) and not isinstance(threshold, bool) and threshold > 0):
        raise ValueError(f"the left-right threshold must be a number > 0, got {threshold!r}")
    if disparity_left.shape != disparity_right.shape:
        raise ValueError(f"left and right disparities differ in shape: {tuple(disparity_left.shape)} and "
                         f"{tuple(disparity_right.shape)}")
    shape = disparity_left.shape
    dl = disparity_left.float().reshape(-1, *shape[-2:])
    dr = disparity_right.float().reshape(-1, *shape[-2:])
    matched, inside = warp_right_to_left(dr[:, None], dl.nan_to_num(0.0))  # D_R at x - D_L, linear along rows
    ok = inside & torch.isfinite(dl) & torch.isfinite(matched[:, 0]) & ((dl - matched[:, 0]).abs() <= threshold)
    return ok.reshape(shape)
