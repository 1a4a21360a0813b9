"""The backbone registry: every fact about a backbone lives in its spec (sg_stereo/backbone_specs.py), which
its model class carries, and a sixth backbone is one file (here: one class in this test) that registers itself."""

from __future__ import annotations


import numpy as np
import pytest
import torch
from torch import nn
from transformers import AutoModel

from sg_stereo import SGConfig, SGStereoModel, count_parameters, predict
from sg_stereo.backbones import BackboneOutput, backbone_names, get_backbone_class, register_backbone
from sg_stereo.backbones import _REGISTRY
from sg_stereo.data.transforms import normalization_for_backbone
from sg_stereo.model_card import render_model_card
from sg_stereo.ops import gwc_volume

BUILTIN = {"psmnet", "gwcnet-g", "msnet2d", "msnet3d", "igev"}


def test_builtin_backbones_are_registered_with_their_facts():
    assert BUILTIN <= set(backbone_names())
    facts = {n: get_backbone_class(n) for n in BUILTIN}
    assert facts["psmnet"].min_input_size == 256
    assert facts["igev"].input_multiple == 32
    assert facts["igev"].normalization == "0-255"
    assert facts["msnet2d"].bin_multiple == 1
    assert facts["igev"].bin_multiple == 8
    assert facts["gwcnet-g"].official_head_weights == (0.5, 0.5, 0.7, 1.0)
    assert facts["psmnet"].official_head_weights == (0.5, 0.7, 1.0)
    for name, cls in facts.items():
        assert cls.backbone_name == name
        assert issubclass(cls, SGStereoModel)
        assert cls.title
        config = SGConfig(backbone=name)
        assert config.input_multiple == cls.input_multiple
        assert config.min_input_size == cls.min_input_size
        assert config.normalization == cls.normalization == normalization_for_backbone(name)
        assert config.head_weights == list(cls.official_head_weights)


def test_the_common_base_builds_and_loads_the_backbone_class(tmp_path):
    model = SGStereoModel(SGConfig(backbone="gwcnet-g", max_disp=32))
    assert type(model).__name__ == "GwcNetGModel"
    assert isinstance(model, SGStereoModel)
    assert list(model.state_dict())[0].startswith("backbone.")
    model.save_pretrained(tmp_path)
    for loader in (SGStereoModel, AutoModel, get_backbone_class("gwcnet-g")):
        assert type(loader.from_pretrained(tmp_path)) is type(model)
    with pytest.raises(ValueError, match="'gwcnet-g' model; it cannot be loaded as 'psmnet'"):
        get_backbone_class("psmnet").from_pretrained(tmp_path)
    with pytest.raises(ValueError, match="config.backbone is 'psmnet'"):
        get_backbone_class("gwcnet-g")(SGConfig(backbone="psmnet"))


def test_unknown_backbone_is_a_config_error():
    with pytest.raises(ValueError, match=r"SGConfig.backbone must be one of \[.*'psmnet'"):
        SGConfig(backbone="nosuch")
    with pytest.raises(ValueError, match="unknown backbone 'nosuch'"):
        get_backbone_class("nosuch")


# ------------------------------------------------------------------------------ a sixth backbone
#
# What a new backbone needs: a network (``nn.Module`` returning a BackboneOutput) and a model class that
# declares its facts and registers itself. Nothing else in the package changes.


class TinyNet(nn.Module):
    """A correlation volume of 1x1-projected 1/4-resolution features, aggregated by one 3D conv."""

    def __init__(self, config: SGConfig) -> None:
        super().__init__()
        self.num_bins, self.shift0 = config.num_bins, config.shift0
        self.features = nn.Sequential(nn.Conv2d(3, 8, 4, stride=4), nn.ReLU())
        self.aggregate = nn.Conv3d(2, 1, 3, padding=1)

    def init_weights(self, module: nn.Module) -> None:
        if isinstance(module, nn.Conv3d):
            nn.init.normal_(module.weight, std=0.01)

    def forward(self, left: torch.Tensor, right: torch.Tensor) -> BackboneOutput:
        volume = gwc_volume(self.features(left), self.features(right), self.num_bins, 2, self.shift0)  # [B, 2, N, h, w]
        logits = self.aggregate(volume).squeeze(1)  # [B, N, h, w]
        return BackboneOutput(logits=(logits,))


@pytest.fixture
def tiny_backbone():
    @register_backbone
    class TinyModel(SGStereoModel):
        backbone_name = "tiny-test"
        title = "Tiny test network"
        official_head_weights = (1.0,)
        input_multiple = 8
        min_input_size = 16
        network_class = TinyNet

    yield TinyModel
    from sg_stereo.backbone_specs import BACKBONE_SPECS

    _REGISTRY.pop("tiny-test")
    BACKBONE_SPECS.pop("tiny-test")


def test_a_sixth_backbone_is_one_class(tiny_backbone, tmp_path):
    config = SGConfig(backbone="tiny-test", max_disp=32, d_ext=0)
    model = SGStereoModel(config)
    assert type(model) is tiny_backbone
    assert model.backbone.aggregate.weight.std().item() < 0.02  # its own init ran through _init_weights
    assert count_parameters(model) == 3 * 8 * 16 + 8 + 2 * 27 + 1
    # training: the shared regression and SG loss
    left, right = torch.randn(2, 3, 32, 48), torch.randn(2, 3, 32, 48)
    out = model.train()(left, right, disparity=torch.full((2, 32, 48), 10.0))
    assert out.probability.shape == (2, 8, 32, 48)
    assert torch.isfinite(out.loss)
    out.loss.backward()
    # inference through the predictor: its multiple (8) and minimum size (16) drive the padding
    rng = np.random.default_rng(0)
    image = rng.integers(0, 255, (13, 21, 3), dtype=np.uint8)
    result = predict(image, image, model=model.eval())
    assert result.disparity.shape == (13, 21)
    # save, load, card
    model.save_pretrained(tmp_path)
    assert type(SGStereoModel.from_pretrained(tmp_path)) is tiny_backbone
    assert "Tiny test network" in str(render_model_card(config, model_name="tiny"))
    with pytest.raises(ValueError, match="already registered"):
        register_backbone(type("Other", (SGStereoModel,), {"backbone_name": "tiny-test"}))


TINY_FILE = '''
from torch import nn

from sg_stereo.backbones import BackboneOutput, register_backbone
from sg_stereo.modeling_sg import SGStereoModel


class FileNet(nn.Module):
    def __init__(self, config):
        super().__init__()
        self.head = nn.Conv2d(3, config.num_bins, 4, stride=4)

    def forward(self, left, right):
        return BackboneOutput(logits=(self.head(left - right),))


@register_backbone
class FileModel(SGStereoModel):
    backbone_name = "tiny-file"
    title = "A backbone file with no spec"
    official_head_weights = (1.0,)
    input_multiple = 8
    network_class = FileNet
'''


def test_a_backbone_file_without_a_spec_is_found_by_the_config(tmp_path, monkeypatch):
    """The README's recipe: one new file in sg_stereo/backbones/ whose model class declares the facts. A
    config of that name finds it (the discovery runs for a name without a spec) and reads its facts."""
    import sys

    import sg_stereo.backbones as backbones
    from sg_stereo.backbone_specs import BACKBONE_SPECS

    (tmp_path / "tiny_file_backbone.py").write_text(TINY_FILE)
    monkeypatch.setattr(backbones, "__path__", [*backbones.__path__, str(tmp_path)])
    monkeypatch.setattr(backbones, "_DISCOVERED", False)
    try:
        config = SGConfig(backbone="tiny-file", max_disp=32, d_ext=0)
        assert config.input_multiple == 8 and config.head_weights == [1.0]
        assert type(SGStereoModel(config)).__name__ == "FileModel"
    finally:
        _REGISTRY.pop("tiny-file", None)
        BACKBONE_SPECS.pop("tiny-file", None)
        sys.modules.pop("sg_stereo.backbones.tiny_file_backbone", None)
    with pytest.raises(ValueError, match="SGConfig.backbone must be one of"):
        SGConfig(backbone="tiny-file")  # discovered once per process; gone with its spec


def test_an_independent_heads_subclass_without_a_spec_inherits_the_head_facts():
    from sg_stereo.backbone_specs import BACKBONE_SPECS
    from sg_stereo.backbones.layers import IndependentHeadsModel

    try:
        cls = register_backbone(type("FourHeads", (IndependentHeadsModel,), {"backbone_name": "four-heads-test"}))
        assert BACKBONE_SPECS["four-heads-test"].official_head_weights == (0.5, 0.5, 0.7, 1.0)
        assert cls.training_only_modules == ("classif0", "classif1", "classif2")
    finally:
        _REGISTRY.pop("four-heads-test", None)
        BACKBONE_SPECS.pop("four-heads-test", None)
