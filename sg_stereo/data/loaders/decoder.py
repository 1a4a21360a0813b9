"""Decoding: a row of file paths becomes a sample (:class:`StereoDecoder`), and the row helpers every loader
shares (:func:`_finish`, :func:`_verify_sizes`). The sample layout: :mod:`sg_stereo.data.loaders`."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Optional, Union

import cv2
import datasets
import numpy as np
import torch

from ..formats import StereoDataError, _imread, image_size, read_image, read_mask, read_pfm
from ..formats import read_kitti_disparity, read_kitti_obj_map, read_middlebury_disparity

PathLike = Union[str, os.PathLike]
SampleTransform = Callable[[dict], dict]

FOLDER_IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".ppm", ".tif", ".tiff", ".webp")
FOLDER_DISPARITY_SUFFIXES = (".pfm", ".png", ".tif", ".tiff", ".npy")
FOLDER_SPLITS = ("train", "val", "all")


DISPARITY_FORMATS = ("pfm", "kitti", "middlebury", "folder")


def read_folder_disparity(path: PathLike) -> tuple[np.ndarray, np.ndarray]:
    """A disparity map of :func:`load_folder`, by suffix: ``.pfm``; ``.png`` (16-bit, ``value / 256``,
    0 = invalid); ``.tif``/``.tiff`` (float, read with ``cv2.IMREAD_UNCHANGED``); ``.npy`` (``[H, W]``).

    Returns ``(disparity, valid)``: float32 with non-finite values set to 0, and ``finite & > 0``.
    """
    suffix = Path(path).suffix.lower()
    if suffix == ".png":
        return read_kitti_disparity(path)
    if suffix == ".pfm":
        disp = read_pfm(path)
    elif suffix in (".tif", ".tiff"):
        disp = _imread(path, cv2.IMREAD_UNCHANGED)
    elif suffix == ".npy":
        try:
            disp = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as error:
            raise StereoDataError(f"{path}: could not read the .npy array ({error})") from None
    else:
        raise StereoDataError(f"{path}: unsupported disparity file, expected {', '.join(FOLDER_DISPARITY_SUFFIXES)}")
    if disp.ndim == 3:  # a multi-channel map: the first channel
        disp = disp[:, :, 0]
    if disp.ndim != 2 or not np.issubdtype(disp.dtype, np.number):
        raise StereoDataError(f"{path}: expected a one-channel [H, W] disparity map, got {disp.dtype} {disp.shape}")
    disp = disp.astype(np.float32, copy=False)
    finite = np.isfinite(disp)
    return np.where(finite, disp, 0.0).astype(np.float32), finite & (disp > 0)
def _hwc_to_chw(img: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(img.transpose(2, 0, 1)))


@dataclass
class StereoDecoder:
    """Batch transform for ``Dataset.with_transform`` that turns path rows into samples.

    Args:
        disparity_format: ``"pfm"`` (SceneFlow), ``"kitti"`` (16-bit PNG), ``"middlebury"``
            (PFM with inf = invalid) or ``"folder"`` (by suffix: see :func:`read_folder_disparity`).
        max_disp: if set, ``valid`` also requires ``disparity < max_disp``; ``valid`` always requires
            a finite ``disparity > 0``. The ``disparity`` tensor keeps the raw values (only non-finite
            values are replaced by 0).
        sparse: whether the ground truth is sparse (KITTI); passed on to a
            :class:`~sg_stereo.data.transforms.StereoTransform` whose ``sparse`` is ``None``.
        transform: optional per-sample transform applied after decoding. It receives the sample with
            **numpy** arrays (images ``uint8 [H, W, 3]``, maps ``[H, W]``) and must return a dict
            of tensors. Without one, samples are converted to tensors as documented in the module.
    """

    disparity_format: str = "pfm"
    max_disp: Optional[float] = None
    sparse: bool = False
    transform: Optional[SampleTransform] = None

    def __post_init__(self) -> None:
        if self.disparity_format not in DISPARITY_FORMATS:
            raise ValueError(f"disparity_format must be one of {DISPARITY_FORMATS}, got {self.disparity_format!r}")
        # Late import: transforms does not depend on loaders.
        from ..transforms import StereoTransform

        if isinstance(self.transform, StereoTransform) and self.transform.sparse is None:
            self.transform = self.transform.with_sparse(self.sparse)

    # ----------------------------------------------------------------------------------------
    def _read_disparity(self, path: str) -> tuple[np.ndarray, np.ndarray]:
        if self.disparity_format == "kitti":
            disp, valid = read_kitti_disparity(path)
        elif self.disparity_format == "middlebury":
            disp, valid = read_middlebury_disparity(path)
        elif self.disparity_format == "folder":
            disp, valid = read_folder_disparity(path)
        else:
            disp = read_pfm(path)
            if disp.ndim == 3:  # some tools write disparity as a 3-channel PF
                disp = disp[:, :, 0]
            finite = np.isfinite(disp)
            valid = finite & (disp > 0)
            if not finite.all():
                disp = np.where(finite, disp, 0.0).astype(np.float32)
        if self.max_disp is not None:
            valid = valid & (disp < self.max_disp)
        return disp, valid

    def decode_row(self, row: dict[str, Any]) -> dict[str, Any]:
        """Decode one row of paths into a numpy sample (images ``uint8 [H, W, 3]``).

        Raises:
            StereoDataError: unreadable files, or maps whose size differs from the left image.
        """
        left = read_image(row["left"])
        right = read_image(row["right"])
        h, w = left.shape[:2]
        if right.shape[:2] != (h, w):
            raise StereoDataError(
                f"{row['right']}: right image is {right.shape[1]}x{right.shape[0]}, "
                f"expected {w}x{h} like the left image {row['left']}"
            )
        sample: dict[str, Any] = {"name": row.get("name", ""), "left": left, "right": right}

        def check(path: str, arr: np.ndarray, what: str) -> None:
            if arr.shape[:2] != (h, w):
                raise StereoDataError(
                    f"{path}: {what} is {arr.shape[1]}x{arr.shape[0]}, expected {w}x{h} like the "
                    f"left image {row['left']}"
                )

        disp_path = row.get("disparity")
        if disp_path:
            disp, valid = self._read_disparity(disp_path)
            check(disp_path, disp, "disparity")
            sample["disparity"] = disp
            sample["valid"] = valid
        noc_path = row.get("disparity_noc")
        if noc_path:
            if noc_path == disp_path:
                sample["valid_noc"] = sample["valid"].copy()
            else:
                noc_disp, noc_valid = self._read_disparity(noc_path)
                check(noc_path, noc_disp, "non-occluded disparity")
                sample["valid_noc"] = noc_valid
        valid_path = row.get("valid_mask")
        if valid_path and "valid" in sample:
            mask = read_mask(valid_path)
            check(valid_path, mask, "validity mask")
            sample["valid"] = sample["valid"] & (mask != 0)
        mask_path = row.get("mask_noc")
        if mask_path:
            mask = read_mask(mask_path)
            check(mask_path, mask, "occlusion mask")
            base = sample.get("valid", np.ones((h, w), dtype=bool))
            sample["valid_noc"] = base & (mask == 255)
        obj_path = row.get("obj_map")
        if obj_path:
            obj = read_kitti_obj_map(obj_path)
            check(obj_path, obj, "object map")
            sample["obj_map"] = obj
        return sample

    @staticmethod
    def to_tensors(sample: dict[str, Any]) -> dict[str, Any]:
        """numpy sample -> tensor sample (images ``[H, W, 3]`` -> ``[3, H, W]``, dtypes kept)."""
        out: dict[str, Any] = {}
        for key, value in sample.items():
            if isinstance(value, np.ndarray):
                out[key] = _hwc_to_chw(value) if value.ndim == 3 else torch.from_numpy(np.ascontiguousarray(value))
            else:
                out[key] = value
        return out

    def __call__(self, batch: dict[str, list]) -> dict[str, list]:
        """Decode a batch of rows (``{column: [values]}``) into ``{key: [per-sample values]}``."""
        keys = list(batch.keys())
        n = len(batch[keys[0]]) if keys else 0
        samples = []
        for i in range(n):
            row = {k: batch[k][i] for k in keys}
            sample = self.decode_row(row)
            sample = self.transform(sample) if self.transform is not None else self.to_tensors(sample)
            samples.append(sample)
        if not samples:
            return {k: [] for k in keys}
        out_keys = list(samples[0].keys())
        for s in samples[1:]:
            if list(s.keys()) != out_keys:
                raise StereoDataError(
                    f"samples in one batch have different keys: {out_keys} vs {list(s.keys())}"
                )
        return {k: [s[k] for s in samples] for k in out_keys}


def get_decoder(ds: datasets.Dataset) -> StereoDecoder:
    """The :class:`StereoDecoder` a loader installed on ``ds``."""
    fmt = ds.format
    transform = (fmt.get("format_kwargs") or {}).get("transform")
    if not isinstance(transform, StereoDecoder):
        raise ValueError(
            "this dataset has no StereoDecoder transform; build it with load_sceneflow / load_kitti / "
            "load_middlebury / build_dataset"
        )
    return transform


def with_sample_transform(ds: datasets.Dataset, transform: Optional[SampleTransform]) -> datasets.Dataset:
    """Return ``ds`` decoding with the same settings, followed by ``transform`` (or none).

    Use this rather than ``ds.with_transform(...)``, which would replace the decoder.
    """
    dec = get_decoder(ds)
    new = StereoDecoder(dec.disparity_format, dec.max_disp, dec.sparse, transform)
    return ds.with_transform(new)


def _finish(
    rows: dict[str, list], disparity_format: str, max_disp: Optional[float], sparse: bool,
    transform: Optional[SampleTransform], what: str,
) -> datasets.Dataset:
    if not rows["name"]:
        raise StereoDataError(f"{what}: no stereo pairs found")
    ds = datasets.Dataset.from_dict(rows)
    return ds.with_transform(StereoDecoder(disparity_format, max_disp, sparse, transform))


def _file_size(path: PathLike) -> tuple[int, int]:
    """``(height, width)`` of an image, PFM or ``.npy`` map (``.npy``: from its header)."""
    if str(path).lower().endswith(".npy"):
        try:
            shape = np.load(path, mmap_mode="r", allow_pickle=False).shape
        except (OSError, ValueError) as error:
            raise StereoDataError(f"{path}: could not read the .npy array ({error})") from None
        return int(shape[0]), int(shape[1]) if len(shape) > 1 else 1
    return image_size(path)


def _verify_sizes(rows: dict[str, list]) -> None:
    """Check from the file headers that every file of a row has the left image's size."""
    keys = [k for k in ("right", "disparity", "disparity_noc", "obj_map", "mask_noc", "valid_mask") if k in rows]
    for i, left in enumerate(rows["left"]):
        size = image_size(left)
        for k in keys:
            path = rows[k][i]
            if not path:
                continue
            other = _file_size(path)
            if other != size:
                raise StereoDataError(
                    f"{path}: {k} is {other[1]}x{other[0]}, expected {size[1]}x{size[0]} like the "
                    f"left image {left}"
                )


