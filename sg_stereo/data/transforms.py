"""Training / evaluation transforms, normalisation and collation for stereo samples.

A *sample* is a dict with ``left``, ``right`` (images), optional ``disparity`` ``[H, W]``,
``valid`` ``[H, W]``, ``valid_noc`` ``[H, W]``, ``obj_map`` ``[H, W]`` and a ``name``. The
transforms accept images either as numpy ``uint8 [H, W, 3]`` (what :class:`StereoDecoder` hands
them, the fast path) or as torch ``[3, H, W]`` tensors, and return torch tensors:

* ``left``, ``right``: ``float32 [3, h, w]`` normalised with :func:`normalize`;
* ``disparity``: ``float32 [h, w]``; ``valid``, ``valid_noc``: ``bool [h, w]``; ``obj_map``: ``uint8``.

Randomness: :class:`StereoTransform` draws from an explicit ``numpy.random.Generator`` when one is
passed to ``__call__``; otherwise from its own generator seeded with ``SeedSequence([seed])`` in
the main process and ``SeedSequence([seed, worker_id, worker_seed])`` inside a DataLoader worker,
where ``worker_seed`` is PyTorch's per-worker seed (it changes every epoch and is reproducible when
the DataLoader's ``generator`` or ``torch.manual_seed`` is fixed). Identical seeds give identical
augmentations, independently of how many times the transform has been pickled.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, field
from typing import Any, Optional

import cv2
import numpy as np
import torch

from ..image_processing import IMAGENET_MEAN, IMAGENET_STD, NORMALIZATION_MODES, denormalize, normalize  # noqa: F401 (re-exported)
from ..image_processing import normalize_hwc
from .augment import ColorJitter, _pad_to, _resize_sparse
from .batching import collate, worker_init_fn  # noqa: F401 (re-exported)

__all__ = [
    "IMAGENET_MEAN",
    "IMAGENET_STD",
    "NORMALIZATION_MODES",
    "normalize",
    "denormalize",
    "normalization_for_backbone",
    "ColorJitter",
    "StereoTransform",
    "EvalTransform",
    "collate",
    "worker_init_fn",
]

# ============================================================================================
# Normalisation
# ============================================================================================
def normalization_for_backbone(backbone: str) -> str:
    """How ``backbone`` expects its images (its spec says): ``"imagenet"`` or ``"0-255"``."""
    from ..backbone_specs import get_spec

    return get_spec(backbone).normalization


# ============================================================================================
# Helpers
# ============================================================================================
def _to_numpy_sample(sample: dict[str, Any]) -> dict[str, Any]:
    """Images to ``[H, W, 3]`` numpy, maps to ``[H, W]`` numpy; other values unchanged."""
    out: dict[str, Any] = {}
    for key, value in sample.items():
        if isinstance(value, torch.Tensor):
            arr = value.detach().cpu().numpy()
            if key in ("left", "right") and arr.ndim == 3:
                arr = arr.transpose(1, 2, 0)
            out[key] = arr
        else:
            out[key] = value
    for key in ("left", "right"):
        img = out[key]
        if img.ndim != 3 or img.shape[2] != 3:
            raise ValueError(f"{key}: expected an image [H, W, 3] (numpy) or [3, H, W] (torch), got {img.shape}")
    return out


def _maps_to_tensors(sample: dict[str, Any], out: dict[str, Any]) -> None:
    for key, value in sample.items():
        if key in ("left", "right"):
            continue
        if isinstance(value, np.ndarray):
            out[key] = torch.from_numpy(np.ascontiguousarray(value))
        else:
            out[key] = value


# ============================================================================================
# Training transform
# ============================================================================================
@dataclass
class StereoTransform:
    """Training augmentation: scale jitter, random crop, colour jitter, eraser, normalisation.

    Steps, in order (each optional):

    1. **Scale jitter** (``scale_range`` not None, probability ``scale_prob``): both images are
       resized by ``2 ** U(scale_range)`` (plus an independent x/y stretch ``2 ** U(+-max_stretch)``
       with probability ``stretch_prob``), clipped so the result still covers the crop. Disparity
       is multiplied by the **width** scale. Dense maps (SceneFlow): bilinear disparity, ``valid``
       kept only where all contributing pixels were valid. Sparse maps (KITTI, ``sparse=True``):
       valid points are scattered to their new position (closest surface wins), no interpolation.
       ``obj_map`` is resized with nearest neighbour.
    2. **Random crop** of ``crop_size = (h, w)``: the same window for both images and every map;
       the right image's window may move vertically by up to ``y_jitter`` pixels. Inputs smaller
       than the crop are zero-padded at the bottom/right with ``valid = False``.
    3. **Colour jitter** (``color`` not None): one parameter set for both views, or, with
       probability ``asymmetric_prob``, independent parameters per view.
    4. **Eraser** (probability ``eraser_prob``): 1-2 rectangles of the right image (50-100 px, at
       most half the crop) are filled with its mean colour (IGEV's occlusion augmentation).
    5. ``valid &= 0 < disparity < max_disp`` when ``max_disp`` is set, then :func:`normalize`.

    Args:
        crop_size: ``(h, w)`` or None (no crop).
        scale_range: log2 scale range, e.g. ``(-0.2, 0.4)`` for IGEV; None disables scale jitter.
        scale_prob: probability of applying scale jitter.
        max_stretch, stretch_prob: anisotropic stretch (log2 range and probability).
        color: photometric jitter parameters, or None.
        asymmetric_prob: probability of independent colour jitter per view.
        eraser_prob: probability of the eraser.
        y_jitter: maximum vertical offset of the right crop (pixels; 0 = off).
        normalize: ``"imagenet"`` or ``"0-255"`` (see :func:`normalize`).
        max_disp: upper bound re-applied to ``valid`` after scaling (None = keep the loader's mask).
        sparse: sparse ground truth (KITTI). None lets the loader decide.
        seed: base seed of the internal generator (see the module docstring).
    """

    crop_size: Optional[tuple[int, int]] = (256, 512)
    scale_range: Optional[tuple[float, float]] = None
    scale_prob: float = 1.0
    max_stretch: float = 0.2
    stretch_prob: float = 0.0
    color: Optional[ColorJitter] = field(default_factory=ColorJitter)
    asymmetric_prob: float = 0.2
    eraser_prob: float = 0.0
    y_jitter: int = 0
    normalize: str = "imagenet"
    max_disp: Optional[float] = None
    sparse: Optional[bool] = None
    seed: int = 0
    _rng: Optional[np.random.Generator] = field(default=None, init=False, repr=False, compare=False)
    _rng_key: Any = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.normalize not in NORMALIZATION_MODES:
            raise ValueError(f"StereoTransform: normalize must be one of {NORMALIZATION_MODES}, got {self.normalize!r}")
        if self.crop_size is not None:
            if len(self.crop_size) != 2 or min(self.crop_size) <= 0:
                raise ValueError(f"StereoTransform: crop_size must be (h, w) > 0, got {self.crop_size}")
            self.crop_size = (int(self.crop_size[0]), int(self.crop_size[1]))
        if self.scale_range is not None and self.scale_range[0] > self.scale_range[1]:
            raise ValueError(f"StereoTransform: scale_range must be (low, high), got {self.scale_range}")

    # ---------------------------------------------------------------------------------------
    @classmethod
    def igev(cls, crop_size: tuple[int, int] = (320, 736), seed: int = 0, **kwargs: Any) -> "StereoTransform":
        """IGEV-Stereo's SceneFlow augmentation: scale ``2^U(-0.2, 0.4)``, stretch (p 0.8, 0.2),
        ColorJitter (0.4, 0.4, [0, 1.4], 0.5/pi) asymmetric with p 0.2, y-jitter, eraser p 0.5,
        inputs 0..255."""
        params = dict(
            crop_size=crop_size, scale_range=(-0.2, 0.4), stretch_prob=0.8, max_stretch=0.2,
            color=ColorJitter(), asymmetric_prob=0.2, eraser_prob=0.5, y_jitter=2, normalize="0-255",
            seed=seed,
        )
        params.update(kwargs)
        return cls(**params)

    @classmethod
    def crop_only(cls, crop_size: tuple[int, int] = (256, 512), normalize: str = "imagenet", seed: int = 0,
                  **kwargs: Any) -> "StereoTransform":
        """PSMNet / GwcNet / MobileStereoNet protocol: a random crop and normalisation only."""
        return cls(crop_size=crop_size, color=None, normalize=normalize, seed=seed, **kwargs)

    def with_sparse(self, sparse: bool) -> "StereoTransform":
        """A copy with ``sparse`` set (fresh random state)."""
        return dataclasses.replace(self, sparse=sparse)

    # ---------------------------------------------------------------------------------------
    def generator(self) -> np.random.Generator:
        """The internal generator for the current process / DataLoader worker."""
        info = torch.utils.data.get_worker_info()
        key = (os.getpid(), None if info is None else (info.id, info.seed))
        if self._rng is None or self._rng_key != key:
            entropy = [self.seed] if info is None else [self.seed, info.id, int(info.seed) % (1 << 63)]
            self._rng = np.random.default_rng(np.random.SeedSequence(entropy))
            self._rng_key = key
        return self._rng

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_rng"] = None  # every copy restarts from its seed
        state["_rng_key"] = None
        return state

    # ---------------------------------------------------------------------------------------
    def _scale(self, s: dict[str, Any], rng: np.random.Generator) -> dict[str, Any]:
        h, w = s["left"].shape[:2]
        scale = 2.0 ** rng.uniform(*self.scale_range)
        sx = sy = scale
        if rng.random() < self.stretch_prob:
            sx *= 2.0 ** rng.uniform(-self.max_stretch, self.max_stretch)
            sy *= 2.0 ** rng.uniform(-self.max_stretch, self.max_stretch)
        if self.crop_size is not None:
            ch, cw = self.crop_size
            margin = 2 * self.y_jitter
            min_sx, min_sy = (cw + 1) / w, (ch + margin + 1) / h
            sx, sy = max(sx, min_sx), max(sy, min_sy)
        nw, nh = max(1, int(round(w * sx))), max(1, int(round(h * sy)))
        sx, sy = nw / w, nh / h  # the scale actually applied
        out = dict(s)
        for key in ("left", "right"):
            out[key] = cv2.resize(s[key], (nw, nh), interpolation=cv2.INTER_LINEAR)
        if "disparity" in s:
            if self.sparse:
                d, v, noc = _resize_sparse(s["disparity"], s["valid"], s.get("valid_noc"), sx, sy, (nh, nw))
                out["disparity"], out["valid"] = d, v
                if noc is not None:
                    out["valid_noc"] = noc
            else:
                out["disparity"] = cv2.resize(s["disparity"], (nw, nh), interpolation=cv2.INTER_LINEAR) * sx
                for key in ("valid", "valid_noc"):
                    if key in s:
                        frac = cv2.resize(s[key].astype(np.float32), (nw, nh), interpolation=cv2.INTER_LINEAR)
                        out[key] = frac > 0.999
        if "obj_map" in s:
            out["obj_map"] = cv2.resize(s["obj_map"], (nw, nh), interpolation=cv2.INTER_NEAREST)
        return out

    def _crop(self, s: dict[str, Any], rng: np.random.Generator) -> dict[str, Any]:
        ch, cw = self.crop_size
        out = dict(s)
        h, w = s["left"].shape[:2]
        if h < ch or w < cw:
            for key, value in s.items():
                if isinstance(value, np.ndarray):
                    out[key] = _pad_to(value, ch, cw)
            h, w = max(h, ch), max(w, cw)
        y0 = int(rng.integers(0, h - ch + 1))
        x0 = int(rng.integers(0, w - cw + 1))
        y1 = y0
        if self.y_jitter > 0:
            y1 = int(np.clip(y0 + rng.integers(-self.y_jitter, self.y_jitter + 1), 0, h - ch))
        for key, value in out.items():
            if isinstance(value, np.ndarray):
                yy = y1 if key == "right" else y0
                out[key] = value[yy : yy + ch, x0 : x0 + cw]
        return out

    def _eraser(self, right: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        h, w = right.shape[:2]
        right = right.copy()
        mean = right.reshape(-1, 3).mean(axis=0)
        for _ in range(int(rng.integers(1, 3))):
            x0, y0 = int(rng.integers(0, w)), int(rng.integers(0, h))
            dx = int(rng.integers(min(50, w // 2), min(100, w // 2) + 1))
            dy = int(rng.integers(min(50, h // 2), min(100, h // 2) + 1))
            right[y0 : y0 + dy, x0 : x0 + dx] = mean
        return right

    def __call__(self, sample: dict[str, Any], rng: Optional[np.random.Generator] = None) -> dict[str, Any]:
        """Augment one sample.

        Args:
            sample: images ``uint8 [H, W, 3]`` (numpy) or ``[3, H, W]`` (torch) and maps ``[H, W]``.
            rng: generator to draw from (default: the internal one, see the module docstring).

        Returns:
            tensors: ``left``/``right`` ``float32 [3, h, w]`` normalised, ``disparity`` ``float32
            [h, w]``, ``valid`` ``bool [h, w]`` (and the other maps), ``(h, w) = crop_size``.
        """
        rng = self.generator() if rng is None else rng
        s = _to_numpy_sample(sample)
        if self.scale_range is not None and rng.random() < self.scale_prob:
            s = self._scale(s, rng)
        if self.crop_size is not None:
            s = self._crop(s, rng)
        left, right = s["left"], s["right"]
        if self.color is not None:
            p_left = self.color.sample_params(rng)
            p_right = self.color.sample_params(rng) if rng.random() < self.asymmetric_prob else p_left
            left = ColorJitter.apply(left, p_left)
            right = ColorJitter.apply(right, p_right)
        if self.eraser_prob > 0 and rng.random() < self.eraser_prob:
            right = self._eraser(np.asarray(right, dtype=np.float32), rng)
        if "disparity" in s and self.max_disp is not None:
            d = s["disparity"]
            s["valid"] = s["valid"] & (d > 0) & (d < self.max_disp)
        out: dict[str, Any] = {}
        if "name" in s:
            out["name"] = s["name"]
        out["left"] = normalize_hwc(left, self.normalize)
        out["right"] = normalize_hwc(right, self.normalize)
        rest = {k: v for k, v in s.items() if k not in ("name", "left", "right")}
        _maps_to_tensors(rest, out)
        if "disparity" in out:
            out["disparity"] = out["disparity"].float()
        return out


# ============================================================================================
# Evaluation transform
# ============================================================================================
@dataclass
class EvalTransform:
    """No augmentation: images to normalised ``float32 [3, H, W]``, maps to tensors.

    Args:
        normalize: ``"imagenet"`` or ``"0-255"`` (see :func:`normalize`).
        max_disp: if set, ``valid &= 0 < disparity < max_disp``.
    """

    normalize: str = "imagenet"
    max_disp: Optional[float] = None

    def __post_init__(self) -> None:
        if self.normalize not in NORMALIZATION_MODES:
            raise ValueError(f"EvalTransform: normalize must be one of {NORMALIZATION_MODES}, got {self.normalize!r}")

    def __call__(self, sample: dict[str, Any], rng: Optional[np.random.Generator] = None) -> dict[str, Any]:
        s = _to_numpy_sample(sample)
        out: dict[str, Any] = {}
        if "name" in s:
            out["name"] = s["name"]
        out["left"] = normalize_hwc(s["left"], self.normalize)
        out["right"] = normalize_hwc(s["right"], self.normalize)
        if "disparity" in s and self.max_disp is not None:
            d = s["disparity"]
            s["valid"] = s["valid"] & (d > 0) & (d < self.max_disp)
        _maps_to_tensors({k: v for k, v in s.items() if k not in ("name", "left", "right")}, out)
        return out
