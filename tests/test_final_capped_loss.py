"""SGConfig.final_capped_weight: a smooth-L1 term on the network's final disparity, each pixel's error capped at
final_capped_truncation, beside the heads' losses."""

from __future__ import annotations

import pytest
import torch

from sg_stereo import SGConfig, SGStereoModel
from sg_stereo.sampling_gaussian import LossSettings, valid_mask
from sg_stereo.commands.train import config_from_args

pytestmark = pytest.mark.usefixtures("single_thread")


def _config(**overrides) -> SGConfig:
    values = dict(backbone="gwcnet-g", max_disp=32)
    values.update(overrides)
    return SGConfig(**values)


def _pair(h: int = 32, w: int = 64, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    left, right = torch.randn(2, 3, h, w, generator=g), torch.randn(2, 3, h, w, generator=g)
    gt = torch.rand(2, h, w, generator=g) * 30 + 0.5
    return left, right, gt


def _with_plain_twin(**overrides) -> tuple[SGStereoModel, SGStereoModel]:
    """A model with the term (in eval mode) and one without it that holds the same weights."""
    model = SGStereoModel(_config(**overrides)).eval()
    plain = SGStereoModel(_config()).eval()
    plain.load_state_dict(model.state_dict())
    return model, plain


def _capped_huber(d: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor, cap: float) -> torch.Tensor:
    """Written out by hand: min(|d - gt|, cap), then Huber at 1 px, mean over the mask."""
    e = (d - gt).abs().clamp(max=cap)
    per_pixel = torch.where(e < 1, 0.5 * e * e, e - 0.5)
    return per_pixel[mask].mean()


def test_the_term_is_the_weighted_capped_huber_of_the_final_disparity():
    torch.manual_seed(0)
    left, right, gt = _pair()
    model, plain = _with_plain_twin(final_capped_weight=0.7, final_capped_truncation=3.0)
    with torch.no_grad():
        out = model(left, right, disparity=gt)
        base = plain(left, right, disparity=gt)
    term = _capped_huber(out.disparity, gt, valid_mask(model.config, gt), 3.0)
    assert (out.disparity - gt).abs().max() > 3.0 and term > 0.1  # some pixels are capped, the term is not vacuous
    assert torch.allclose(out.loss, base.loss + 0.7 * term, atol=1e-5)
    assert torch.equal(out.disparity, base.disparity)  # a loss term: the output is the network's own
    with torch.no_grad():  # a step's loss settings replace it, as the training loop's schedules do
        off = model(left, right, disparity=gt, loss_settings={"final_capped_weight": 0.0}).loss
        wider = model(left, right, disparity=gt, loss_settings={"final_capped_truncation": 100.0}).loss
    assert torch.allclose(off, base.loss, atol=1e-6)
    uncapped = _capped_huber(out.disparity, gt, valid_mask(model.config, gt), 100.0)
    assert uncapped > term and torch.allclose(wider, base.loss + 0.7 * uncapped, atol=1e-5)


def test_pixels_beyond_the_cap_give_the_network_no_gradient_from_it():
    """In train mode (BatchNorm on the batch: a random network's eval-mode softmax is saturated, so every
    gradient would vanish and the check would hold for any loss)."""
    torch.manual_seed(0)
    left, right, _ = _pair()
    model, plain = _with_plain_twin(final_capped_weight=1.0, final_capped_truncation=2.0)
    model.train(), plain.train()
    with torch.no_grad():
        d = model(left, right).disparity
    # ground truth 5 px from the output at every pixel, beyond the cap: the term is constant and adds no gradient
    gt_far = torch.where(d + 5.0 < 31.0, d + 5.0, d - 5.0)
    valid = (gt_far > 0.5) & (gt_far < 31.0)
    assert valid.sum() > 500  # not vacuous: a fifth of the pixels (a random network reads much of the extended range)

    def gradients(m, **settings):
        m.zero_grad()
        m(left, right, disparity=gt_far, valid=valid, loss_settings=settings or None).loss.backward()
        return torch.cat([p.grad.flatten() for p in m.parameters() if p.grad is not None])

    capped, without = gradients(model), gradients(plain)
    assert without.abs().max() > 0.1  # the heads' losses do reach the weights
    assert torch.allclose(capped, without, rtol=0.0, atol=1e-6)
    # the control: a cap above the 5 px error, and the same pixels pull on the weights
    inside = gradients(model, final_capped_truncation=10.0)
    assert (inside - without).abs().max() > 1.0


def test_with_a_guided_refinement_the_term_is_on_the_networks_disparity():
    torch.manual_seed(0)
    left, right, gt = _pair()
    cfg = dict(refinement="guided", refinement_weight=0.0)
    model = SGStereoModel(_config(final_capped_weight=0.5, **cfg)).eval()
    with torch.no_grad():
        model.refinement.residual.weight.normal_(0.0, 0.05)
        model.refinement.residual.bias.fill_(0.5)
    without = SGStereoModel(_config(**cfg)).eval()
    without.load_state_dict(model.state_dict())
    network = SGStereoModel(_config()).eval()
    network.load_state_dict({k: v for k, v in model.state_dict().items() if not k.startswith("refinement.")})
    with torch.no_grad():
        loss = model(left, right, disparity=gt).loss
        base = without(left, right, disparity=gt).loss
        d = network(left, right).disparity
        refined = model(left, right).disparity
    assert (refined - d).abs().mean() > 0.1  # the refinement does change the output
    assert torch.allclose(loss, base + 0.5 * _capped_huber(d, gt, valid_mask(model.config, gt), 8.0), atol=1e-5)
    model.freeze_backbone()  # a frozen network gets no loss of its own: the term goes with the heads'
    frozen = SGStereoModel(_config(**cfg)).eval()
    frozen.load_state_dict(model.state_dict())
    frozen.freeze_backbone()
    with torch.no_grad():
        assert torch.equal(model(left, right, disparity=gt).loss, frozen(left, right, disparity=gt).loss)


def test_the_fields_are_checked_kept_overridable_and_flags():
    assert (SGConfig().final_capped_weight, SGConfig().final_capped_truncation) == (0.0, 8.0)
    with pytest.raises(ValueError, match="SGConfig.final_capped_weight must be >= 0"):
        SGConfig(final_capped_weight=-1.0)
    with pytest.raises(ValueError, match="SGConfig.final_capped_truncation must be > 0"):
        SGConfig(final_capped_truncation=0.0)
    with pytest.raises(ValueError, match="SGConfig.final_capped_weight must be a number"):
        SGConfig(final_capped_weight="1")
    cfg = SGConfig(final_capped_weight=1.0, final_capped_truncation=6.0)
    with pytest.raises(ValueError, match="final_capped_truncation must be > 0"):
        LossSettings(cfg, final_capped_truncation=-2.0)
    assert LossSettings(cfg, final_capped_weight=0.25).final_capped_weight == 0.25
    flags = config_from_args(["--final-capped-weight", "1.0", "--final-capped-truncation", "6"]).sg_config()
    assert (flags.final_capped_weight, flags.final_capped_truncation) == (1.0, 6.0)


def test_the_fields_survive_save_and_load(tmp_path):
    model = SGStereoModel(_config(final_capped_weight=1.0, final_capped_truncation=6.0))
    model.save_pretrained(tmp_path)
    loaded = SGStereoModel.from_pretrained(tmp_path)
    assert (loaded.config.final_capped_weight, loaded.config.final_capped_truncation) == (1.0, 6.0)


def test_the_card_names_the_loss_terms_that_are_on():
    from sg_stereo.model_card import render_model_card

    card = str(render_model_card(_config(disparity_weight=0.02, final_capped_weight=1.0, final_capped_truncation=6.0,
                                         edge_weight=3.0), model_name="terms"))
    assert "| disparity term | 0.02 × smooth-L1 of each head's soft-argmax disparity |" in card
    assert "| capped final term | 1.0 × smooth-L1 of the final disparity, each pixel's error capped at 6.0 px |" in card
    assert "| near-edge pixel weight | 3.0 |" in card
    plain = str(render_model_card(_config(), model_name="plain"))
    for row in ("| disparity term |", "| capped final term |", "| near-edge pixel weight |"):
        assert row not in plain
