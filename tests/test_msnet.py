"""MobileStereoNet-2D / -3D backbones: official structure, counts, conversion, SG training, round trips
(outputs against the official networks: test_fidelity.py)."""

from __future__ import annotations

import pytest
import torch
from transformers import AutoModel

from sg_stereo import SGConfig, SGStereoModel, count_parameters
from sg_stereo.backbones.mobilenet import FeatureExtraction, MobileV1_Residual, MobileV2_Residual, MobileV2_Residual_3D
from sg_stereo.convert import from_official

from helpers import reference_keys, reference_state_dict

NAMES = ("msnet2d", "msnet3d")
COUNTS = {"msnet2d": (2_352_706, 2_228_002), "msnet3d": (1_855_608, 1_769_880)}


pytestmark = pytest.mark.usefixtures("single_thread")


@pytest.fixture(scope="module", params=NAMES)
def official(request):
    """(name, official-configured model with the reference weights)."""
    name = request.param
    return name, from_official(name, reference_state_dict(name))


# ------------------------------------------------------------------------------ official network


def test_parameter_counts(official):
    name, model = official
    total, inference = COUNTS[name]
    assert count_parameters(model) == total
    assert count_parameters(model, inference_only=True) == inference
    assert model.num_inference_parameters() == inference


def test_state_dict_keys_and_shapes_are_official(official):
    name, model = official
    keys = reference_keys(name)
    own = model.backbone.state_dict()
    assert list(own) == list(keys)
    for k, spec in keys.items():
        assert list(own[k].shape) == spec["shape"], k


def test_official_checkpoint_file_converts(official, tmp_path):
    name, _ = official
    ref = reference_state_dict(name)
    path = tmp_path / f"{name}_best.ckpt"
    torch.save({"epoch": 7, "model": {"module." + k: v for k, v in ref.items()}, "optimizer": {"state": {}}}, path)
    model = from_official(name, path)
    own = model.backbone.state_dict()
    assert set(own) == set(ref)
    assert all(torch.equal(own[k], ref[k]) for k in ref)


def test_missing_key_is_refused(official):
    name, _ = official
    ref = reference_state_dict(name)
    dropped = "encoder_decoder2.conv5.0.weight"
    del ref[dropped]
    with pytest.raises(ValueError, match=dropped.replace(".", r"\.")):
        from_official(name, ref)


def test_official_weights_in_sg_mode():
    """MSNet3D's weights do not depend on the bin count; MSNet2D's aggregation channels are the bins."""
    sg = {"d_ext": 16, "interpolation": "bilinear", "loss": "sg"}
    model = from_official("msnet3d", reference_state_dict("msnet3d"), **sg).eval()
    x = torch.randn(1, 3, 64, 128)
    with torch.no_grad():
        out = model(x, x)
    assert out.probability.shape == (1, 56, 64, 128)
    with pytest.raises(ValueError, match="dres0.0.conv.0.weight"):
        from_official("msnet2d", reference_state_dict("msnet2d"), **sg)


# ------------------------------------------------------------------------------------ blocks


def test_3d_inverted_residual_never_adds_identity():
    block = MobileV2_Residual_3D(8, 8, 1, 2).eval()
    x = torch.randn(1, 8, 4, 4, 4)
    with torch.no_grad():
        assert torch.equal(block(x), block.conv(x))
    block2d = MobileV2_Residual(8, 8, 1, 2).eval()
    x2 = torch.randn(1, 8, 4, 4)
    with torch.no_grad():
        assert torch.equal(block2d(x2), x2 + block2d.conv(x2))


def test_block_layouts():
    assert list(MobileV1_Residual(32, 64, 2, 1, 1).state_dict())[0].startswith("downsample.0.")
    assert MobileV1_Residual(32, 32, 1, 1, 1).downsample is None
    assert [k.split(".")[1] for k in FeatureExtraction(True).state_dict() if k.endswith("conv.0.weight") and k.startswith("firstconv")] == ["0", "2", "4"]
    assert [k.split(".")[1] for k in FeatureExtraction(False).state_dict() if k.endswith("conv.0.weight") and k.startswith("firstconv")] == ["0", "1", "2"]
    f = FeatureExtraction(False).eval()
    with torch.no_grad():
        assert f(torch.randn(1, 3, 32, 64)).shape == (1, 320, 8, 16)


# ------------------------------------------------------------------------------------ SG mode


def _synthetic_pair(batch=1, h=64, w=128, disp=8):
    g = torch.Generator().manual_seed(1)
    scene = torch.randn(batch, 3, h, w + disp, generator=g)
    left, right = scene[..., disp:], scene[..., :w]  # left column x meets right column x - disp
    return left.contiguous(), right.contiguous(), torch.full((batch, h, w), float(disp))


@pytest.mark.parametrize("name", ["msnet2d", pytest.param("msnet3d", marks=pytest.mark.slow)])
def test_sg_mode_trains(name):
    torch.manual_seed(0)
    config = SGConfig(backbone=name)  # SG defaults: d_ext 16, bilinear, loss sg
    assert config.num_bins == 56
    model = SGStereoModel(config).train()
    left, right, gt = _synthetic_pair()
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    losses = []
    for _ in range(4):
        out = model(left, right, disparity=gt)
        assert torch.isfinite(out.loss)
        assert len(out.head_probabilities) == 4
        for p in out.head_probabilities:
            assert p.shape == (1, 56, 64, 128)
            torch.testing.assert_close(p.sum(dim=1), torch.ones(1, 64, 128))
        opt.zero_grad()
        out.loss.backward()
        opt.step()
        losses.append(out.loss.item())
    assert losses[-1] < losses[0], losses
    model.eval()
    with torch.no_grad():
        out = model(left, right)
    assert out.disparity.shape == (1, 64, 128)
    assert torch.isfinite(out.disparity).all()
    assert len(out.head_disparities) == 1


@pytest.mark.parametrize("name", NAMES)
def test_official_init(name):
    backbone = SGStereoModel(SGConfig(backbone=name)).backbone
    for m in backbone.modules():
        if isinstance(m, (torch.nn.BatchNorm2d, torch.nn.BatchNorm3d)):
            assert torch.all(m.weight == 1)
            assert torch.all(m.bias == 0)
    conv = backbone.feature_extraction.layer3[1].conv1[3]  # 1x1 128 -> 128
    assert abs(conv.weight.std().item() - (2.0 / 128) ** 0.5) < 0.01


@pytest.mark.parametrize("name", NAMES)
def test_save_and_load_round_trip(name, tmp_path):
    torch.manual_seed(0)
    model = SGStereoModel(SGConfig(backbone=name)).eval()
    left, right, _ = _synthetic_pair()
    with torch.no_grad():
        ref = model(left, right)
    model.save_pretrained(tmp_path)
    for cls in (SGStereoModel, AutoModel):
        loaded = cls.from_pretrained(tmp_path).eval()
        assert isinstance(loaded, SGStereoModel)
        assert type(loaded) is type(model)  # the backbone's own model class
        assert loaded.config.backbone == name
        with torch.no_grad():
            out = loaded(left, right)
        assert torch.equal(out.disparity, ref.disparity)
        assert torch.equal(out.probability, ref.probability)
