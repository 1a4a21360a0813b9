"""The guided refinement (SGConfig.refinement = "guided"): warping, the identity at the start, the loss and its
gradients, a frozen network, the config checks, loading, export, and training it alone from a plain model."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from sg_stereo import SGConfig, SGStereoModel, StereoPredictor
from sg_stereo.refinement import GuidedRefinement, warp_right
from sg_stereo.sampling_gaussian import l1_loss
from sg_stereo.training import TrainingConfig, train
from sg_stereo.training.models import build_model, build_optimizer

from helpers import tiny_training_config, write_small_synthetic_set

pytestmark = pytest.mark.usefixtures("single_thread")


def _config(**overrides) -> SGConfig:
    values = dict(backbone="gwcnet-g", max_disp=32, refinement="guided")
    values.update(overrides)
    return SGConfig(**values)


def _with_residual(model: SGStereoModel, std: float = 0.05) -> SGStereoModel:
    """A refinement that is not the identity (a fresh one is)."""
    torch.manual_seed(3)
    with torch.no_grad():
        model.refinement.residual.weight.normal_(0.0, std)
        model.refinement.residual.bias.fill_(0.25)
    return model


def _pair(h: int = 32, w: int = 64, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(2, 3, h, w, generator=g), torch.randn(2, 3, h, w, generator=g)


# ------------------------------------------------------------------------------------------- warping
def test_warp_right_moves_the_right_image_onto_the_left_by_the_disparity():
    g = torch.Generator().manual_seed(1)
    left = torch.randn(1, 3, 8, 40, generator=g)
    right = torch.zeros_like(left)
    right[..., :-5] = left[..., 5:]  # a constant shift of 5 px: left(x) = right(x - 5)
    warped = warp_right(right, torch.full((1, 8, 40), 5.0))
    assert torch.allclose(warped[..., 5:], left[..., 5:], atol=1e-5)
    assert warped[..., :4].abs().max() == 0  # x - d outside the image reads zeros


def test_warp_right_interpolates_linearly_between_columns():
    ramp = torch.arange(32, dtype=torch.float32).view(1, 1, 1, 32).expand(1, 1, 4, 32).contiguous()
    warped = warp_right(ramp, torch.full((1, 4, 32), 2.25))
    assert torch.allclose(warped[..., 3:], ramp[..., 3:] - 2.25, atol=1e-5)


# ------------------------------------------------------------------------------------------ the model
def test_the_default_is_the_official_network_without_a_refinement():
    config = SGConfig(backbone="gwcnet-g", max_disp=32)
    assert config.refinement == "none"
    model = SGStereoModel(config)
    assert not hasattr(model, "refinement")
    assert not any(k.startswith("refinement.") for k in model.state_dict())
    assert SGConfig(backbone="gwcnet-g", d_ext=0, interpolation="trilinear").is_official
    assert not SGConfig(backbone="gwcnet-g", d_ext=0, interpolation="trilinear", refinement="guided").is_official


@pytest.mark.parametrize("field, value, words", [
    ("refinement", "crf", "refinement must be one of"),
    ("refinement_channels", 0, "refinement_channels must be >= 1"),
    ("refinement_channels", 2.5, "refinement_channels must be an integer"),
    ("refinement_weight", -1.0, "refinement_weight must be >= 0"),
])
def test_bad_refinement_settings_are_refused_by_name(field, value, words):
    with pytest.raises(ValueError, match=words):
        _config(**{field: value})


def test_a_fresh_refinement_is_the_identity_and_the_network_is_the_plain_one():
    torch.manual_seed(0)
    refined = SGStereoModel(_config()).eval()
    plain = SGStereoModel(_config(refinement="none")).eval()
    missing, unexpected = plain.load_state_dict(refined.state_dict(), strict=False)
    assert not missing and all(k.startswith("refinement.") for k in unexpected) and unexpected
    left, right = _pair()
    with torch.no_grad():
        assert torch.equal(refined(left, right).disparity, plain(left, right).disparity)
        assert torch.equal(refined.disparity_and_uncertainty(left, right)[0], plain.disparity_and_uncertainty(left, right)[0])


def test_the_refined_output_is_the_same_on_every_inference_path():
    torch.manual_seed(0)
    model = _with_residual(SGStereoModel(_config()).eval())
    plain = SGStereoModel(_config(refinement="none")).eval()
    plain.load_state_dict(model.state_dict(), strict=False)
    left, right = _pair()
    with torch.no_grad():
        out = model(left, right)
        banded, spread = model.disparity_and_uncertainty(left, right)
        base = plain(left, right).disparity
    assert (out.disparity - base).abs().mean() > 0.1  # the refinement acts
    assert torch.allclose(out.disparity, banded, atol=1e-4)
    # the spread is the network's distribution's std, as without a refinement
    assert torch.allclose(spread, plain.disparity_and_uncertainty(left, right)[1], atol=1e-5)
    img_l = np.random.default_rng(0).uniform(0, 255, (30, 70, 3)).astype(np.float32)
    img_r = np.roll(img_l, -3, axis=1)
    slow = StereoPredictor(model, optimize=False).predict(img_l, img_r).disparity
    fast = StereoPredictor(model, optimize=True).predict(img_l, img_r).disparity
    assert np.abs(slow - fast).max() < 1e-3


def test_the_loss_adds_the_weighted_l1_of_the_refined_disparity():
    torch.manual_seed(0)
    left, right = _pair()
    gt = torch.rand(2, 32, 64) * 30
    model = _with_residual(SGStereoModel(_config(refinement_weight=2.0)).eval())
    without = SGStereoModel(_config(refinement_weight=0.0)).eval()
    without.load_state_dict(model.state_dict())
    with torch.no_grad():
        out = model(left, right, disparity=gt)
        base = without(left, right, disparity=gt).loss
    assert torch.allclose(out.loss, base + 2.0 * l1_loss(out.disparity, gt, gt < 32), atol=1e-5)


def test_a_frozen_network_trains_the_refinement_alone_and_stays_in_eval_mode():
    torch.manual_seed(0)
    model = _with_residual(SGStereoModel(_config()))
    model.freeze_backbone().train()
    assert not model.backbone.training and model.refinement.training
    buffers = {k: v.clone() for k, v in model.backbone.named_buffers()}
    left, right = _pair()
    gt = torch.rand(2, 32, 64) * 30
    out = model(left, right, disparity=gt)
    assert torch.allclose(out.loss, l1_loss(out.disparity, gt, gt < 32))
    out.loss.backward()
    assert all(p.grad is None for p in model.backbone.parameters())
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in model.refinement.parameters())
    assert all(torch.equal(v, buffers[k]) for k, v in model.backbone.named_buffers())  # BatchNorm statistics kept
    optimizer = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=1e-3)
    first = None
    for _ in range(25):  # a few steps on one batch lower the refinement's loss
        loss = model(left, right, disparity=gt).loss
        first = loss.item() if first is None else first
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    assert model(left, right, disparity=gt).loss.item() < first - 0.05


def test_freeze_backbone_needs_a_refinement():
    with pytest.raises(ValueError, match="has none"):
        SGStereoModel(_config(refinement="none")).freeze_backbone()


def test_a_refined_model_saves_and_loads_strictly(tmp_path):
    torch.manual_seed(0)
    model = _with_residual(SGStereoModel(_config()).eval())
    model.save_pretrained(tmp_path / "m")
    loaded = SGStereoModel.from_pretrained(tmp_path / "m").eval()
    assert loaded.config.refinement == "guided"
    left, right = _pair()
    with torch.no_grad():
        assert torch.equal(loaded(left, right).disparity, model(left, right).disparity)
    plain = _config(refinement="none")
    with pytest.raises(ValueError):  # its refinement weights have no place in a plain model
        SGStereoModel.from_pretrained(tmp_path / "m", config=plain)


def test_a_refined_model_exports_to_onnx(tmp_path):
    pytest.importorskip("onnxruntime")
    from sg_stereo.export import to_onnx

    torch.manual_seed(0)
    model = _with_residual(SGStereoModel(_config()).eval())
    check = to_onnx(model, tmp_path / "m.onnx", 32, 64, dynamic=True)
    assert max(check.disparity) < 1e-3


def test_the_refinement_inputs_are_scaled_by_the_range():
    net = GuidedRefinement(8, scale=64)
    seen = {}
    net.stem.register_forward_hook(lambda m, args, out: seen.update(x=args[0]))
    left, right = torch.zeros(1, 3, 8, 16), torch.zeros(1, 3, 8, 16)
    net(left, right, torch.full((1, 8, 16), 32.0), torch.full((1, 8, 16), 16.0))
    assert torch.allclose(seen["x"][:, 4], torch.full((1, 8, 16), 0.5))
    assert torch.allclose(seen["x"][:, 5], torch.full((1, 8, 16), 0.25))


# ------------------------------------------------------------------------------------------- training
@pytest.fixture(scope="module")
def small_set(tmp_path_factory):
    return write_small_synthetic_set(tmp_path_factory.mktemp("synthetic") / "small")


def _tiny(output_dir, data_root, **overrides) -> TrainingConfig:
    return tiny_training_config(output_dir, data_root, **{"max_steps": 3, "lr": 1e-2, **overrides})


def test_init_from_a_plain_model_keeps_its_network_and_starts_a_fresh_refinement(tmp_path, small_set):
    torch.manual_seed(0)
    plain = SGStereoModel(_config(refinement="none"))
    plain.save_pretrained(tmp_path / "plain")
    cfg = _tiny(tmp_path / "out", small_set, init_from=str(tmp_path / "plain"), refinement="guided", freeze_backbone=True)
    model = build_model(cfg)
    assert model.config.refinement == "guided"
    start = plain.state_dict()
    assert all(torch.equal(v, start[k]) for k, v in model.state_dict().items() if not k.startswith("refinement."))
    assert model.refinement.residual.weight.abs().sum() == 0
    model.freeze_backbone()
    optimizer = build_optimizer(cfg, model)
    assert sum(p.numel() for g in optimizer.param_groups for p in g["params"]) == sum(
        p.numel() for p in model.refinement.parameters())


def test_freeze_backbone_without_a_refinement_is_refused(tmp_path, small_set):
    with pytest.raises(ValueError, match="freeze_backbone"):
        _tiny(tmp_path / "out", small_set, freeze_backbone=True).validate()


def test_training_the_refinement_alone_changes_only_the_refinement(tmp_path, small_set):
    torch.manual_seed(0)
    plain = SGStereoModel(_config(refinement="none"))
    plain.save_pretrained(tmp_path / "plain")
    cfg = _tiny(tmp_path / "out", small_set, init_from=str(tmp_path / "plain"), refinement="guided", freeze_backbone=True,
                eval_before_training=False)
    train(cfg)
    trained = SGStereoModel.from_pretrained(tmp_path / "out")
    assert trained.config.refinement == "guided"
    start = plain.state_dict()
    state = trained.state_dict()
    assert all(torch.equal(v, start[k]) for k, v in state.items() if not k.startswith("refinement."))
    assert state["refinement.residual.weight"].abs().sum() > 0
    losses = [json.loads(line) for line in (tmp_path / "out" / "logs" / "train_log.jsonl").read_text().splitlines()]
    assert any("loss" in row for row in losses)


def test_the_card_names_the_refinement_only_when_there_is_one():
    from sg_stereo.model_card import render_model_card

    assert "| refinement | `guided`" in str(render_model_card(_config(), model_name="refined"))
    assert "| refinement |" not in str(render_model_card(_config(refinement="none"), model_name="plain"))


def test_the_truncated_l1_caps_each_pixels_error_and_drops_its_gradient():
    pred = torch.tensor([[[0.0, 3.0, 20.0]]], requires_grad=True)
    gt = torch.zeros(1, 1, 3)
    loss = l1_loss(pred, gt, None, truncation=5.0)
    assert torch.isclose(loss, torch.tensor((0.0 + 3.0 + 5.0) / 3))
    loss.backward()
    assert pred.grad[0, 0, 2] == 0 and pred.grad[0, 0, 1] > 0
    assert torch.isclose(l1_loss(pred, gt), torch.tensor(23.0 / 3))
    with pytest.raises(ValueError, match="refinement_truncation must be >= 0"):
        _config(refinement_truncation=-1)
    torch.manual_seed(0)
    model = _with_residual(SGStereoModel(_config(refinement_truncation=4.0))).freeze_backbone().train()
    left, right = _pair()
    gt = torch.rand(2, 32, 64) * 30
    out = model(left, right, disparity=gt)
    assert torch.allclose(out.loss, l1_loss(out.disparity, gt, gt < 32, truncation=4.0))


def test_the_smooth_l1_refinement_loss_is_huber_at_one_pixel_capped_at_the_truncation():
    from sg_stereo.sampling_gaussian import capped_disparity_loss

    pred = torch.tensor([[[0.5, 3.0, 20.0, 7.0]]], requires_grad=True)
    gt = torch.zeros(1, 1, 4)
    valid = torch.tensor([[[True, True, True, False]]])
    loss = capped_disparity_loss(pred, gt, valid, "smooth_l1", truncation=5.0)
    assert torch.isclose(loss, torch.tensor((0.125 + 2.5 + 4.5) / 3))
    loss.backward()
    assert torch.allclose(pred.grad[0, 0], torch.tensor([0.5, 1.0, 0.0, 0.0]) / 3)
    assert torch.isclose(capped_disparity_loss(pred, gt, valid, "l1"), torch.tensor(23.5 / 3))
    assert torch.isclose(capped_disparity_loss(pred, gt, valid, "smooth_l1"),
                         torch.nn.functional.smooth_l1_loss(pred[valid], gt[valid]))
    with pytest.raises(ValueError, match="refinement_loss must be one of"):
        _config(refinement_loss="l2")


def test_refinement_lr_gives_the_refinement_its_own_group_on_the_common_schedule(tmp_path, small_set):
    from sg_stereo.training.schedules import build_scheduler

    cfg = _tiny(tmp_path / "out", small_set, refinement="guided", refinement_lr=1e-3, lr=1e-4)
    cfg.validate()
    model = SGStereoModel(cfg.sg_config())
    optimizer = build_optimizer(cfg, model)
    groups = {len(g["params"]): g["lr"] for g in optimizer.param_groups}
    assert groups[len(list(model.refinement.parameters()))] == 1e-3
    assert sorted(g["lr"] for g in optimizer.param_groups) == [1e-4, 1e-3]
    scheduler = build_scheduler(optimizer, "cosine:2", 1e-4, 10, 5)
    optimizer.step()
    scheduler.step()
    low, high = sorted(g["lr"] for g in optimizer.param_groups)
    assert high == pytest.approx(10 * low)  # one factor for both groups
    with pytest.raises(ValueError, match="refinement_lr"):
        _tiny(tmp_path / "out", small_set, refinement_lr=1e-3).validate()
    with pytest.raises(ValueError, match="refinement_lr"):
        _tiny(tmp_path / "out", small_set, refinement="guided", refinement_lr=0.0).validate()
