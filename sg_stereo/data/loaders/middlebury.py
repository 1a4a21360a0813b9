"""Middlebury (MiddEval3 at F/H/Q resolution, and the 2014 scenes): :func:`load_middlebury`."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Optional

import datasets

from ..formats import StereoDataError
from .decoder import PathLike, SampleTransform, _finish, _verify_sizes

logger = logging.getLogger(__name__)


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


