"""KITTI 2012 and 2015 (training and testing folders, the GwcNet validation ids): :func:`load_kitti`."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Iterable, Optional

import datasets

from ..formats import StereoDataError
from .decoder import PathLike, SampleTransform, _finish, _verify_sizes

#: GwcNet / MobileStereoNet-style ``kitti15_val`` (20 ids); ``kitti15_train`` is the other 180.
KITTI2015_VAL_IDS: tuple[int, ...] = (
    1, 6, 26, 38, 43, 49, 67, 81, 89, 109, 122, 129, 132, 141, 152, 159, 171, 179, 184, 187,
)
#: GwcNet ``kitti12_val``: 000180-000193; ``kitti12_train`` is 000000-000179.
KITTI2012_VAL_IDS: tuple[int, ...] = tuple(range(180, 194))

_KITTI_FOLDERS = {
    2015: {"left": "image_2", "right": "image_3", "occ": "disp_occ_0", "noc": "disp_noc_0", "obj": "obj_map"},
    2012: {"left": "colored_0", "right": "colored_1", "occ": "disp_occ", "noc": "disp_noc", "obj": None},
}
_KITTI_NAME = re.compile(r"^(\d{6})_10\.png$")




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


