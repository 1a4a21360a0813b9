"""Your own folders (left/, right/, disparity/, optional valid/ and splits/): :func:`load_folder`."""

from __future__ import annotations

from pathlib import Path
from typing import Optional, Sequence

import datasets

from ..formats import StereoDataError
from .decoder import (FOLDER_DISPARITY_SUFFIXES, FOLDER_IMAGE_SUFFIXES, FOLDER_SPLITS, PathLike, SampleTransform,
                      _finish, _verify_sizes)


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


def folder_is_labelled(root: PathLike) -> bool:
    """Whether a folder dataset has ground truth (a ``disparity/`` folder)."""
    return (Path(root) / "disparity").is_dir()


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

    Without ``disparity/`` the set is *unlabeled*: its samples hold only the images (and ``name``), for
    fine-tuning without ground truth (:mod:`sg_stereo.self_supervised`; ``sg-stereo train`` switches to it).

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
    for key in ("left", "right"):
        if not dirs[key].is_dir():
            raise StereoDataError(f"{dirs[key]}: missing folder (a folder dataset holds left/, right/ and, with "
                                  "ground truth, disparity/)")
    labelled = dirs["disparity"].is_dir()
    lefts = _stems(dirs["left"], FOLDER_IMAGE_SUFFIXES, "left image")
    if not lefts:
        raise StereoDataError(f"{dirs['left']}: no images ({', '.join(FOLDER_IMAGE_SUFFIXES)})")
    rights = _stems(dirs["right"], FOLDER_IMAGE_SUFFIXES, "right image")
    _unpaired(lefts, rights, dirs["right"], "right image")
    _unpaired(rights, lefts, dirs["left"], "left image")
    disps: dict[str, Path] = {}
    if labelled:
        disps = _stems(dirs["disparity"], FOLDER_DISPARITY_SUFFIXES, "disparity")
        _unpaired(lefts, disps, dirs["disparity"], "disparity")
        _unpaired(disps, lefts, dirs["left"], "left image")
    masks: dict[str, Path] = {}
    if labelled and dirs["valid"].is_dir():
        masks = _stems(dirs["valid"], (".png",), "validity mask")
        _unpaired(lefts, masks, dirs["valid"], "validity mask")
        _unpaired(masks, lefts, dirs["left"], "left image")
    stems = _split_stems(root, split, sorted(lefts))
    rows: dict[str, list] = {"name": list(stems), "left": [str(lefts[s]) for s in stems],
                             "right": [str(rights[s]) for s in stems]}
    if labelled:
        rows["disparity"] = [str(disps[s]) for s in stems]
    if masks:
        rows["valid_mask"] = [str(masks[s]) for s in stems]
    if verify:
        _verify_sizes(rows)
    if sparse is None:
        sparse = bool(masks) or any(p.lower().endswith(".png") for p in rows.get("disparity", []))
    return _finish(rows, "folder", max_disp, sparse, transform, f"{root} (folder {split})")
