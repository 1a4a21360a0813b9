"""The Sampling-Gaussian target and the losses, with the numbers the paper's argument rests on."""

import math

import pytest
import torch

from sg_stereo import SGConfig, sampling_gaussian, sg_loss
from sg_stereo.ops import Regression, bin_disparities, disparity_to_bin
from sg_stereo.sampling_gaussian import cross_entropy_loss, head_loss, laplacian_target, smooth_l1_loss, valid_mask


def _mean(q):
    idx = torch.arange(q.shape[1], dtype=q.dtype).view(1, -1, 1, 1)
    return (q * idx).sum(1)


def test_target_sums_to_one_and_is_a_sampled_gaussian():
    mu = torch.tensor([[[3.3, 20.0, 40.75]]])
    q = sampling_gaussian(mu, 56, 0.5)
    assert q.shape == (1, 56, 1, 3)
    assert torch.allclose(q.sum(1), torch.ones(1, 1, 3), atol=1e-6)
    i = torch.arange(56.0)
    expected = torch.exp(-((i - 3.3) ** 2) / (2 * 0.25))
    assert torch.allclose(q[0, :, 0, 0], expected / expected.sum(), atol=1e-7)


@pytest.mark.parametrize("sigma, bound", [(0.3, 0.21), (0.5, 2.3e-2), (0.7, 4e-4), (1.0, 1e-7)])
def test_mean_bias_inside_the_range(sigma, bound):
    # A Gaussian sampled at integer bins has a mean that is periodic in mu; its largest deviation is
    # ~2e-1 bins at sigma 0.3, 2.26e-2 at 0.5, 3.9e-4 at 0.7 and 3.4e-8 at 1.0 (float64, one period).
    mu = torch.linspace(20.0, 21.0, 401, dtype=torch.float64).view(1, 1, -1)
    bias = (_mean(sampling_gaussian(mu, 56, sigma)) - mu).abs().max().item()
    assert bias <= bound
    if sigma == 0.5:
        assert bias > 2.0e-2  # the bias is real: the bound is tight, not vacuous
    if sigma == 1.0:
        assert bias > 1e-9


def test_extended_range_keeps_the_endpoint_target_unbiased():
    # Ground truth 0 px. With d_ext = 16 its target sits 4 quarter bins inside the range: mean 0.
    gt = torch.zeros(1, 1, 1, dtype=torch.float64)
    means = {}
    for d_ext in (0, 16):
        mu = disparity_to_bin(gt, d_ext, "bilinear")
        q = sampling_gaussian(mu, (192 + 2 * d_ext) // 4, 0.5)
        values = bin_disparities(q.shape[1], d_ext, "bilinear", dtype=torch.float64)
        means[d_ext] = (q[0, :, 0, 0] * values).sum().item()
    assert abs(means[16]) < 0.1
    assert means[0] > 0.4  # truncated at bin 0: pulled inward by ~0.48 px
    # The same at the far end: gt = max_disp - 4 px (the last official quarter bin).
    gt = torch.full((1, 1, 1), 188.0, dtype=torch.float64)
    far = {}
    for d_ext in (0, 16):
        q = sampling_gaussian(disparity_to_bin(gt, d_ext, "bilinear"), (192 + 2 * d_ext) // 4, 0.5)
        far[d_ext] = (q[0, :, 0, 0] * bin_disparities(q.shape[1], d_ext, "bilinear", dtype=torch.float64)).sum().item()
    assert abs(far[16] - 188.0) < 0.1
    assert far[0] < 188.0 - 0.4


def test_sg_loss_of_target_with_itself_is_minus_lambda():
    q = sampling_gaussian(torch.rand(2, 5, 7) * 50, 56, 0.5)
    for lam in (0.5, 0.0, 1.3):
        assert sg_loss(q, q, sg_lambda=lam).item() == pytest.approx(-lam, abs=1e-6)


def test_sg_loss_formula_on_one_pixel():
    p = torch.tensor([0.2, 0.5, 0.3]).view(1, 3, 1, 1)
    q = torch.tensor([0.0, 0.6, 0.4]).view(1, 3, 1, 1)
    l1 = (0.2 + 0.1 + 0.1) / 3
    cos = (0.5 * 0.6 + 0.3 * 0.4) / (math.sqrt(0.04 + 0.25 + 0.09) * math.sqrt(0.36 + 0.16))
    assert sg_loss(p, q, sg_lambda=0.5).item() == pytest.approx(l1 - 0.5 * cos, abs=1e-6)


def test_gradients_flow_to_logits_and_are_finite():
    logits = torch.randn(2, 56, 4, 6, requires_grad=True)
    p = torch.softmax(logits, 1)
    q = sampling_gaussian(torch.rand(2, 4, 6) * 55, 56, 0.5)
    loss = sg_loss(p, q, torch.ones(2, 4, 6, dtype=torch.bool))
    loss.backward()
    assert torch.isfinite(logits.grad).all()
    assert logits.grad.abs().sum() > 0


def test_no_nan_for_empty_masks_zeros_and_out_of_range_gt():
    # p with exact zeros (a one-hot distribution) and ground truth out of range / NaN / inf.
    p = torch.zeros(1, 56, 2, 2)
    p[:, 3] = 1.0
    p.requires_grad_(True)
    gt = torch.tensor([[[float("nan"), float("inf")], [500.0, -30.0]]])
    cfg = SGConfig()
    mask = valid_mask(cfg, gt)
    assert not mask.any()
    q = sampling_gaussian(disparity_to_bin(gt, 16, "bilinear"), 56, 0.5)
    assert torch.isfinite(q).all()
    loss = sg_loss(p, q, mask)
    assert loss.item() == 0.0
    loss.backward()
    assert torch.isfinite(p.grad).all()
    assert p.grad.abs().sum() == 0
    # valid pixels with a one-hot p: finite, and gradients finite
    gt2 = torch.full((1, 2, 2), 12.0)
    q2 = sampling_gaussian(disparity_to_bin(gt2, 16, "bilinear"), 56, 0.5)
    loss2 = sg_loss(p, q2, valid_mask(cfg, gt2))
    assert torch.isfinite(loss2)
    assert torch.isfinite(smooth_l1_loss(torch.zeros(1, 2, 2), gt, mask))
    assert smooth_l1_loss(torch.zeros(1, 2, 2), gt, mask) == 0


def test_valid_mask_rule():
    cfg = SGConfig()
    gt = torch.tensor([[[0.0, 0.5, 191.9, 192.0, float("nan")]]])
    assert valid_mask(cfg, gt).tolist() == [[[False, True, True, False, False]]]
    ds_mask = torch.tensor([[[True, False, True, True, True]]])
    assert valid_mask(cfg, gt, ds_mask).tolist() == [[[False, False, True, False, False]]]


@pytest.mark.parametrize("loss", ["sg", "l1", "ce", "laplacian_ce", "smooth_l1"])
def test_every_loss_is_finite_and_minimised_near_the_target(loss):
    cfg = SGConfig(loss=loss)
    gt = torch.tensor([[[37.0, 101.5]]])
    mask = valid_mask(cfg, gt)

    def head_from(logits):
        p = torch.softmax(logits, 1)
        values = bin_disparities(56, 16, "bilinear")
        return Regression(p, torch.log_softmax(logits, 1), (p * values.view(1, -1, 1, 1)).sum(1), values)

    mu = disparity_to_bin(gt, 16, "bilinear")
    good = torch.log(sampling_gaussian(mu, 56, 0.5) + 1e-12)
    bad = torch.log(sampling_gaussian(mu + 7, 56, 0.5) + 1e-12)
    lg, lb = head_loss(cfg, head_from(good), gt, mask), head_loss(cfg, head_from(bad), gt, mask)
    assert torch.isfinite(lg)
    assert torch.isfinite(lb)
    assert lg < lb


def test_laplacian_target_and_cross_entropy():
    mu = torch.tensor([[[10.2]]])
    q = laplacian_target(mu, 30, 0.8)
    assert torch.allclose(q.sum(1), torch.ones(1, 1, 1))
    assert q[0, :, 0, 0].argmax() == 10
    # cross-entropy of q with itself is its entropy, the minimum over distributions
    h = cross_entropy_loss(torch.log(q), q)
    other = cross_entropy_loss(torch.log(sampling_gaussian(mu, 30, 1.0)), q)
    assert h < other


def _expectation_head(p):
    values = bin_disparities(p.shape[1], 16, "bilinear")
    return Regression(p, torch.log(p.clamp_min(1e-30)), (p * values.view(1, -1, 1, 1)).sum(1), values)


@pytest.mark.parametrize("loss", ["sg", "l1", "ce", "laplacian_ce"])
def test_disparity_weight_adds_smooth_l1_on_the_expectation(loss):
    gt = torch.tensor([[[6.0, 37.0, 101.5]]])
    torch.manual_seed(0)
    head = _expectation_head(torch.softmax(torch.randn(1, 56, 1, 3) * 3, 1))
    plain_cfg, weighted_cfg = SGConfig(loss=loss), SGConfig(loss=loss, disparity_weight=0.25)
    mask = valid_mask(plain_cfg, gt)
    plain, weighted = head_loss(plain_cfg, head, gt, mask), head_loss(weighted_cfg, head, gt, mask)
    term = smooth_l1_loss(head.disparity, gt, mask)
    assert term > 1.0  # a random distribution's expectation is far from gt: the term is not vacuous
    assert torch.allclose(weighted - plain, 0.25 * term, atol=1e-5)
    assert torch.equal(head_loss(SGConfig(loss=loss, disparity_weight=0.0), head, gt, mask), plain)
    # an explicit disparity (IGEV's own initial one) is what the term supervises
    own = gt + 3.0
    with_own = head_loss(weighted_cfg, head, gt, mask, disparity=own)
    assert torch.allclose(with_own - plain, 0.25 * smooth_l1_loss(own, gt, mask), atol=1e-5)


def test_disparity_weight_penalises_the_far_tail_that_sg_barely_sees():
    """A pixel at gt = 6 px with 5 % of its mass on a bin at 150 px: the soft-argmax is pulled by ~7 px.
    SG's own loss rises by only ~0.05 there; the disparity term makes the pull the dominant signal and
    pushes the far bin's logit down harder."""
    gt = torch.tensor([[[6.0]]])
    cfg0, cfg1 = SGConfig(max_disp=192), SGConfig(max_disp=192, disparity_weight=0.1)
    bins = cfg0.num_bins
    mask = valid_mask(cfg0, gt)
    q = sampling_gaussian(disparity_to_bin(gt, 16, "bilinear"), bins, 0.5)
    far = (150 + 16) // 4
    tail = 0.95 * q
    tail[:, far] += 0.05
    logits = torch.log(tail).requires_grad_(True)
    head = _expectation_head(torch.softmax(logits, 1))
    pull = (head.disparity - gt).abs().item()
    assert 6.5 < pull < 8.0
    rise = (head_loss(cfg0, head, gt, mask) - head_loss(cfg0, _expectation_head(q), gt, mask)).item()
    assert 0 < rise < 0.1
    g0, = torch.autograd.grad(head_loss(cfg0, head, gt, mask), logits, retain_graph=True)
    g1, = torch.autograd.grad(head_loss(cfg1, head, gt, mask), logits)
    assert g1[0, far].item() > 5 * g0[0, far].item() > 0  # gradient descent lowers the far logit, much faster


def test_disparity_weight_is_checked_kept_and_overridable(tmp_path):
    with pytest.raises(ValueError, match="SGConfig.disparity_weight must be >= 0"):
        SGConfig(disparity_weight=-0.1)
    with pytest.raises(ValueError, match="SGConfig.disparity_weight must be a number"):
        SGConfig(disparity_weight="0.1")
    cfg = SGConfig(disparity_weight=0.3)
    cfg.save_pretrained(tmp_path)
    assert SGConfig.from_pretrained(tmp_path).disparity_weight == 0.3
    assert SGConfig().disparity_weight == 0.0  # the paper's loss by default; older configs read as 0
    from sg_stereo.sampling_gaussian import LossSettings

    assert LossSettings(cfg, disparity_weight=0.0).disparity_weight == 0.0
    with pytest.raises(ValueError, match="disparity_weight must be >= 0"):
        LossSettings(cfg, disparity_weight=-1)


# --------------------------------------------------------------------------------------------------
# edge_weight: near-edge training pixels weigh more


def _step_scene():
    """Ground truth ``[1, 12, 24]``: 10 px left of column 12, 30 px right of it, and a hole (an occlusion)."""
    gt = torch.full((1, 12, 24), 10.0)
    gt[..., 12:] = 30.0
    gt[0, 2, 3] = float("nan")
    return gt


def test_pixel_weights_put_edge_weight_within_4_px_of_a_jump_or_a_hole():
    from sg_stereo.sampling_gaussian import pixel_weights

    gt = _step_scene()
    cfg = SGConfig(max_disp=48, d_ext=8, edge_weight=3.0)
    mask = valid_mask(cfg, gt)
    assert pixel_weights(SGConfig(max_disp=48, d_ext=8), gt, mask) is mask  # 1: the plain mean, untouched
    w = pixel_weights(cfg, gt, mask)
    assert w.dtype == torch.float32 and w.shape == gt.shape
    assert w[0, 2, 3] == 0  # no ground truth: no weight
    assert torch.all(w[0, :, 7:17] == 3.0)  # columns 11 and 12 are the edge; 4 px on either side
    assert torch.all(w[0, 8:, 17:] == 1.0) and torch.all(w[0, 8:, :7] == 1.0)  # far from the jump and the hole
    assert w[0, 7, 6] == 3.0 and w[0, 8, 6] == 1.0  # the hole's 4-neighbours (row 3) are edges: 4 px around them
    # a pixel beyond the valid range counts as missing, so its neighbours are near an edge
    gt2 = torch.full((1, 12, 24), 10.0)
    gt2[0, 6, 20] = 60.0
    w2 = pixel_weights(cfg, gt2, valid_mask(cfg, gt2))
    assert w2[0, 6, 20] == 0 and w2[0, 6, 16] == 3.0 and w2[0, 6, 14] == 1.0


def test_edge_weight_is_the_weighted_mean_of_the_edge_and_interior_losses():
    """``loss(w) = (w * n_e * L_e + n_i * L_i) / (w * n_e + n_i)`` with ``L_e``, ``L_i`` each region's plain loss."""
    from sg_stereo.metrics import edge_regions
    from sg_stereo.sampling_gaussian import pixel_weights

    gt = _step_scene()
    plain, weighted = (SGConfig(max_disp=48, d_ext=8, disparity_weight=0.1, edge_weight=w) for w in (1.0, 3.0))
    torch.manual_seed(0)
    head = _expectation_head(torch.softmax(torch.randn(1, plain.num_bins, 12, 24) * 3, 1))
    mask = valid_mask(plain, gt)
    regions = edge_regions(torch.where(mask, gt, torch.nan))
    n_e, n_i = regions["edge"].sum().item(), regions["interior"].sum().item()
    assert n_e > 0 and n_i > 0 and n_e + n_i == mask.sum().item()
    l_e, l_i = (head_loss(plain, head, gt, regions[k]).item() for k in ("edge", "interior"))
    assert abs(l_e - l_i) > 1e-3  # the two regions' losses differ, so the weighting is visible
    got = head_loss(weighted, head, gt, pixel_weights(weighted, gt, mask)).item()
    assert got == pytest.approx((3 * n_e * l_e + n_i * l_i) / (3 * n_e + n_i), rel=1e-5)
    assert head_loss(plain, head, gt, mask).item() == pytest.approx((n_e * l_e + n_i * l_i) / (n_e + n_i), rel=1e-5)
    # float weights of 0 / 1 are the bool mask
    assert head_loss(plain, head, gt, mask.float()).item() == pytest.approx(head_loss(plain, head, gt, mask).item(), rel=1e-6)


def test_edge_weight_reaches_the_model_loss_and_leaves_a_scene_without_edges_alone():
    from sg_stereo import SGStereoModel

    left, right = torch.rand(1, 3, 32, 64), torch.rand(1, 3, 32, 64)
    flat = torch.full((1, 32, 64), 12.0)
    step = flat.clone()
    step[..., 30:] = 24.0
    losses = {}
    for w in (1.0, 3.0):
        torch.manual_seed(0)
        model = SGStereoModel(SGConfig(backbone="msnet2d", max_disp=48, d_ext=8, edge_weight=w)).train()
        losses[w] = [model(left, right, disparity=gt).loss.item() for gt in (flat, step)]
    assert losses[3.0][0] == pytest.approx(losses[1.0][0], rel=1e-6)  # no edge: every weight is 1
    assert abs(losses[3.0][1] - losses[1.0][1]) > 1e-4


def test_edge_weight_is_checked_kept_and_overridable(tmp_path):
    with pytest.raises(ValueError, match="SGConfig.edge_weight must be > 0"):
        SGConfig(edge_weight=0)
    with pytest.raises(ValueError, match="SGConfig.edge_weight must be a number"):
        SGConfig(edge_weight="3")
    cfg = SGConfig(edge_weight=3.0)
    cfg.save_pretrained(tmp_path)
    assert SGConfig.from_pretrained(tmp_path).edge_weight == 3.0
    assert SGConfig().edge_weight == 1.0  # the paper's plain mean by default; older configs read as 1
    from sg_stereo.sampling_gaussian import LossSettings

    assert LossSettings(cfg, edge_weight=1.0).edge_weight == 1.0
    with pytest.raises(ValueError, match="edge_weight must be > 0"):
        LossSettings(cfg, edge_weight=-1)
