"""SceneFlow (FlyingThings3D, Monkaa, Driving) and the synthetic sets written in its layout: :func:`load_sceneflow`."""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Optional, Sequence

import datasets

from ..formats import StereoDataError
from .decoder import PathLike, SampleTransform, _finish, _verify_sizes

logger = logging.getLogger(__name__)

#: subset key -> (folder name under the root, depth of the ``left`` folders below
#: ``frames_<pass>`` (after ``TRAIN|TEST`` for FlyingThings3D)).
SCENEFLOW_SUBSETS: dict[str, tuple[str, int]] = {
    "flyingthings3d": ("FlyingThings3D", 2),  # TRAIN|TEST/{A,B,C}/<seq>/left
    "monkaa": ("Monkaa", 1),  # <scene>/left
    "driving": ("Driving", 3),  # {15mm,35mm}_focallength/scene_*/{fast,slow}/left
}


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


