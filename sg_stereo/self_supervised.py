"""Fine-tuning without ground truth: the self-supervised stereo objective.

A user with a new camera has image pairs but no disparities. The network can still be taught on them,
because a correct left disparity ``d`` makes the right image, sampled at ``x - d``, look like the left
image. Per training pair (images in 0..1, every map ``[B, H, W]`` unless said):

* **photometric reconstruction** -- ``warped = right(x - d, y)`` (bilinear, :func:`warp_right_to_left`);
  ``rho = alpha * (1 - SSIM(left, warped)) / 2 + (1 - alpha) * |left - warped|`` (SSIM on 3x3 windows,
  ``alpha = 0.85``, as in Godard et al.'s monocular/stereo self-supervision), averaged over the pixels
  that ``visible`` keeps;
* **occlusion** (:func:`visible_mask`) -- a left pixel whose match ``x - d`` leaves the right image, or
  is covered there by a nearer surface (some pixel further right lands at or left of it: the ordering
  test on the predicted disparity), has no counterpart to be compared with and is left out; and pixels
  where the *unwarped* right image already matches better than the warped one (``rho(left, right) <
  rho(left, warped)``: textureless regions, far background) are left out too (the min-reprojection
  automask of Godard et al., 2019);
* **edge-aware smoothness** (:func:`smoothness`) -- ``|dx d*| exp(-|dx I|) + |dy d*| exp(-|dy I|)`` of the
  mean-normalised disparity ``d* = d / mean(d)``, weight ``smoothness_weight``: disparity may jump where the
  image has edges, not elsewhere;
* **left-right consistency** (optional, ``lr_consistency_weight``) -- the mirrored, swapped pair
  ``(flip(right), flip(left))`` goes through the network in the same batch, giving the right view's
  disparity ``d_R`` (trained by the same photometric and smoothness terms), and ``|d_L(x) - d_R(x - d_L(x))|``
  is penalised where the left pixel is visible: a foreground disparity smeared over an occluded strip of
  background finds no partner in the right view, which sees that background (twice the compute);
* **the SG loss on confident pixels** (optional, ``pseudo_label_weight``) -- the *starting* model, frozen,
  predicts the pair; where its distribution's standard deviation is below ``pseudo_label_max_std`` px (3 by
  default: with bins 4 px apart, the shipped model's sharpest distributions have a std of about 2 px), its
  match is visible and it passes the automask, its disparity is the target of the usual SG loss. This keeps the
  fine-tuned model close to what it knew where it was sure, so a few hundred unlabeled steps do not wreck it.

Every head of the network is supervised (``SGConfig.head_weights``, as in supervised training).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
import torch.nn.functional as F

from .ops import warp_right_to_left

__all__ = ["SelfSupervisedSettings", "photometric_error", "self_supervised_loss", "smoothness", "ssim",
           "visible_mask", "warp_right_to_left"]


@dataclass(frozen=True)
class SelfSupervisedSettings:
    """The weights of the self-supervised objective (module docstring); the training options of the same names."""

    ssim_alpha: float = 0.85
    smoothness_weight: float = 0.5
    pseudo_label_weight: float = 4.0
    pseudo_label_max_std: float = 3.0
    automask: bool = True
    lr_consistency_weight: float = 0.0

    def __post_init__(self) -> None:
        if not 0 <= self.ssim_alpha <= 1:
            raise ValueError(f"ssim_alpha must be in [0, 1], got {self.ssim_alpha}")
        for name in ("smoothness_weight", "pseudo_label_weight", "lr_consistency_weight"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not self.pseudo_label_max_std > 0:
            raise ValueError(f"pseudo_label_max_std must be > 0, got {self.pseudo_label_max_std}")


def ssim(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Structural similarity of ``[B, C, H, W]`` images in 0..1 on 3x3 windows (reflection padded):
    ``[B, C, H, W]`` in [-1, 1]."""
    c1, c2 = 0.01 ** 2, 0.03 ** 2
    x, y = F.pad(x, (1, 1, 1, 1), mode="reflect"), F.pad(y, (1, 1, 1, 1), mode="reflect")
    mx, my = F.avg_pool2d(x, 3, 1), F.avg_pool2d(y, 3, 1)
    vx = F.avg_pool2d(x * x, 3, 1) - mx * mx
    vy = F.avg_pool2d(y * y, 3, 1) - my * my
    cov = F.avg_pool2d(x * y, 3, 1) - mx * my
    return ((2 * mx * my + c1) * (2 * cov + c2)) / ((mx * mx + my * my + c1) * (vx + vy + c2))


def photometric_error(target: torch.Tensor, image: torch.Tensor, alpha: float = 0.85) -> torch.Tensor:
    """``alpha * (1 - SSIM) / 2 + (1 - alpha) * L1`` of ``[B, C, H, W]`` images in 0..1, averaged over
    channels: ``[B, H, W]``."""
    dissimilarity = ((1 - ssim(target, image)) / 2).clamp(0, 1)
    return (alpha * dissimilarity + (1 - alpha) * (target - image).abs()).mean(dim=1)


@torch.no_grad()
def visible_mask(disparity: torch.Tensor) -> torch.Tensor:
    """``bool [B, H, W]``: left pixels whose match ``x - d`` is inside the right image and not covered there by
    a nearer surface. A pixel ``x`` is covered when some pixel ``x' > x`` of its row lands at ``x' - d(x') <=
    x - d(x) - 0.5`` (the scene's order along the row is violated: the nearer pixel hides it)."""
    d = disparity.detach().float()
    w = d.shape[-1]
    x = torch.arange(w, dtype=d.dtype, device=d.device)
    landing = x - d
    # the smallest landing position of the pixels to the right of each pixel (a reversed running minimum)
    right_min = torch.flip(torch.cummin(torch.flip(landing, dims=[-1]), dim=-1).values, dims=[-1])
    right_min = torch.cat([right_min[..., 1:], torch.full_like(right_min[..., :1], float("inf"))], dim=-1)
    return (landing >= 0) & (landing <= w - 1) & (right_min > landing - 0.5)


def smoothness(disparity: torch.Tensor, image: torch.Tensor) -> torch.Tensor:
    """The edge-aware smoothness of ``disparity`` ``[B, H, W]`` against ``image`` ``[B, C, H, W]`` (0..1): a scalar."""
    d = disparity / (disparity.detach().abs().mean(dim=(1, 2), keepdim=True) + 1e-6)
    dx, dy = (d[:, :, 1:] - d[:, :, :-1]).abs(), (d[:, 1:, :] - d[:, :-1, :]).abs()
    ix = (image[:, :, :, 1:] - image[:, :, :, :-1]).abs().mean(dim=1)
    iy = (image[:, :, 1:, :] - image[:, :, :-1, :]).abs().mean(dim=1)
    return (dx * torch.exp(-ix)).mean() + (dy * torch.exp(-iy)).mean()


def _masked_mean(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    return (values * mask).sum() / mask.sum().clamp(min=1)


def self_supervised_loss(model: Any, left: torch.Tensor, right: torch.Tensor, settings: SelfSupervisedSettings,
                         teacher: Any = None) -> tuple[torch.Tensor, dict[str, float]]:
    """The objective of the module docstring for one batch.

    Args:
        model: the :class:`~sg_stereo.SGStereoModel` being trained (in training mode).
        left, right: ``[B, 3, H, W]`` normalised as the model expects (``config.normalization``).
        settings: the weights.
        teacher: the frozen starting model (eval mode) for the pseudo-labels, or ``None`` (no SG term).

    Returns:
        ``(loss, parts)``: the scalar loss and its terms as floats (``photometric``, ``smoothness``,
        ``pseudo_label``, ``visible`` and ``pseudo_labelled``, the shares of pixels each term saw).
    """
    from .image_processing import denormalize
    from .ops import uncertainty

    config = getattr(model, "module", model).config  # a DistributedDataParallel wrapper keeps the model in .module
    mode = config.normalization
    left01, right01 = denormalize(left, mode) / 255.0, denormalize(right, mode) / 255.0
    pseudo, confident = None, None
    if teacher is not None and settings.pseudo_label_weight > 0:
        with torch.no_grad():
            t = teacher(left, right)
            pseudo = t.disparity.detach()
            std = uncertainty(t.probability, t.bin_values) if t.probability is not None else None
            confident = torch.ones_like(pseudo, dtype=torch.bool) if std is None else std < settings.pseudo_label_max_std
            warped, inside = warp_right_to_left(right01, pseudo)
            confident = confident & inside & visible_mask(pseudo)
            if settings.automask:
                confident = confident & (photometric_error(left01, warped, settings.ssim_alpha)
                                         < photometric_error(left01, right01, settings.ssim_alpha))
            if not bool(confident.any()):
                pseudo = None
    b = left.shape[0]
    both = settings.lr_consistency_weight > 0
    if both:  # the mirrored, swapped pair is a stereo pair too: one forward for both views
        left, right = torch.cat([left, right.flip(-1)]), torch.cat([right, left.flip(-1)])
        left01, right01 = torch.cat([left01, right01.flip(-1)]), torch.cat([right01, left01.flip(-1)])
        if pseudo is not None:
            pseudo = torch.cat([pseudo, torch.zeros_like(pseudo)])
            confident = torch.cat([confident, torch.zeros_like(confident)])
    out = model(left, right, disparity=pseudo, valid=confident) if pseudo is not None else model(left, right)
    heads = list(out.head_disparities or (out.disparity,))
    weights = list(config.head_weights) if len(config.head_weights) == len(heads) else [1.0] * len(heads)
    identity = photometric_error(left01, right01, settings.ssim_alpha) if settings.automask else None
    photometric = left.new_zeros(())
    smooth = left.new_zeros(())
    consistency = left.new_zeros(())
    seen = 0.0
    for weight, d in zip(weights, heads):
        warped, _ = warp_right_to_left(right01, d)
        error = photometric_error(left01, warped, settings.ssim_alpha)
        mask = visible_mask(d)
        if identity is not None:
            mask = mask & (error.detach() < identity)
        photometric = photometric + weight * _masked_mean(error, mask.float())
        smooth = smooth + weight * smoothness(d, left01)
        seen = float(mask[:b].float().mean())
        if both:  # |d_L(x) - d_R(x - d_L(x))| where the left pixel is visible in the right view
            d_left, d_right = d[:b], d[b:].flip(-1)
            sampled, inside = warp_right_to_left(d_right[:, None], d_left)
            keep = (visible_mask(d_left) & inside).float()
            consistency = consistency + weight * _masked_mean((d_left - sampled[:, 0]).abs(), keep)
    loss = photometric + settings.smoothness_weight * smooth + settings.lr_consistency_weight * consistency
    parts = {"photometric": float(photometric.detach()), "smoothness": float(smooth.detach()), "visible": seen}
    if both:
        parts["lr_consistency"] = float(consistency.detach())
    if pseudo is not None and out.loss is not None:
        loss = loss + settings.pseudo_label_weight * out.loss
        parts.update(pseudo_label=float(out.loss.detach()), pseudo_labelled=float(confident[:b].float().mean()))
    return loss, parts
