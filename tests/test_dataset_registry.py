"""The dataset registry (sg_stereo/data/registry.py): one spec per dataset, read by the loaders, the evaluation,
the training and the model card."""

from __future__ import annotations

import pytest

from sg_stereo.data import DATASET_NAMES
from sg_stereo.data.registry import DATASET_SPECS, dataset_names, get_dataset_spec
from sg_stereo.evaluation import DEFAULT_SPLITS, EVAL_DATASETS, SCENEFLOW_FORMAT, canonical_dataset, evaluation_max_disp
from sg_stereo.model_card import render_model_card
from sg_stereo import SGConfig
from sg_stereo.training import DATASETS as TRAINING_DATASETS
from sg_stereo.training import TrainingConfig


def test_every_reader_takes_the_registry_names():
    names = tuple(DATASET_SPECS)
    assert names == ("synthetic", "sceneflow", "kitti2012", "kitti2015", "kitti-mix", "middlebury", "folder")
    assert DATASET_NAMES == EVAL_DATASETS == dataset_names() == names
    assert TRAINING_DATASETS == dataset_names(trainable=True) == tuple(n for n in names if n != "middlebury")
    assert SCENEFLOW_FORMAT == ("synthetic", "sceneflow")
    assert DEFAULT_SPLITS == {"synthetic": "test", "sceneflow": "test", "kitti2012": "val", "kitti2015": "val",
                              "kitti-mix": "val", "middlebury": "train", "folder": "val"}
    for spec in DATASET_SPECS.values():
        assert spec.eval_split in spec.splits, spec.name


@pytest.mark.parametrize("spelling, name", [("KITTI_2015", "kitti2015"), ("kitti15", "kitti2015"), ("kitti12", "kitti2012"),
                                            ("kitti", "kitti-mix"), ("Kitti_Mix", "kitti-mix"), ("SceneFlow", "sceneflow")])
def test_spellings(spelling, name):
    assert get_dataset_spec(spelling).name == canonical_dataset(spelling) == name


def test_unknown_names_are_one_clear_error():
    with pytest.raises(ValueError, match=r"unknown dataset 'nope'; expected one of \('synthetic'"):
        get_dataset_spec("nope")
    assert evaluation_max_disp("nope", 192) is None  # a dataset of the caller's own: no upper bound


def test_the_specs_drive_the_masking_rule_training_and_card():
    assert evaluation_max_disp("synthetic", 96) == 96 and evaluation_max_disp("kitti2015", 96) is None
    assert [get_dataset_spec(n).sparse for n in ("kitti2012", "kitti-mix", "sceneflow", "folder")] == [True, True, False, None]
    assert TrainingConfig(dataset="synthetic", synthetic_max_disp=64).resolved_max_disp == 64  # the generated set
    assert TrainingConfig(dataset="kitti2015", data_root="x").resolved_max_disp == 192
    with pytest.raises(ValueError, match="data_root is required"):
        TrainingConfig(dataset="kitti2015").validate()
    card = str(render_model_card(SGConfig(backbone="msnet2d"), model_name="m", dataset="kitti2015", eval_split="val",
                                 metrics={"epe": 1.0, "d1": 2.0}))
    assert "kitti-2015" in card and "KITTI 2015 stereo" in card
