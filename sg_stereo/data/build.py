"""``build_dataset``: one entry point from a dataset name to a decoded :class:`datasets.Dataset`."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Optional, Sequence, Union

import datasets

from .formats import StereoDataError
from .registry import dataset_names, get_dataset_spec
from .loaders import (
    SampleTransform,
    StereoDecoder,
    load_folder,
    load_kitti,
    load_middlebury,
    load_sceneflow,
)

PathLike = Union[str, os.PathLike]

__all__ = ["DATASET_NAMES", "build_dataset"]

#: The names :func:`build_dataset` takes (the dataset registry's, :mod:`sg_stereo.data.registry`).
DATASET_NAMES = dataset_names()

_KITTI_DIRS = {
    2012: ("kitti2012", "KITTI2012", "2012", "kitti_2012", "KITTI_2012", "data_stereo_flow"),
    2015: ("kitti2015", "KITTI2015", "2015", "kitti_2015", "KITTI_2015", "data_scene_flow"),
}


def _kitti_mix_roots(root: Union[PathLike, Sequence[PathLike]]) -> tuple[Path, Path]:
    if isinstance(root, (list, tuple)):
        if len(root) != 2:
            raise ValueError("kitti-mix: root must be one folder or a pair (kitti2012_root, kitti2015_root)")
        return Path(root[0]), Path(root[1])
    base = Path(root)
    found = []
    for year in (2012, 2015):
        cand = next((base / n for n in _KITTI_DIRS[year] if (base / n / "training").is_dir()), None)
        if cand is None:
            raise StereoDataError(
                f"{base}: expected a KITTI {year} folder with training/ inside, one of {list(_KITTI_DIRS[year])}"
            )
        found.append(cand)
    return found[0], found[1]


def build_dataset(
    name: str,
    root: Union[PathLike, Sequence[PathLike]],
    split: str = "train",
    transform: Optional[SampleTransform] = None,
    max_disp: Optional[float] = 192,
    **kwargs: Any,
) -> datasets.Dataset:
    """Build a decoded stereo dataset by name.

    Args:
        name: ``"synthetic"`` (a folder written by :func:`generate_synthetic_sceneflow`, read with
            ``load_sceneflow``), ``"sceneflow"``, ``"kitti2012"``, ``"kitti2015"``, ``"kitti-mix"``
            (2012 + 2015 concatenated, 2012 first; ``root`` is a pair of roots or a folder holding
            ``kitti2012``/``kitti2015``-like subfolders; ``obj_map`` is dropped), ``"middlebury"`` or
            ``"folder"`` (your own ``left/``, ``right/``, ``disparity/`` folders, see :func:`load_folder`).
        root: the dataset root.
        split: SceneFlow/synthetic ``"train"`` or ``"test"`` (``"val"`` is an alias of ``"test"``);
            KITTI ``"train"``, ``"val"``, ``"trainval"``, ``"test"``; Middlebury ``"train"``/``"test"``;
            folder ``"train"``, ``"val"``, ``"all"``.
        transform: per-sample transform, e.g. a :class:`StereoTransform` (its ``sparse`` is set for
            KITTI) or :class:`EvalTransform`; None yields uint8 images.
        max_disp: SceneFlow/synthetic/folder: ``valid`` requires ``disparity < max_disp``. For KITTI and
            Middlebury the dataset's own mask is used unless ``max_disp`` is passed in ``kwargs``
            as ``kitti_max_disp`` / ``middlebury_max_disp``.
        **kwargs: passed to the loader (e.g. ``pass_``, ``subsets``, ``list_file``, ``mask``,
            ``val_ids``, ``verify``).

    Returns:
        The dataset (see :mod:`sg_stereo.data.loaders` for the sample layout).
    """
    spec = get_dataset_spec(name)  # ValueError naming the datasets for an unknown name
    if spec.layout == "sceneflow":
        sf_split = "test" if split == "val" else split
        if spec.generated:
            kwargs.setdefault("subsets", ("flyingthings3d",))
        return load_sceneflow(root, sf_split, max_disp=max_disp, transform=transform, **kwargs)
    if spec.layout == "kitti":
        kmax = kwargs.pop("kitti_max_disp", None)
        return load_kitti(root, spec.year, split, max_disp=kmax, transform=transform, **kwargs)
    if spec.layout == "kitti-mix":
        r12, r15 = _kitti_mix_roots(root)
        kmax = kwargs.pop("kitti_max_disp", None)
        parts = [load_kitti(r, y, split, max_disp=kmax, **kwargs) for r, y in ((r12, 2012), (r15, 2015))]
        common = [c for c in parts[0].column_names if all(c in p.column_names for p in parts)]
        raw = [p.with_format(None).select_columns(common) for p in parts]
        mixed = datasets.concatenate_datasets(raw)
        return mixed.with_transform(StereoDecoder("kitti", kmax, True, transform))
    if spec.layout == "middlebury":
        mmax = kwargs.pop("middlebury_max_disp", None)
        return load_middlebury(root, split, max_disp=mmax, transform=transform, **kwargs)
    if spec.layout == "folder":
        return load_folder(root, split, max_disp=max_disp, transform=transform, **kwargs)
    raise ValueError(f"dataset {spec.name!r}: no loader for layout {spec.layout!r}")  # pragma: no cover
