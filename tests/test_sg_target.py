"""The unbiased Sampling-Gaussian target (``SGConfig.sg_target = "unbiased"``).

The sampled target's mean is off its centre (sampling at integer bins, truncation at the range ends);
the unbiased target is re-centred so that its mean is the ground truth. These tests pin the mean to
``1e-5`` bins in float64 over the whole range, check that the default target did not change, and that
the config field validates, round-trips and reaches the loss.
"""

from __future__ import annotations

import json

import pytest
import torch

from sg_stereo import SGConfig
from sg_stereo.ops import Regression, bin_disparities, disparity_to_bin
from sg_stereo.sampling_gaussian import (
    head_loss,
    sampling_gaussian,
    target_mean,
    unbiased_center,
    valid_mask,
)

pytestmark = pytest.mark.usefixtures("single_thread")

SIGMAS = (0.3, 0.5, 1.0, 2.0)
MARGIN = 1e-3  # bins kept from the range ends (the mean of a target *at* an end is unreachable)


def old_sampling_gaussian(mu: torch.Tensor, num_bins: int, sigma: float) -> torch.Tensor:
    """The target as it was before ``sg_target`` existed (the formula, restated)."""
    mu = torch.where(torch.isfinite(mu), mu, torch.zeros_like(mu))
    i = torch.arange(num_bins, dtype=mu.dtype).view(1, -1, 1, 1)
    d = i - mu.unsqueeze(1)
    return torch.softmax(-(d * d) / (2.0 * sigma * sigma), dim=1)


def _grid(num_bins: int, dtype, n: int = 4001) -> torch.Tensor:
    return torch.linspace(MARGIN, num_bins - 1 - MARGIN, n, dtype=dtype).view(1, 1, -1)


# (dtype, tolerance on q's sum, tolerance on the mean in bins): float32's resolution of the centre
# (~1.5e-5 at bin 200) and of the softmax bound its error
PRECISIONS = [(torch.float64, 1e-12, 1e-5), (torch.float32, 1e-5, 1e-4)]


@pytest.mark.parametrize("dtype, sum_tol, mean_tol", PRECISIONS)
@pytest.mark.parametrize("num_bins", [56, 224])  # bilinear (quarter bins) and trilinear (full bins) of max_disp 192
@pytest.mark.parametrize("sigma", SIGMAS)
def test_unbiased_mean_is_mu_over_the_whole_range(sigma, num_bins, dtype, sum_tol, mean_tol):
    mu = _grid(num_bins, dtype)
    q = sampling_gaussian(mu, num_bins, sigma, target="unbiased")
    assert q.dtype == dtype
    assert (q >= 0).all()
    assert torch.allclose(q.sum(1), torch.ones_like(mu), atol=sum_tol)
    assert (target_mean(q.double()) - mu.double()).abs().max().item() < mean_tol
    # the sampled target on the same grid is far off (end truncation), so the check has teeth
    assert (target_mean(sampling_gaussian(mu, num_bins, sigma).double()) - mu.double()).abs().max().item() > 0.1


def test_sampled_bias_at_sigma_half_mid_bin():
    # Mid-way between bins the sampled target's mean is symmetric (no bias); the largest bias, 2.26e-2
    # bins at sigma 0.5, is at a quarter bin. The unbiased target removes it.
    mu = torch.linspace(20.0, 21.0, 401, dtype=torch.float64).view(1, 1, -1)
    bias = (target_mean(sampling_gaussian(mu, 56, 0.5)) - mu).abs().max().item()
    assert 2.2e-2 < bias < 2.3e-2
    fixed = (target_mean(sampling_gaussian(mu, 56, 0.5, "unbiased")) - mu).abs().max().item()
    assert fixed < 1e-10


def test_center_moves_outward_near_the_ends():
    # Truncation pulls the sampled mean inward, so the unbiased centre lies outside mu near the ends.
    mu = torch.tensor([[[0.3, 54.7]]], dtype=torch.float64)
    c = unbiased_center(mu, 56, 0.5)
    assert c[0, 0, 0] < 0.3 and c[0, 0, 1] > 54.7
    # in the interior, at a bin or mid-way, the sampled target is already unbiased: c == mu
    mid = torch.tensor([[[20.0, 20.5]]], dtype=torch.float64)
    assert torch.allclose(unbiased_center(mid, 56, 0.5), mid, atol=1e-10)


def test_out_of_range_and_masked_mu_are_clamped_and_finite():
    mu = torch.tensor([[[-5.0, 0.0, 55.0, 80.0, float("nan"), float("inf")]]], dtype=torch.float64)
    q = sampling_gaussian(mu, 56, 0.5, "unbiased")
    assert torch.isfinite(q).all()
    m = target_mean(q)[0, 0]
    # clamped into the range: the target sits (1e-6 bins inside) at the nearest end; non-finite -> 0
    expected = torch.tensor([0.0, 0.0, 55.0, 55.0, 0.0, 0.0], dtype=torch.float64)
    assert torch.allclose(m, expected, atol=1e-5)


def test_derivative_of_the_mean_is_var_over_sigma_squared():
    # d mean / dc = Var_q(i) / sigma^2: autograd through the target at the centre c.
    sigma = 0.7
    c = torch.tensor([[[3.3, 20.25, 54.6]]], dtype=torch.float64, requires_grad=True)
    q = sampling_gaussian(c, 56, sigma)
    m = target_mean(q)
    (grad,) = torch.autograd.grad(m.sum(), c)
    i = torch.arange(56, dtype=torch.float64).view(1, -1, 1, 1)
    var = (q * (i - m.unsqueeze(1)) ** 2).sum(1)
    assert torch.allclose(grad, (var / sigma**2).detach(), atol=1e-10)


def test_solver_needs_few_steps_at_the_default_sigma():
    """At sigma 0.5, 8 steps bring the target's mean within 1e-10 bins of mu over the whole range (about 3
    are needed); one step does not (so the cap is what is measured, not a solver that returns its start)."""
    mu = _grid(56, torch.float64, 1001)

    def error(max_iter: int) -> float:
        c = unbiased_center(mu, 56, 0.5, max_iter=max_iter)
        return (target_mean(sampling_gaussian(c, 56, 0.5)) - mu).abs().max().item()

    assert error(8) < 1e-10
    assert error(1) > 1e-4


def test_sampled_default_is_unchanged():
    torch.manual_seed(0)
    for dtype in (torch.float32, torch.float64):
        mu = (torch.rand(2, 3, 5, dtype=dtype) * 70 - 7)
        mu[0, 0, 0] = float("nan")
        for sigma in SIGMAS:
            old = old_sampling_gaussian(mu, 56, sigma)
            # the formula restated, not the same ops: equal to float rounding
            torch.testing.assert_close(sampling_gaussian(mu, 56, sigma), old, rtol=1e-6, atol=1e-7)
            torch.testing.assert_close(sampling_gaussian(mu, 56, sigma, "sampled"), old, rtol=1e-6, atol=1e-7)
    with pytest.raises(ValueError, match="target"):
        sampling_gaussian(torch.zeros(1, 1, 1), 56, 0.5, "biased")


def test_config_field_validates_and_round_trips(tmp_path):
    assert SGConfig().sg_target == "sampled"
    with pytest.raises(ValueError, match=r"sg_target.*\['sampled', 'unbiased'\]"):
        SGConfig(sg_target="exact")
    c = SGConfig(sg_target="unbiased")
    c.save_pretrained(tmp_path)
    assert json.loads((tmp_path / "config.json").read_text())["sg_target"] == "unbiased"
    back = SGConfig.from_pretrained(tmp_path)
    assert back.sg_target == "unbiased"
    with pytest.raises(ValueError, match="sg_target"):
        SGConfig.from_pretrained(tmp_path, sg_target="nope")
    # a config.json written before the field existed loads with the default
    data = json.loads((tmp_path / "config.json").read_text())
    del data["sg_target"]
    (tmp_path / "config.json").write_text(json.dumps(data))
    assert SGConfig.from_pretrained(tmp_path).sg_target == "sampled"


def _head(logits: torch.Tensor) -> Regression:
    p = torch.softmax(logits, 1)
    values = bin_disparities(logits.shape[1], 16, "bilinear")
    return Regression(p, torch.log_softmax(logits, 1), (p * values.view(1, -1, 1, 1)).sum(1), values)


@pytest.mark.parametrize("loss", ["sg", "l1", "ce"])
def test_unbiased_loss_runs_and_backpropagates(loss):
    gt = torch.tensor([[[1.0, 37.3, 101.5], [190.5, 0.0, 250.0]]])  # 0 and 250 are masked out
    cfg_u = SGConfig(loss=loss, sg_target="unbiased")
    cfg_s = SGConfig(loss=loss)
    mask = valid_mask(cfg_u, gt)
    logits = torch.randn(1, 56, 2, 3, requires_grad=True)
    lu = head_loss(cfg_u, _head(logits), gt, mask)
    assert torch.isfinite(lu)
    (grad,) = torch.autograd.grad(lu, logits)
    assert torch.isfinite(grad).all() and grad.abs().sum() > 0
    assert grad[0, :, 1, 1].abs().sum() == 0  # masked pixel
    # the unbiased target differs from the sampled one (near the ends: 1 px and 190.5 px)
    ls = head_loss(cfg_s, _head(logits), gt, mask)
    assert not torch.allclose(lu, ls)
    # and it is the minimiser: the SG loss at p = q_unbiased is -sg_lambda
    if loss == "sg":
        q = sampling_gaussian(disparity_to_bin(gt, 16, "bilinear"), 56, 0.5, "unbiased")
        at_target = head_loss(cfg_u, Regression(q, None, gt, bin_disparities(56, 16, "bilinear")), gt, mask)
        assert abs(at_target.item() + 0.5) < 1e-5
