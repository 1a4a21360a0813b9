"""Dataset loaders: SceneFlow, KITTI 2012/2015 and Middlebury as :class:`datasets.Dataset`.

The Arrow table holds **file paths only** (one row per stereo pair, sorted, deterministic). Pixels
are decoded lazily by a :class:`StereoDecoder` installed with ``Dataset.with_transform``; indexing
a loaded dataset returns a *sample*::

    {
        "name":      str,                       # e.g. "FlyingThings3D/TRAIN/A/0000/0006", "000001_10"
        "left":      torch.uint8   [3, H, W],   # RGB
        "right":     torch.uint8   [3, H, W],
        "disparity": torch.float32 [H, W],      # left-view disparity in pixels; 0 where not finite
        "valid":     torch.bool    [H, W],      # ground truth usable (see each loader)
        "valid_noc": torch.bool    [H, W],      # KITTI (disp_noc) / Middlebury (mask0nocc) only
        "obj_map":   torch.uint8   [H, W],      # KITTI 2015 only: 0 = background, >0 = foreground
    }

Test splits without ground truth have no ``disparity`` / ``valid``. With a training or evaluation
transform attached (:func:`with_sample_transform`, or ``transform=`` on the loaders) the images
become normalised ``float32 [3, h, w]`` tensors instead (see :mod:`sg_stereo.data.transforms`).

Reading a column of a decoded dataset (``ds["name"]``) decodes every row, as ``datasets`` runs the
transform on all columns; read metadata from the raw table instead: ``ds.with_format(None)["name"]``.

Every problem with the tree (missing folder, unpaired file, size mismatch, empty split, unreadable
file) raises :class:`~sg_stereo.data.formats.StereoDataError` naming the path and what was expected.
"""

from __future__ import annotations

import logging
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Optional, Sequence, Union

import cv2
import datasets
import numpy as np
import torch

from .formats import StereoDataError, _imread, image_size, read_image, read_mask, read_pfm
from .formats import read_kitti_disparity, read_kitti_obj_map, read_middlebury_disparity

logger = logging.getLogger(__name__)

PathLike = Union[str, os.PathLike]
SampleTransform = Callable[[dict], dict]

__all__ = [
    "KITTI2015_VAL_IDS",
    "KITTI2012_VAL_IDS",
    "SCENEFLOW_SUBSETS",
    "StereoDecoder",
    "load_sceneflow",
    "load_kitti",
    "load_middlebury",
    "load_folder",
    "with_sample_transform",
    "get_decoder",
]

#: GwcNet / MobileStereoNet-style ``kitti15_val`` (20 ids); ``kitti15_train`` is the other 180.
KITTI2015_VAL_IDS: tuple[int, ...] = (
    1, 6, 26, 38, 43, 49, 67, 81, 89, 109, 122, 129, 132, 141, 152, 159, 171, 179, 184, 187,
)
#: GwcNet ``kitti12_val``: 000180-000193; ``kitti12_train`` is 000000-000179.
KITTI2012_VAL_IDS: tuple[int, ...] = tuple(range(180, 194))

#: subset key -> (folder name under the root, depth of the ``left`` folders below
#: ``frames_<pass>`` (after ``TRAIN|TEST`` for FlyingThings3D)).
SCENEFLOW_SUBSETS: dict[str, tuple[str, int]] = {
    "flyingthings3d": ("FlyingThings3D", 2),  # TRAIN|TEST/{A,B,C}/<seq>/left
    "monkaa": ("Monkaa", 1),  # <scene>/left
    "driving": ("Driving", 3),  # {15mm,35mm}_focallength/scene_*/{fast,slow}/left
}

_KITTI_FOLDERS = {
    2015: {"left": "image_2", "right": "image_3", "occ": "disp_occ_0", "noc": "disp_noc_0", "obj": "obj_map"},
    2012: {"left": "colored_0", "right": "colored_1", "occ": "disp_occ", "noc": "disp_noc", "obj": None},
}
_KITTI_NAME = re.compile(r"^(\d{6})_10\.png$")


# ============================================================================================
# Decoding
# ============================================================================================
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
        from .transforms import StereoTransform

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


# ============================================================================================
# SceneFlow
# ============================================================================================
def _find_child(parent: Path, name: str) -> Optional[Path]:
    """``parent/name``, matched case-insensitively if the exact name is absent."""
    p = parent / name
    if p.is_dir():
        return p
    if parent.is_dir():
        for child in sorted(parent.iterdir()):
            if child.is_dir() and child.name.lower() == name.lower():
                return child
    return None


def _files(folder: Path, suffix: str) -> dict[str, Path]:
    """``{stem: path}`` of the files in ``folder`` with ``suffix`` (case-insensitive)."""
    return {p.stem: p for p in sorted(folder.iterdir()) if p.is_file() and p.suffix.lower() == suffix}


def _pair_folder(left_dir: Path, disp_dir: Path, name_prefix: str, rows: dict[str, list]) -> None:
    """Pair ``left_dir/*.png`` with ``../right/*.png`` and ``disp_dir/*.pfm`` strictly by name."""
    right_dir = left_dir.parent / "right"
    lefts = _files(left_dir, ".png")
    if not lefts:
        raise StereoDataError(f"{left_dir}: empty folder, expected NNNN.png left images")
    if not right_dir.is_dir():
        raise StereoDataError(f"{right_dir}: missing folder, expected the right images of {left_dir}")
    rights = _files(right_dir, ".png")
    missing_r = sorted(set(lefts) - set(rights))
    if missing_r:
        raise StereoDataError(
            f"{right_dir / (missing_r[0] + '.png')}: missing right image for {lefts[missing_r[0]]}"
            + (f" (and {len(missing_r) - 1} more)" if len(missing_r) > 1 else "")
        )
    extra_r = sorted(set(rights) - set(lefts))
    if extra_r:
        raise StereoDataError(
            f"{rights[extra_r[0]]}: right image without a left image "
            f"(expected {left_dir / (extra_r[0] + '.png')})"
        )
    if not disp_dir.is_dir():
        raise StereoDataError(f"{disp_dir}: missing folder, expected the left disparities of {left_dir}")
    disps = _files(disp_dir, ".pfm")
    for stem in sorted(lefts):
        if stem not in disps:
            raise StereoDataError(f"{disp_dir / (stem + '.pfm')}: missing disparity for {lefts[stem]}")
        rows["name"].append(f"{name_prefix}/{stem}")
        rows["left"].append(str(lefts[stem]))
        rows["right"].append(str(rights[stem]))
        rows["disparity"].append(str(disps[stem]))


def _sceneflow_list(root: Path, list_file: PathLike) -> dict[str, list]:
    lf = Path(list_file)
    if not lf.is_file():
        raise StereoDataError(f"{lf}: list file does not exist")
    rows: dict[str, list] = {"name": [], "left": [], "right": [], "disparity": []}
    has_disp: Optional[bool] = None
    for lineno, line in enumerate(lf.read_text().splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split()
        if len(parts) not in (2, 3) or (has_disp is not None and (len(parts) == 3) != has_disp):
            raise StereoDataError(
                f"{lf}:{lineno}: expected 'left right disparity' (3 paths, or 2 for every line), "
                f"got {len(parts)} fields"
            )
        has_disp = len(parts) == 3
        paths = [p if os.path.isabs(p) else root / p for p in parts]
        for p in paths:
            if not Path(p).is_file():
                raise StereoDataError(f"{p}: missing file listed in {lf}:{lineno}")
        rows["name"].append(str(Path(parts[0]).with_suffix("")))
        rows["left"].append(str(paths[0]))
        rows["right"].append(str(paths[1]))
        rows["disparity"].append(str(paths[2]) if has_disp else "")
    if not has_disp:
        rows.pop("disparity")
    if not rows["name"]:
        raise StereoDataError(f"{lf}: list file has no entries")
    return rows


def load_sceneflow(
    root: PathLike,
    split: str = "train",
    pass_: str = "finalpass",
    subsets: Optional[Sequence[str]] = None,
    list_file: Optional[PathLike] = None,
    max_disp: Optional[float] = 192,
    transform: Optional[SampleTransform] = None,
    verify: bool = False,
) -> datasets.Dataset:
    """SceneFlow (FlyingThings3D, Monkaa, Driving) in the RAFT-Stereo / IGEV download layout::

        root/FlyingThings3D/frames_<pass>/{TRAIN,TEST}/{A,B,C}/<seq>/{left,right}/NNNN.png
        root/FlyingThings3D/disparity/{TRAIN,TEST}/{A,B,C}/<seq>/left/NNNN.pfm
        root/Monkaa/frames_<pass>/<scene>/{left,right}/NNNN.png            (+ disparity/<scene>/left)
        root/Driving/frames_<pass>/{15mm,35mm}_focallength/scene_{forwards,backwards}/{fast,slow}/{left,right}/NNNN.png

    Args:
        root: dataset root.
        split: ``"train"`` (FlyingThings3D TRAIN + Monkaa + Driving) or ``"test"`` (FlyingThings3D
            TEST; 4,370 pairs in the full set).
        pass_: ``"finalpass"`` or ``"cleanpass"``.
        subsets: any of ``"flyingthings3d"``, ``"monkaa"``, ``"driving"``. Named subsets must exist;
            with the default ``None`` all three are used and missing ones are skipped with a warning
            (at least one must exist).
        list_file: a GwcNet-style list (lines ``left right disparity`` relative to ``root``). When
            given, ``split``, ``pass_`` and ``subsets`` are ignored.
        max_disp: ``valid = finite & 0 < disparity < max_disp`` (``None``: no upper bound). The
            ``disparity`` tensor keeps the raw values.
        transform: optional per-sample transform (see :class:`StereoDecoder`).
        verify: also check every file's size against its left image at load time (reads headers).

    Returns:
        A dataset of paths (columns ``name``, ``left``, ``right``, ``disparity``) that decodes to
        samples as described in the module docstring.
    """
    root = Path(root)
    if not root.is_dir():
        raise StereoDataError(f"{root}: SceneFlow root does not exist")
    if list_file is not None:
        rows = _sceneflow_list(root, list_file)
        if verify:
            _verify_sizes(rows)
        return _finish(rows, "pfm", max_disp, False, transform, str(list_file))
    if split not in ("train", "test"):
        raise ValueError(f"split must be 'train' or 'test' for SceneFlow, got {split!r}")
    if pass_ not in ("finalpass", "cleanpass"):
        raise ValueError(f"pass_ must be 'finalpass' or 'cleanpass', got {pass_!r}")
    explicit = subsets is not None
    wanted = list(subsets) if explicit else list(SCENEFLOW_SUBSETS)
    for s in wanted:
        if s not in SCENEFLOW_SUBSETS:
            raise ValueError(f"unknown SceneFlow subset {s!r}; expected one of {list(SCENEFLOW_SUBSETS)}")
    if split == "test":
        if explicit and "flyingthings3d" not in wanted:
            raise ValueError("the SceneFlow test split is FlyingThings3D TEST; subsets must include 'flyingthings3d'")
        wanted = ["flyingthings3d"]

    rows: dict[str, list] = {"name": [], "left": [], "right": [], "disparity": []}
    found_any = False
    for key in wanted:
        folder, depth = SCENEFLOW_SUBSETS[key]
        sub = _find_child(root, folder)
        if sub is None:
            expected = root / folder
            if explicit or split == "test":
                hint = ""
                if (root / f"frames_{pass_}").is_dir():
                    hint = (
                        f" ({root / f'frames_{pass_}'} exists: for the merged GwcNet/IGEV layout pass a "
                        "list_file)"
                    )
                raise StereoDataError(f"{expected}: missing folder, expected the {folder} subset{hint}")
            logger.warning("SceneFlow: %s not found, skipping the %s subset", expected, folder)
            continue
        found_any = True
        frames = sub / f"frames_{pass_}"
        if not frames.is_dir():
            other = "cleanpass" if pass_ == "finalpass" else "finalpass"
            hint = f" ({sub / f'frames_{other}'} exists: pass pass_={other!r})" if (sub / f"frames_{other}").is_dir() else ""
            raise StereoDataError(f"{frames}: missing folder, expected the {pass_} images of {folder}{hint}")
        disp_root = sub / "disparity"
        if not disp_root.is_dir():
            raise StereoDataError(f"{disp_root}: missing folder, expected the disparities of {folder}")
        if key == "flyingthings3d":
            part = "TRAIN" if split == "train" else "TEST"
            frames = frames / part
            disp_root = disp_root / part
            if not frames.is_dir():
                raise StereoDataError(f"{frames}: missing folder, expected FlyingThings3D {part}/{{A,B,C}}/<seq>/left")
        pattern = "/".join(["*"] * depth + ["left"])
        left_dirs = sorted(p for p in frames.glob(pattern) if p.is_dir())
        if not left_dirs:
            raise StereoDataError(
                f"{frames}: empty folder, expected {pattern}/NNNN.png ({folder} layout)"
            )
        for left_dir in left_dirs:
            rel = left_dir.parent.relative_to(frames)
            prefix = f"{folder}/{part}/{rel.as_posix()}" if key == "flyingthings3d" else f"{folder}/{rel.as_posix()}"
            _pair_folder(left_dir, disp_root / rel / "left", prefix, rows)
    if not found_any:
        raise StereoDataError(
            f"{root}: none of the SceneFlow subsets {[SCENEFLOW_SUBSETS[k][0] for k in wanted]} found; "
            "expected root/FlyingThings3D/frames_<pass>/TRAIN/... (or pass list_file)"
        )
    if verify:
        _verify_sizes(rows)
    return _finish(rows, "pfm", max_disp, False, transform, f"{root} (SceneFlow {split})")


# ============================================================================================
# KITTI
# ============================================================================================
def _kitti_frames(folder: Path, what: str) -> dict[int, Path]:
    """``{id: path}`` of the ``NNNNNN_10.png`` files (``_11`` frames are ignored)."""
    if not folder.is_dir():
        raise StereoDataError(f"{folder}: missing folder, expected {what} (NNNNNN_10.png)")
    out = {}
    for p in sorted(folder.iterdir()):
        m = _KITTI_NAME.match(p.name)
        if m and p.is_file():
            out[int(m.group(1))] = p
    if not out:
        raise StereoDataError(f"{folder}: empty folder, expected {what} (NNNNNN_10.png)")
    return out


def load_kitti(
    root: PathLike,
    year: int = 2015,
    split: str = "train",
    mask: str = "occ",
    val_ids: Optional[Iterable[int]] = None,
    max_disp: Optional[float] = None,
    transform: Optional[SampleTransform] = None,
    verify: bool = False,
) -> datasets.Dataset:
    """KITTI stereo 2012 / 2015 in the official layout.

    ::

        2015: root/training/{image_2, image_3, disp_occ_0, disp_noc_0, obj_map}/NNNNNN_10.png
        2012: root/training/{colored_0, colored_1, disp_occ, disp_noc}/NNNNNN_10.png
        test: root/testing/{image_2, image_3 | colored_0, colored_1}/NNNNNN_10.png

    Only ``_10`` frames are used and files are paired strictly by their id.

    Args:
        root: the folder holding ``training`` (and/or ``testing``).
        year: 2012 or 2015.
        split: ``"train"`` (training minus ``val_ids``), ``"val"`` (``val_ids``), ``"trainval"``
            (all training pairs) or ``"test"`` (``testing``, images only).
        mask: ``"occ"`` (``disparity`` from ``disp_occ*``, all pixels) or ``"noc"`` (from
            ``disp_noc*``). If the ``disp_noc*`` folder exists, ``valid_noc`` is always decoded.
        val_ids: override the validation ids (default: :data:`KITTI2015_VAL_IDS` /
            :data:`KITTI2012_VAL_IDS`, the GwcNet splits). Ids absent from the tree are ignored.
        max_disp: if set, ``valid`` also requires ``disparity < max_disp`` (default: ``valid =
            disparity > 0``, the KITTI mask).
        transform: optional per-sample transform; a ``StereoTransform`` gets ``sparse=True``.
        verify: also check every file's size against its left image at load time.

    Returns:
        A dataset of paths with columns ``name`` (``"NNNNNN_10"``), ``left``, ``right`` and, except
        for ``test``, ``disparity`` (+ ``disparity_noc``, + ``obj_map`` for 2015 when present).
    """
    if year not in _KITTI_FOLDERS:
        raise ValueError(f"year must be 2012 or 2015, got {year!r}")
    if split not in ("train", "val", "trainval", "test"):
        raise ValueError(f"split must be 'train', 'val', 'trainval' or 'test', got {split!r}")
    if mask not in ("occ", "noc"):
        raise ValueError(f"mask must be 'occ' or 'noc', got {mask!r}")
    root = Path(root)
    names = _KITTI_FOLDERS[year]
    base = root / ("testing" if split == "test" else "training")
    if not base.is_dir():
        raise StereoDataError(f"{base}: missing folder, expected the KITTI {year} layout ({names['left']}, ...)")
    lefts = _kitti_frames(base / names["left"], f"KITTI {year} left images")
    rights = _kitti_frames(base / names["right"], f"KITTI {year} right images")
    for i in sorted(set(lefts) | set(rights)):
        if i not in rights:
            raise StereoDataError(f"{base / names['right'] / lefts[i].name}: missing right image for {lefts[i]}")
        if i not in lefts:
            raise StereoDataError(f"{rights[i]}: right image without a left image (expected {base / names['left'] / rights[i].name})")

    maps: dict[str, dict[int, Path]] = {}
    if split != "test":
        disp_key = names[mask]
        maps["disparity"] = _kitti_frames(base / disp_key, f"KITTI {year} {mask} disparities")
        noc_dir = base / names["noc"]
        if noc_dir.is_dir():
            maps["disparity_noc"] = _kitti_frames(noc_dir, f"KITTI {year} noc disparities")
        if names["obj"] is not None and (base / names["obj"]).is_dir():
            maps["obj_map"] = _kitti_frames(base / names["obj"], "KITTI 2015 object maps")
        for key, files in maps.items():
            folder = next(iter(files.values())).parent
            for i in sorted(lefts):
                if i not in files:
                    raise StereoDataError(f"{folder / lefts[i].name}: missing {key} file for {lefts[i]}")

    ids = sorted(lefts)
    if split in ("train", "val"):
        vset = set(KITTI2015_VAL_IDS if year == 2015 else KITTI2012_VAL_IDS) if val_ids is None else {int(v) for v in val_ids}
        ids = [i for i in ids if (i in vset) == (split == "val")]
        if not ids:
            raise StereoDataError(
                f"{base}: the KITTI {year} {split!r} split is empty (validation ids {sorted(vset)}, "
                f"found ids {sorted(lefts)[:5]}{'...' if len(lefts) > 5 else ''})"
            )
    rows: dict[str, list] = {"name": [], "left": [], "right": []}
    for key in maps:
        rows[key] = []
    for i in ids:
        rows["name"].append(lefts[i].stem)
        rows["left"].append(str(lefts[i]))
        rows["right"].append(str(rights[i]))
        for key, files in maps.items():
            rows[key].append(str(files[i]))
    if verify:
        _verify_sizes(rows)
    return _finish(rows, "kitti", max_disp, True, transform, f"{base} (KITTI {year} {split})")


# ============================================================================================
# Middlebury
# ============================================================================================
def load_middlebury(
    root: PathLike,
    split: str = "train",
    resolution: str = "F",
    require_gt: Optional[bool] = None,
    max_disp: Optional[float] = None,
    transform: Optional[SampleTransform] = None,
    verify: bool = False,
) -> datasets.Dataset:
    """Middlebury 2014 / MiddEval3: one folder per scene with ``im0.png``, ``im1.png`` and the left
    ground truth ``disp0GT.pfm`` (MiddEval3) or ``disp0.pfm`` (2014 full set); inf = invalid.

    Args:
        root: a folder of scene folders, or a MiddEval3 root holding ``training{F,H,Q}`` /
            ``test{F,H,Q}`` (then ``split`` and ``resolution`` pick one of those).
        split: ``"train"`` or ``"test"`` (MiddEval3 roots only).
        resolution: ``"F"``, ``"H"`` or ``"Q"`` (MiddEval3 roots only).
        require_gt: every scene must have a ground truth (default: True, except for the MiddEval3
            test folders). With ``False`` and missing ground truth, no ``disparity`` is decoded.
        max_disp: if set, ``valid`` also requires ``disparity < max_disp``.
        transform: optional per-sample transform.
        verify: also check every file's size against its left image at load time.

    Returns:
        A dataset of paths with columns ``name`` (scene folder), ``left``, ``right``,
        ``disparity`` (+ ``mask_noc`` from ``mask0nocc.png`` if every scene has one, decoded into
        ``valid_noc`` = valid and mask == 255).
    """
    root = Path(root)
    if not root.is_dir():
        raise StereoDataError(f"{root}: Middlebury root does not exist")
    if resolution not in ("F", "H", "Q"):
        raise ValueError(f"resolution must be 'F', 'H' or 'Q', got {resolution!r}")
    if split not in ("train", "test"):
        raise ValueError(f"split must be 'train' or 'test', got {split!r}")
    scenes_root = root
    if any((root / f"{s}{r}").is_dir() for s in ("training", "test") for r in "FHQ"):
        scenes_root = root / f"{'training' if split == 'train' else 'test'}{resolution}"
        if not scenes_root.is_dir():
            raise StereoDataError(f"{scenes_root}: missing folder, expected MiddEval3 {split} scenes")
        if require_gt is None:
            require_gt = split == "train"
    if require_gt is None:
        require_gt = True

    rows: dict[str, list] = {"name": [], "left": [], "right": [], "disparity": [], "mask_noc": []}
    for scene in sorted(p for p in scenes_root.iterdir() if p.is_dir()):
        im0, im1 = scene / "im0.png", scene / "im1.png"
        if not im0.is_file() and not im1.is_file():
            continue  # not a scene folder
        if not im0.is_file():
            raise StereoDataError(f"{im0}: missing left image (im0.png) in scene {scene}")
        if not im1.is_file():
            raise StereoDataError(f"{im1}: missing right image (im1.png) in scene {scene}")
        gt = next((scene / n for n in ("disp0GT.pfm", "disp0.pfm") if (scene / n).is_file()), None)
        if gt is None and require_gt:
            raise StereoDataError(f"{scene / 'disp0GT.pfm'}: missing ground truth (disp0GT.pfm or disp0.pfm)")
        mask = scene / "mask0nocc.png"
        rows["name"].append(scene.name)
        rows["left"].append(str(im0))
        rows["right"].append(str(im1))
        rows["disparity"].append(str(gt) if gt is not None else "")
        rows["mask_noc"].append(str(mask) if mask.is_file() else "")
    if not rows["name"]:
        raise StereoDataError(f"{scenes_root}: empty folder, expected <scene>/im0.png, im1.png, disp0GT.pfm")
    if not all(rows["disparity"]):
        if any(rows["disparity"]):
            missing = next(n for n, d in zip(rows["name"], rows["disparity"]) if not d)
            logger.warning("Middlebury: %s has no ground truth; loading images only", scenes_root / missing)
        rows.pop("disparity")
        rows.pop("mask_noc")
    elif not all(rows["mask_noc"]):
        rows.pop("mask_noc")
    if verify:
        _verify_sizes(rows)
    return _finish(rows, "middlebury", max_disp, False, transform, f"{scenes_root} (Middlebury)")


# ============================================================================================
# Your own folders
# ============================================================================================
FOLDER_IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".ppm", ".tif", ".tiff", ".webp")
FOLDER_DISPARITY_SUFFIXES = (".pfm", ".png", ".tif", ".tiff", ".npy")
FOLDER_SPLITS = ("train", "val", "all")


def _stems(folder: Path, suffixes: Sequence[str], what: str) -> dict[str, Path]:
    """``{stem: path}`` of the files of ``folder`` with one of ``suffixes``; two files of one stem: an error."""
    found: dict[str, Path] = {}
    for p in sorted(folder.iterdir()):
        if not p.is_file() or p.suffix.lower() not in suffixes or p.name.startswith("."):
            continue
        if p.stem in found:
            raise StereoDataError(f"{found[p.stem]} and {p}: two {what} files for the stem {p.stem!r}; keep one")
        found[p.stem] = p
    return found


def _unpaired(have: dict[str, Path], other: dict[str, Path], other_dir: Path, what: str) -> None:
    """Every stem of ``have`` must be in ``other``; else a :class:`StereoDataError` naming the first file."""
    missing = sorted(set(have) - set(other))
    if missing:
        more = f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""
        raise StereoDataError(f"{have[missing[0]]}: no {what} with the stem {missing[0]!r} in {other_dir} "
                              f"(files are matched by stem){more}")


def _split_stems(root: Path, split: str, stems: Sequence[str]) -> list[str]:
    """The stems of ``split``: ``root/splits/{split}.txt`` when it exists (one stem per line, ``#`` comments);
    ``train`` without a list: every stem not in ``splits/val.txt``; ``all``: every stem."""
    if split not in FOLDER_SPLITS:
        raise ValueError(f"split must be one of {FOLDER_SPLITS} for a folder dataset, got {split!r}")

    def read_list(path: Path) -> list[str]:
        names = [line.split("#")[0].strip() for line in path.read_text().splitlines()]
        names = [Path(n).stem if Path(n).suffix.lower() in FOLDER_IMAGE_SUFFIXES else n for n in names if n]
        unknown = [n for n in names if n not in set(stems)]
        if unknown:
            raise StereoDataError(f"{path}: {unknown[0]!r} is not a stem of {root / 'left'}"
                                  + (f" (and {len(unknown) - 1} more)" if len(unknown) > 1 else ""))
        if not names:
            raise StereoDataError(f"{path}: empty split list")
        return sorted(set(names))

    lists = root / "splits"
    if split == "all":
        return list(stems)
    if (lists / f"{split}.txt").is_file():
        return read_list(lists / f"{split}.txt")
    if split == "val":
        raise StereoDataError(f"{lists / 'val.txt'}: missing; list the held-out stems there (one per line), or "
                              "train with --eval-split none")
    held_out = set(read_list(lists / "val.txt")) if (lists / "val.txt").is_file() else set()
    return [s for s in stems if s not in held_out]


def load_folder(root: PathLike, split: str = "train", *, max_disp: Optional[float] = None, sparse: Optional[bool] = None,
                transform: Optional[SampleTransform] = None, verify: bool = True) -> datasets.Dataset:
    """Your own stereo pairs, matched by file stem::

        root/left/NAME.png         any image OpenCV reads (.png, .jpg, .bmp, .tif, .webp, ...)
        root/right/NAME.png
        root/disparity/NAME.pfm    or NAME.png (16-bit, value / 256, 0 = invalid), NAME.tif / NAME.tiff
                                   (float, read with cv2.IMREAD_UNCHANGED) or NAME.npy ([H, W] array)
        root/valid/NAME.png        optional validity masks (nonzero = valid)
        root/splits/train.txt      optional lists of stems (one per line) of the "train" / "val" splits
        root/splits/val.txt

    Args:
        root: the folder.
        split: ``"train"`` (``splits/train.txt`` if it exists, else every pair not in ``splits/val.txt``),
            ``"val"`` (``splits/val.txt``, required) or ``"all"``.
        max_disp: if set, ``valid`` also requires ``disparity < max_disp``.
        transform: optional per-sample transform (see :class:`StereoDecoder`).
        sparse: the ground truth is sparse (default: when any disparity is a PNG or masks are given).
        verify: check every file's size against its left image at load time (reads headers).

    Pairing is strict: a left image without a right one (or the reverse), a missing disparity, two files
    of one stem in a folder, a mask or disparity without a left image and size mismatches raise
    :class:`StereoDataError` naming the file.
    """
    root = Path(root)
    if not root.is_dir():
        raise StereoDataError(f"{root}: folder dataset root does not exist (expected left/, right/, disparity/)")
    dirs = {k: root / k for k in ("left", "right", "disparity", "valid")}
    for key in ("left", "right", "disparity"):
        if not dirs[key].is_dir():
            raise StereoDataError(f"{dirs[key]}: missing folder (a folder dataset holds left/, right/ and disparity/)")
    lefts = _stems(dirs["left"], FOLDER_IMAGE_SUFFIXES, "left image")
    if not lefts:
        raise StereoDataError(f"{dirs['left']}: no images ({', '.join(FOLDER_IMAGE_SUFFIXES)})")
    rights = _stems(dirs["right"], FOLDER_IMAGE_SUFFIXES, "right image")
    disps = _stems(dirs["disparity"], FOLDER_DISPARITY_SUFFIXES, "disparity")
    _unpaired(lefts, rights, dirs["right"], "right image")
    _unpaired(rights, lefts, dirs["left"], "left image")
    _unpaired(lefts, disps, dirs["disparity"], "disparity")
    _unpaired(disps, lefts, dirs["left"], "left image")
    masks: dict[str, Path] = {}
    if dirs["valid"].is_dir():
        masks = _stems(dirs["valid"], (".png",), "validity mask")
        _unpaired(lefts, masks, dirs["valid"], "validity mask")
        _unpaired(masks, lefts, dirs["left"], "left image")
    stems = _split_stems(root, split, sorted(lefts))
    rows: dict[str, list] = {"name": list(stems), "left": [str(lefts[s]) for s in stems],
                             "right": [str(rights[s]) for s in stems], "disparity": [str(disps[s]) for s in stems]}
    if masks:
        rows["valid_mask"] = [str(masks[s]) for s in stems]
    if verify:
        _verify_sizes(rows)
    if sparse is None:
        sparse = bool(masks) or any(p.lower().endswith(".png") for p in rows["disparity"])
    return _finish(rows, "folder", max_disp, sparse, transform, f"{root} (folder {split})")
