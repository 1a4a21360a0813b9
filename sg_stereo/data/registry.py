"""The dataset registry: one :class:`DatasetSpec` per dataset the package reads, and every fact about it.

The loaders (:func:`sg_stereo.data.build_dataset`), the evaluation (default split, the masking rule), the
training (which sets it can train on, sparse ground truth, the generated synthetic set) and the model card
(the model-index dataset type and name) all read these specs; no other module tests dataset names.

The masking rule of :mod:`sg_stereo.evaluation` in spec terms: a dataset with ``bounded=True`` (the
SceneFlow-format sets) is scored on ``0 < gt < max_disp`` with ``max_disp`` the model's range by default;
the others on every pixel with ground truth, as their benchmarks are.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping, Optional

__all__ = ["DATASET_SPECS", "DatasetSpec", "dataset_names", "get_dataset_spec"]


@dataclass(frozen=True)
class DatasetSpec:
    """The facts of one dataset.

    Args:
        name: the name of ``--dataset`` and of :func:`~sg_stereo.data.build_dataset`.
        title: the name people know it by (the model card's dataset name).
        card_type: the model-index dataset type of the model card.
        layout: which loader reads it: ``"sceneflow"`` (:func:`~sg_stereo.data.load_sceneflow`), ``"kitti"``,
            ``"kitti-mix"`` (both KITTI sets concatenated), ``"middlebury"`` or ``"folder"``.
        splits: the splits its loader accepts.
        eval_split: the split scored by default (the held-out split of a training run).
        bounded: the masks also require ``gt < max_disp`` (the SceneFlow protocol).
        sparse: sparse ground truth (KITTI's LiDAR); ``None``: detected from the files (your folders).
        trainable: a training run may use it (Middlebury is an evaluation set only).
        generated: written by the package itself (the synthetic set a training run generates once).
        eval_options: loader options of the evaluation (KITTI: ``mask="occ"``, the ``all`` mask).
        multi_root: its root may be two folders, ``"ROOT2012,ROOT2015"``.
        year: the KITTI benchmark year (2012 or 2015) of a ``"kitti"`` layout.
        aliases: other spellings accepted for ``name`` (``_``/``-`` and case never matter).
    """

    name: str
    title: str
    card_type: str
    layout: str
    splits: tuple[str, ...]
    eval_split: str
    bounded: bool = False
    sparse: Optional[bool] = False
    trainable: bool = True
    generated: bool = False
    eval_options: Mapping[str, Any] = field(default_factory=dict, hash=False)
    multi_root: bool = False
    year: Optional[int] = None
    aliases: tuple[str, ...] = ()


_KITTI_SPLITS = ("train", "val", "trainval", "test")

#: name -> spec, in the order the package lists them.
DATASET_SPECS: dict[str, DatasetSpec] = {spec.name: spec for spec in (
    DatasetSpec("synthetic", "synthetic SceneFlow-format scenes (sg_stereo.data.synthetic)", "synthetic-sceneflow",
                "sceneflow", ("train", "test"), "test", bounded=True, generated=True),
    DatasetSpec("sceneflow", "SceneFlow (FlyingThings3D, Monkaa, Driving)", "sceneflow", "sceneflow", ("train", "test"),
                "test", bounded=True),
    DatasetSpec("kitti2012", "KITTI 2012 stereo", "kitti-2012", "kitti", _KITTI_SPLITS, "val", sparse=True,
                eval_options={"mask": "occ"}, year=2012, aliases=("kitti12",)),
    DatasetSpec("kitti2015", "KITTI 2015 stereo", "kitti-2015", "kitti", _KITTI_SPLITS, "val", sparse=True,
                eval_options={"mask": "occ"}, year=2015, aliases=("kitti15",)),
    DatasetSpec("kitti-mix", "KITTI 2012 + 2015 stereo", "kitti-2012-2015", "kitti-mix", _KITTI_SPLITS, "val",
                sparse=True, eval_options={"mask": "occ"}, multi_root=True, aliases=("kitti",)),
    DatasetSpec("middlebury", "Middlebury 2014 stereo (MiddEval3)", "middlebury-2014", "middlebury", ("train", "test"),
                "train", trainable=False),
    DatasetSpec("folder", "your own left/right/disparity folders (sg_stereo.data.load_folder)", "custom-folder",
                "folder", ("train", "val", "all"), "val", sparse=None),
)}


def _key(name: str) -> str:
    return str(name).lower().replace("_", "").replace("-", "")


_LOOKUP = {_key(alias): spec for spec in DATASET_SPECS.values() for alias in (spec.name, *spec.aliases)}


def dataset_names(trainable: Optional[bool] = None) -> tuple[str, ...]:
    """The dataset names (only those a training run may use with ``trainable=True``)."""
    return tuple(n for n, s in DATASET_SPECS.items() if trainable is None or s.trainable == trainable)


def get_dataset_spec(name: str) -> DatasetSpec:
    """The spec of ``name`` (``"KITTI_2015"``, ``"kitti15"`` and ``"kitti2015"`` are one); ``ValueError``
    listing the names otherwise."""
    spec = _LOOKUP.get(_key(name))
    if spec is None:
        raise ValueError(f"unknown dataset {name!r}; expected one of {dataset_names()}")
    return spec
