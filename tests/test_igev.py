"""IGEV-Stereo backbone: official structure (keys, parameter counts), SG training, round trips
(outputs against the official network: test_fidelity.py)."""

from __future__ import annotations

import math

import pytest
import torch
from torch import nn
from transformers import AutoModel

from helpers import reference_keys, reference_state_dict
from sg_stereo import SGConfig, SGStereoModel, count_parameters
from sg_stereo.backbones.igev import CombinedGeoEncodingVolume
from sg_stereo.convert import from_official

pytestmark = pytest.mark.usefixtures("single_thread")


@pytest.fixture(scope="module")
def official_state():
    return reference_state_dict("igev")


def synthetic_pair(height: int = 64, width: int = 128, disparity: int = 8):
    """A fixed textured pair, 0..255: ``left(x) = right(x - disparity)``, ground truth constant."""
    g = torch.Generator().manual_seed(1234)
    coarse = torch.rand(1, 3, height // 4, (width + disparity) // 4, generator=g)
    wide = nn.functional.interpolate(coarse, size=(height, width + disparity), mode="bilinear", align_corners=False)
    wide = (0.8 * wide + 0.2 * torch.rand(wide.shape, generator=g)) * 255.0
    right = wide[..., disparity:].contiguous()
    left = wide[..., :width].contiguous()
    # left(x) = wide(x) and right(x - d) = wide(x - d + d) = wide(x): consistent for x >= d.
    gt = torch.full((1, height, width), float(disparity))
    valid = torch.zeros(1, height, width, dtype=torch.bool)
    valid[..., disparity:] = True
    return left, right, gt, valid


# ------------------------------------------------------------------------------ structure


def test_parameter_counts():
    model = SGStereoModel(SGConfig(backbone="igev"))
    assert count_parameters(model) == 12_598_114
    assert count_parameters(model, inference_only=True) == 12_513_817
    spx = sum(p.numel() for name in ("spx", "spx_2", "spx_4") for p in model.backbone.get_submodule(name).parameters())
    assert spx == 84_297


def test_state_dict_keys_shapes_and_order():
    backbone = SGStereoModel(SGConfig(backbone="igev", d_ext=0, interpolation="trilinear")).backbone
    reference = reference_keys("igev")
    own = backbone.state_dict()
    assert list(own) == list(reference)
    for key, spec in reference.items():
        assert list(own[key].shape) == spec["shape"], key
        assert str(own[key].dtype).replace("torch.", "") == spec["dtype"], key
    # The context encoder's shortcut BN is one module under two names (listed twice, counted once).
    for k in (2, 3, 4, 5):
        block = backbone.cnet.get_submodule(f"layer{k}.0")
        assert block.norm3 is block.downsample[1]
        assert torch.equal(own[f"cnet.layer{k}.0.norm3.weight"], own[f"cnet.layer{k}.0.downsample.1.weight"])
    assert sum(1 for k in own if k.endswith("num_batches_tracked")) == 109
    assert sum(1 for m in backbone.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)) == 105


def test_official_initialisation():
    """Only the context encoder is re-initialised (Kaiming-normal fan-out convs, BN 1/0); the rest keeps
    PyTorch's defaults."""
    torch.manual_seed(0)
    backbone = SGStereoModel(SGConfig(backbone="igev")).backbone
    conv = backbone.cnet.layer3[0].conv1  # [128, 96, 3, 3]: std sqrt(2 / (128 * 9))
    assert abs(conv.weight.std().item() / math.sqrt(2.0 / (128 * 9)) - 1) < 0.05
    for m in backbone.cnet.modules():
        if isinstance(m, nn.BatchNorm2d):
            assert torch.equal(m.weight, torch.ones_like(m.weight))
            assert torch.equal(m.bias, torch.zeros_like(m.bias))
    gru = backbone.update_block.gru04.convz.weight  # PyTorch default: U(-1/sqrt(fan_in), 1/sqrt(fan_in))
    bound = 1.0 / math.sqrt(gru[0].numel())
    assert gru.abs().max().item() <= bound
    assert gru.abs().max().item() > 0.9 * bound


def test_freeze_bn_modes():
    frozen = SGStereoModel(SGConfig(backbone="igev", igev_freeze_bn=True)).train()
    bn2d = [m for m in frozen.modules() if isinstance(m, nn.BatchNorm2d)]
    bn3d = [m for m in frozen.modules() if isinstance(m, nn.BatchNorm3d)]
    assert frozen.training
    assert frozen.backbone.training
    assert bn2d
    assert not any(m.training for m in bn2d)
    assert bn3d
    assert all(m.training for m in bn3d)
    frozen.eval()
    assert not any(m.training for m in frozen.modules())
    plain = SGStereoModel(SGConfig(backbone="igev", igev_freeze_bn=False)).train()
    assert all(m.training for m in plain.modules())


def test_geometry_lookup_offsets_with_extended_range():
    """GEV taps sit at bin ``d - shift0`` (level 1: ``(d - shift0) / 2``); correlation taps at ``x - d``."""
    b, c, n, h, w, shift0 = 1, 8, 56, 2, 24, -4
    gev = torch.arange(n, dtype=torch.float32).view(1, 1, n, 1, 1).expand(b, c, n, h, w).contiguous()
    match_left = torch.ones(b, 1, h, w)
    match_right = torch.arange(w, dtype=torch.float32).view(1, 1, 1, w).expand(b, 1, h, w).contiguous()
    lookup = CombinedGeoEncodingVolume(match_left, match_right, gev, shift0)
    disp = torch.full((b, 1, h, w), 5.25)
    out = lookup(disp)  # [B, 162, h, w]
    assert out.shape == (b, 162, h, w)
    delta = torch.arange(-4, 5, dtype=torch.float32)
    gev0 = out[:, :72].view(b, c, 9, h, w)
    assert torch.allclose(gev0[0, 3, :, 1, 7], 5.25 - shift0 + delta)
    gev1 = out[:, 81:153].view(b, c, 9, h, w)  # pooled bin j holds 2j + 0.5
    assert torch.allclose(gev1[0, 0, :, 0, 3], (5.25 - shift0) + 2 * delta + 0.5)
    x = 20
    corr0 = out[0, 72:81, 0, x]
    assert torch.allclose(corr0, x - 5.25 + delta)


def test_geometry_lookup_runs_in_float32_for_bfloat16_inputs():
    """bf16 volumes are looked up in float32: the result equals the float32 lookup of the same (rounded)
    values. In bf16 the normalised grid and the integer positions past 256 (w = 312 here, a 1248 px
    wide image) would put taps up to a pixel off."""
    g = torch.Generator().manual_seed(0)
    b, n, h, w = 1, 56, 2, 312
    gev = torch.randn(b, 8, n, h, w, generator=g).bfloat16()
    match_left = torch.randn(b, 96, h, w, generator=g).bfloat16()
    match_right = torch.randn(b, 96, h, w, generator=g).bfloat16()
    disp = 60 * torch.rand(b, 1, h, w, generator=g)
    out = CombinedGeoEncodingVolume(match_left, match_right, gev, -4)(disp)
    ref = CombinedGeoEncodingVolume(match_left.float(), match_right.float(), gev.float(), -4)(disp)
    assert out.dtype == torch.float32
    torch.testing.assert_close(out, ref, rtol=1e-5, atol=1e-4)
    # float64 stays float64 (the fidelity tests run the network in float64)
    out64 = CombinedGeoEncodingVolume(match_left.double(), match_right.double(), gev.double(), -4)(disp.double())
    assert out64.dtype == torch.float64


def test_bfloat16_network_keeps_its_disparity_state_in_float32():
    """The soft-argmax, the GRU's running sum and the upsampled iterates are float32 in a bf16 network (in
    bf16 a quarter-res disparity past 32 moves in 0.25 steps, so small updates would vanish)."""
    torch.manual_seed(0)
    config = SGConfig(backbone="igev", d_ext=16, train_iters=2, valid_iters=2)
    network = SGStereoModel(config).eval().to(torch.bfloat16).backbone
    left, right, _, _ = synthetic_pair(64, 64)
    with torch.no_grad():
        out = network(left.bfloat16(), right.bfloat16())
    assert out.logits[0].dtype == torch.bfloat16
    (final,) = out.refinements
    assert final.dtype == torch.float32 and final.shape == (1, 64, 64)
    assert torch.isfinite(final).all()


# ------------------------------------------------------------------------------ SG mode


def test_sg_mode_trains():
    torch.manual_seed(0)
    config = SGConfig(backbone="igev", d_ext=16, interpolation="bilinear", loss="sg", train_iters=2, valid_iters=2)
    model = SGStereoModel(config).train()
    assert config.num_bins == 56
    left, right, gt, valid = synthetic_pair(64, 128)
    optimizer = torch.optim.Adam(model.parameters(), lr=2e-4)
    losses = []
    for _ in range(3):
        out = model(left, right, disparity=gt, valid=valid)
        assert torch.isfinite(out.loss)
        losses.append(out.loss.item())
        optimizer.zero_grad()
        out.loss.backward()
        optimizer.step()
    assert losses[-1] < losses[0], losses
    assert out.probability.shape == (1, 56, 64, 128)
    assert torch.allclose(out.probability.sum(1), torch.ones(1, 64, 128), atol=1e-5)
    assert len(out.head_disparities) == 1 + 2
    assert all(d.shape == (1, 64, 128) and torch.isfinite(d).all() for d in out.head_disparities)
    bins = out.bin_values
    assert bins[0].item() == -16
    assert bins[-1].item() == 204


def test_official_objective_is_smooth_l1_on_init_plus_gamma_sequence_l1():
    # loss="smooth_l1" with d_ext=0: smooth-L1 on the upsampled initial disparity (weight 1) plus the
    # L1 sequence loss with weights 0.9 ** (15 / (N - 1) * (N - 1 - i)), computed here by hand.
    torch.manual_seed(0)
    config = SGConfig(backbone="igev", d_ext=0, interpolation="trilinear", loss="smooth_l1", train_iters=3)
    model = SGStereoModel(config).train()
    left, right, gt, valid = synthetic_pair(64, 64)
    with torch.no_grad():
        out = model(left, right, disparity=gt, valid=valid)
    mask = valid & (gt > 0) & (gt < 192)
    init, *iterates = out.head_disparities
    expected = torch.nn.functional.smooth_l1_loss(init[mask], gt[mask], beta=1.0)
    n = len(iterates)
    for i, d in enumerate(iterates):
        expected = expected + 0.9 ** (15 / (n - 1) * (n - 1 - i)) * (d[mask] - gt[mask]).abs().mean()
    assert n == 3
    assert out.loss.item() == pytest.approx(expected.item(), rel=1e-5)


def test_single_iteration():
    config = SGConfig(backbone="igev", d_ext=16, train_iters=1, valid_iters=1)
    model = SGStereoModel(config).train()
    left, right, gt, valid = synthetic_pair(64, 64)
    out = model(left, right, disparity=gt, valid=valid)
    assert torch.isfinite(out.loss)
    assert len(out.head_disparities) == 2
    model.eval()
    with torch.no_grad():
        out = model(left, right, disparity=gt, valid=valid)
    assert torch.isfinite(out.loss)
    assert len(out.head_disparities) == 1


# ------------------------------------------------------------------------------ round trips / conversion


def test_save_and_load_round_trip(tmp_path):
    model = SGStereoModel(SGConfig(backbone="igev", train_iters=1, valid_iters=1)).eval()
    model.save_pretrained(tmp_path)
    again = SGStereoModel.from_pretrained(tmp_path).eval()
    auto = AutoModel.from_pretrained(tmp_path).eval()
    block = again.backbone.cnet.layer3[0]
    assert block.norm3 is block.downsample[1]
    left, right, _, _ = synthetic_pair(64, 64)
    with torch.no_grad():
        ref = model(left, right)
        for other in (again, auto):
            out = other(left, right)
            assert torch.equal(out.disparity, ref.disparity)
            assert torch.equal(out.probability, ref.probability)


def test_official_checkpoint_converts(tmp_path, official_state):
    path = tmp_path / "sceneflow.pth"
    torch.save({"module." + k: v for k, v in official_state.items()}, path)
    model = from_official("igev", path)
    own = model.backbone.state_dict()
    assert list(own) == list(official_state)
    for key, value in official_state.items():
        if ".norm3." in key:  # aliased with downsample.1, which is loaded last (as the official loader does)
            value = official_state[key.replace(".norm3.", ".downsample.1.")]
        assert torch.equal(own[key], value), key
    broken = dict(official_state)
    del broken["update_block.gru08.convq.weight"]
    with pytest.raises(ValueError, match="update_block.gru08.convq.weight"):
        from_official("igev", broken)
