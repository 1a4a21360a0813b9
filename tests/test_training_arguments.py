"""The training settings in three groups, the model group derived from SGConfig (one default, one help text)."""

from __future__ import annotations

import dataclasses
import pickle
import typing
from pathlib import Path

import pytest
import yaml

from sg_stereo import SGConfig
from sg_stereo.commands.train import build_arg_parser, config_from_args
from sg_stereo.configuration_sg import config_fields
from sg_stereo.training.arguments import (
    GROUPS,
    MAX_DISP_NOTE,
    SG_CONFIG_FIELDS,
    DataArguments,
    ModelArguments,
    TrainingArguments,
    TrainingConfig,
)

REPO_ROOT = Path(__file__).resolve().parents[1]


def test_every_sgconfig_argument_is_a_model_argument_with_its_default_and_help():
    model_fields = {f.name: f for f in dataclasses.fields(ModelArguments)}
    config = SGConfig()
    for f in config_fields():
        arg = model_fields[f.name]
        text = arg.metadata["help"]
        if f.name == "max_disp":  # the one training default that differs: the range follows the data
            assert arg.default is None and text == f"{f.help} {MAX_DISP_NOTE}"
        else:
            assert arg.default == f.default, f.name
            assert text == f.help, f.name
        assert text.strip() and "`" not in text and ":func:" not in text
    # the docstring is the help: a changed sentence there is a changed flag help
    assert "IGEV's GRU iterations in training." == model_fields["train_iters"].metadata["help"]
    # config_fields() covers the whole signature, and the defaults are SGConfig's own
    assert set(SG_CONFIG_FIELDS) == set(typing.get_type_hints(SGConfig.__init__)) - {"kwargs", "return"}
    assert config.train_iters == model_fields["train_iters"].default and config.sigma == model_fields["sigma"].default


def test_no_option_is_declared_twice_and_groups_split_the_flat_options():
    names = [f.name for _, cls in GROUPS for f in dataclasses.fields(cls)]
    assert len(names) == len(set(names))
    assert "model_kwargs" not in names
    assert {"lr", "max_steps", "output_dir"} <= {f.name for f in dataclasses.fields(TrainingArguments)}
    assert {"dataset", "crop_size", "batch_size"} <= {f.name for f in dataclasses.fields(DataArguments)}
    assert {"backbone", "sigma", "init_from", "head_init_scale"} <= {f.name for f in dataclasses.fields(ModelArguments)}


def test_flat_and_grouped_construction_agree():
    flat = TrainingConfig(backbone="gwcnet-g", train_iters=8, crop_size=[64, 192], lr=2e-4)
    grouped = TrainingConfig(model=ModelArguments(backbone="gwcnet-g", train_iters=8),
                             data=DataArguments(crop_size=(64, 192)), training=TrainingArguments(lr=2e-4))
    assert flat == grouped
    assert flat.model.train_iters == flat.train_iters == 8 and flat.training.lr == 2e-4 and flat.crop_size == (64, 192)
    flat.sigma = 1.0  # flat writes land in their group
    assert flat.model.sigma == 1.0 and flat.sg_config().sigma == 1.0
    assert pickle.loads(pickle.dumps(flat)) == flat
    with pytest.raises(TypeError, match="unknown option.*'lrr'"):
        TrainingConfig(lrr=1)
    with pytest.raises(AttributeError, match="no option 'lrr'"):
        flat.lrr = 1
    with pytest.raises(TypeError, match="TrainingConfig.data must be a DataArguments"):
        TrainingConfig(data=TrainingArguments())


def test_every_sgconfig_field_is_a_flag_and_reaches_the_model_config(tmp_path):
    cfg = config_from_args(["--backbone", "igev", "--train-iters", "3", "--valid_iters", "4", "--no-igev-freeze-bn",
                            "--sg-target", "unbiased", "--head-weights", "1.0", "--laplace-b", "1.5",
                            "--max-valid-disp", "none", "--min-valid-disp", "0.5",
                            "--disparity-weight", "0.2", "--edge-weight", "3"])
    config = cfg.sg_config()
    assert (config.disparity_weight, config.edge_weight) == (0.2, 3.0)
    assert (config.train_iters, config.valid_iters, config.igev_freeze_bn, config.sg_target) == (3, 4, False, "unbiased")
    assert (config.head_weights, config.laplace_b, config.min_valid_disp) == ([1.0], 1.5, 0.5)
    assert config.max_valid_disp == float(config.max_disp)
    help_text = build_arg_parser().format_help()
    for title in ("model (SGConfig fields", "data:", "training:"):
        assert title in help_text


def test_older_model_kwargs_read_as_the_fields(tmp_path):
    """Presets and training_config.json files written before the grouping keep their meaning."""
    preset = tmp_path / "old.yaml"
    preset.write_text(yaml.safe_dump({"backbone": "igev", "model_kwargs": {"train_iters": 2, "valid_iters": 3}}))
    old = TrainingConfig.from_yaml(preset)
    assert old == TrainingConfig(backbone="igev", train_iters=2, valid_iters=3)
    assert config_from_args(["--model-kwargs", '{"sg_target": "unbiased"}']).sg_target == "unbiased"
    with pytest.raises(ValueError, match="model_kwargs names 'lr', which is not an SGConfig field"):
        TrainingConfig.from_dict({"model_kwargs": {"lr": 1}})


@pytest.mark.parametrize("preset", sorted((REPO_ROOT / "configs").glob("*.yaml")), ids=lambda p: p.stem)
def test_presets_keep_their_meaning(preset):
    """Every key of every preset is an option that reads back as the preset wrote it."""
    values = yaml.safe_load(preset.read_text())
    settings = TrainingConfig.from_yaml(preset).to_dict()
    for key, value in values.items():
        if key in ("checkpoint_every", "eval_every"):  # intervals are read as text: "200", "10ep"
            value = str(value)
        assert settings[key] == value, key


def test_crops_too_small_for_the_backbone_are_refused_before_training():
    # PSMNet pools 64x64 windows of the 1/4-resolution features: crops below 256 cannot run it at all
    with pytest.raises(ValueError, match=r"crop_size \(64, 128\) is too small for psmnet.*at least 256"):
        TrainingConfig(backbone="psmnet", max_disp=64, crop_size=[64, 128]).validate()
    # at 256x256 that branch keeps one value per channel: batch norm needs a second sample or a wider crop
    with pytest.raises(ValueError, match="batch_size 1 .* one value per channel"):
        TrainingConfig(backbone="psmnet", max_disp=64, crop_size=[256, 256], batch_size=1).validate()
    for ok in (dict(crop_size=[256, 256], batch_size=2), dict(crop_size=[256, 512], batch_size=1)):
        TrainingConfig(backbone="psmnet", max_disp=64, **ok).validate()
    TrainingConfig(backbone="gwcnet-g", max_disp=64, crop_size=[64, 128], batch_size=1).validate()
