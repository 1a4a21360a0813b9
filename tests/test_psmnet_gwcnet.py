"""PSMNet and GwcNet-g: official structure, trainable with SG, loadable and convertible (outputs: test_fidelity.py)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import torch
from transformers import AutoModel

from helpers import REPO_ROOT, reference_keys, reference_state_dict
from sg_stereo import SGConfig, SGStereoModel, count_parameters
from sg_stereo.convert import from_official

CASES = {"psmnet": "psmnet", "gwcnet-g": "gwcnet_g"}


def test_parameter_counts():
    psm = SGStereoModel(SGConfig(backbone="psmnet"))
    gwc = SGStereoModel(SGConfig(backbone="gwcnet-g"))
    assert count_parameters(psm) == 5_224_768
    assert count_parameters(psm, inference_only=True) == 5_224_768
    assert count_parameters(gwc) == 6_518_560
    assert count_parameters(gwc, inference_only=True) == gwc.num_inference_parameters() == 6_432_832


@pytest.mark.parametrize("name", list(CASES))
def test_state_dict_keys_and_shapes_are_official(name):
    model = SGStereoModel(SGConfig(backbone=name, d_ext=0, interpolation="trilinear"))
    own = {k[len("backbone."):]: tuple(v.shape) for k, v in model.state_dict().items()}
    ref = {k: tuple(v["shape"]) for k, v in reference_keys(CASES[name]).items()}
    assert list(own) == list(ref)
    assert own == ref
    # SG configurations have the same weights (the range only changes the volume size)
    sg = SGStereoModel(SGConfig(backbone=name))
    assert {k: tuple(v.shape) for k, v in sg.state_dict().items()} == {f"backbone.{k}": v for k, v in ref.items()}


def synthetic_pair(h: int, w: int, disp: int, seed: int = 0):
    """A textured pair with a constant disparity: right(x) = left(x + disp)."""
    rng = np.random.default_rng(seed)
    wide = rng.standard_normal((3, h, w + disp)).astype(np.float32)
    wide = torch.from_numpy(wide)
    wide = torch.nn.functional.avg_pool2d(wide.unsqueeze(0), 3, 1, 1)[0] * 2
    left, right = wide[:, :, disp:], wide[:, :, :w]
    gt = torch.full((1, h, w), float(disp))
    return left.unsqueeze(0).contiguous(), right.unsqueeze(0).contiguous(), gt


@pytest.mark.parametrize("name, size, max_disp", [("gwcnet-g", (64, 128), 192),
                                                   pytest.param("psmnet", (256, 256), 32, marks=pytest.mark.slow)])
def test_sg_mode_trains(name, size, max_disp):
    torch.manual_seed(0)
    # PSMNet needs 256 px inputs; a smaller range keeps its 3D part cheap on CPU.
    model = SGStereoModel(SGConfig(backbone=name, max_disp=max_disp))
    assert model.config.d_ext == 16
    assert model.config.interpolation == "bilinear"
    assert model.config.loss == "sg"
    left, right, gt = synthetic_pair(*size, disp=12)
    if name == "psmnet":  # its 64x64 pooling branch is 1x1 at 256 px: train-mode BatchNorm needs a batch of 2
        left, right, gt = torch.cat([left, left.flip(-2)]), torch.cat([right, right.flip(-2)]), torch.cat([gt, gt])
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    model.train()
    losses = []
    # PSMNet, the slowest network on a CPU, takes one step here: its loss falls over training steps in
    # tests/test_training.py::test_every_backbone_trains[psmnet]
    for _ in range(1 if name == "psmnet" else 3):
        out = model(left, right, disparity=gt)
        assert torch.isfinite(out.loss)
        opt.zero_grad()
        out.loss.backward()
        opt.step()
        losses.append(out.loss.item())
    if name != "psmnet":  # one step: nothing to compare (see above)
        assert losses[-1] < losses[0], losses
    assert out.probability.shape == (left.shape[0], model.config.num_bins, *size)
    assert torch.allclose(out.probability.sum(1), torch.ones(left.shape[0], *size), atol=1e-5)
    assert len(out.head_probabilities) == len(model.config.head_weights)


@pytest.mark.parametrize("name", list(CASES))
def test_save_and_load_reproduce_outputs_bit_for_bit(name, tmp_path):
    torch.manual_seed(0)
    model = SGStereoModel(SGConfig(backbone=name, sigma=0.7, max_disp=64 if name == "psmnet" else 192)).eval()
    size = (256, 256) if name == "psmnet" else (64, 96)
    left, right = torch.randn(1, 3, *size), torch.randn(1, 3, *size)
    with torch.no_grad():
        ref = model(left, right).disparity
    model.save_pretrained(tmp_path)
    assert (tmp_path / "model.safetensors").exists()
    for loaded in (SGStereoModel.from_pretrained(tmp_path), AutoModel.from_pretrained(tmp_path)):
        assert isinstance(loaded, SGStereoModel)
        assert loaded.config.sigma == 0.7
        loaded.eval()
        with torch.no_grad():
            assert torch.equal(loaded(left, right).disparity, ref)


def test_loading_with_another_backbone_is_refused(tmp_path):
    SGStereoModel(SGConfig(backbone="gwcnet-g")).save_pretrained(tmp_path)
    with pytest.raises(ValueError, match="gwcnet-g"):
        SGStereoModel.from_pretrained(tmp_path, config=SGConfig(backbone="psmnet"))
    # a config of the same backbone but another bin count: the shapes do not fit
    gwc_dir = tmp_path / "d0"
    SGStereoModel(SGConfig(backbone="gwcnet-g")).save_pretrained(gwc_dir)
    weights = gwc_dir / "model.safetensors"
    from safetensors.torch import load_file, save_file

    state = load_file(weights)
    state.pop("backbone.classif3.2.weight")
    save_file(state, weights)
    with pytest.raises(ValueError, match="classif3"):
        SGStereoModel.from_pretrained(gwc_dir)


def test_official_format_checkpoint_converts_and_missing_keys_are_named(tmp_path):
    state = reference_state_dict("gwcnet_g")
    path = tmp_path / "checkpoint_000015.ckpt"
    torch.save({"epoch": 15, "model": {f"module.{k}": v for k, v in state.items()}}, path)
    model = from_official("gwcnet-g", path)
    assert torch.equal(model.backbone.dres0[0][0].weight, state["dres0.0.0.weight"])
    # PSMNet style: {'state_dict': ...} with module. keys; SG code: model.module. keys
    psm = reference_state_dict("psmnet")
    tar = tmp_path / "pretrained_sceneflow.tar"
    torch.save({"epoch": 10, "state_dict": {f"model.module.{k}": v for k, v in psm.items()}, "train_loss": np.float64(0.1)}, tar)
    assert count_parameters(from_official("psmnet", tar)) == 5_224_768
    # official weights load into the SG configuration too
    sg = from_official("psmnet", tar, d_ext=16, interpolation="bilinear", loss="sg")
    assert sg.config.num_bins == 56
    broken = dict(state)
    broken.pop("classif2.2.weight")
    broken.pop("dres3.conv4.0.1.running_var")
    with pytest.raises(ValueError) as e:
        from_official("gwcnet-g", broken)
    assert "classif2.2.weight" in str(e.value)
    assert "dres3.conv4.0.1.running_var" in str(e.value)
    with pytest.raises(ValueError, match="unexpected"):
        from_official("gwcnet-g", {**state, "extra.weight": torch.zeros(1)})
    with pytest.raises(ValueError, match="shape"):
        from_official("gwcnet-g", {**state, "classif0.2.weight": torch.zeros(2, 32, 3, 3, 3)})


class Evil:
    """Stands for an arbitrary pickled object inside a checkpoint."""


def test_pickled_objects_are_refused(tmp_path):
    path = tmp_path / "evil.pth"
    torch.save({"model": Evil()}, path)
    with pytest.raises(ValueError, match="weights_only"):
        from_official("gwcnet-g", path)


def test_convert_script_writes_a_loadable_directory(tmp_path):
    state = reference_state_dict("gwcnet_g")
    ckpt = tmp_path / "best.ckpt"
    torch.save({"model": {f"module.{k}": v for k, v in state.items()}}, ckpt)
    out = tmp_path / "converted"
    subprocess.run([sys.executable, str(REPO_ROOT / "scripts" / "convert_official.py"), str(ckpt), str(out), "--backbone", "gwcnet-g"],
                   check=True, capture_output=True, text=True)
    model = SGStereoModel.from_pretrained(out)
    assert model.config.d_ext == 0
    assert model.config.interpolation == "trilinear"
    assert torch.equal(model.backbone.classif3[2].weight, state["classif3.2.weight"])
    from huggingface_hub import ModelCard

    card = ModelCard.load(out / "README.md")
    assert "gwcnet-g" in card.text
    assert "best.ckpt" in card.text


def test_bad_inputs_get_clear_errors():
    model = SGStereoModel(SGConfig(backbone="gwcnet-g")).eval()
    x = torch.randn(1, 3, 64, 96)
    with pytest.raises(ValueError, match="divisible by 16"):
        model(torch.randn(1, 3, 60, 96), torch.randn(1, 3, 60, 96))
    with pytest.raises(ValueError, match="same shape"):
        model(x, torch.randn(1, 3, 64, 112))
    with pytest.raises(ValueError, match=r"\[B, 3, H, W\]"):
        model(x[:, :1], x[:, :1])
    with pytest.raises(ValueError, match="ground-truth"):
        model(x, x, disparity=torch.zeros(1, 32, 48))
    psm = SGStereoModel(SGConfig(backbone="psmnet"))
    with pytest.raises(ValueError, match="256"):
        psm(x, x)


@pytest.mark.parametrize("name", list(CASES))
def test_official_initialisation(name):
    torch.manual_seed(0)
    model = SGStereoModel(SGConfig(backbone=name))
    conv3d = model.backbone.dres0[0][0]  # Conv3d 3x3x3, 32 output channels
    expected_std = (2.0 / (27 * conv3d.out_channels)) ** 0.5
    assert conv3d.weight.std().item() == pytest.approx(expected_std, rel=0.05)
    assert abs(conv3d.weight.mean().item()) < 0.1 * expected_std
    conv2d = model.backbone.feature_extraction.firstconv[0][0]
    assert conv2d.weight.std().item() == pytest.approx((2.0 / (9 * 32)) ** 0.5, rel=0.1)
    bns = [m for m in model.modules() if isinstance(m, (torch.nn.BatchNorm2d, torch.nn.BatchNorm3d))]
    assert all(torch.all(b.weight == 1) and torch.all(b.bias == 0) for b in bns)
    # transposed convolutions keep PyTorch's default (uniform, bounded) init, as in the official code
    deconv = model.backbone.dres2.conv5[0]
    bound = 1.0 / (deconv.weight.shape[1] * 27) ** 0.5
    assert deconv.weight.abs().max().item() <= bound + 1e-6


def test_missing_directory_and_truncated_weights_are_named(tmp_path):
    missing = tmp_path / "no_such_model"
    with pytest.raises(ValueError, match=f"model directory {missing} does not exist"):
        SGStereoModel.from_pretrained(missing)
    SGStereoModel(SGConfig(backbone="gwcnet-g", max_disp=32)).save_pretrained(tmp_path / "m")
    weights = tmp_path / "m" / "model.safetensors"
    data = weights.read_bytes()
    weights.write_bytes(data[: len(data) // 2])  # an interrupted copy
    with pytest.raises(ValueError, match=r"model\.safetensors .*(truncated|corrupt)"):
        SGStereoModel.from_pretrained(tmp_path / "m")
    weights.write_bytes(b"\x00" * 16)  # not a safetensors file at all
    with pytest.raises(ValueError, match=r"model\.safetensors is not a readable safetensors file"):
        SGStereoModel.from_pretrained(tmp_path / "m")
