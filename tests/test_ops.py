"""Shared stereo ops against naive reference loops, negative shifts included."""

import pytest
import torch
import torch.nn.functional as F

from sg_stereo import ops
from sg_stereo.ops import (
    bin_disparities,
    bin_to_disparity,
    concat_volume,
    disparity_to_bin,
    gwc_volume,
    interlaced_volume,
    moments,
    regress,
    regress_moments,
    shifted_right,
    uncertainty,
)


def naive_pairs(left, right, num_bins, shift0):
    """For every bin, the (left, right) feature pair at every column, zero where there is no partner."""
    b, c, h, w = left.shape
    lv = torch.zeros(b, c, num_bins, h, w, dtype=left.dtype)
    rv = torch.zeros_like(lv)
    for i in range(num_bins):
        s = shift0 + i
        for x in range(w):
            if 0 <= x - s < w:
                lv[:, :, i, :, x] = left[..., x]
                rv[:, :, i, :, x] = right[..., x - s]
    return lv, rv


@pytest.fixture(params=[False, True], ids=["direct", "traced"])
def volume_path(request, monkeypatch):
    """Run a test on both forms of the volumes: the per-shift writes (eager) and the slice-per-shift
    gathers they take under tracing (ONNX export)."""
    monkeypatch.setattr(ops, "_tracing", lambda: request.param)
    return request.param


@pytest.mark.parametrize("shift0", [0, -3, 2])
def test_concat_volume_equals_naive_loop(shift0, volume_path):
    torch.manual_seed(0)
    left, right = torch.randn(2, 5, 3, 11), torch.randn(2, 5, 3, 11)
    lv, rv = naive_pairs(left, right, 9, shift0)
    assert torch.equal(concat_volume(left, right, 9, shift0), torch.cat([lv, rv], 1))


@pytest.mark.parametrize("shift0", [0, -4])
def test_gwc_volume_equals_naive_loop(shift0, volume_path):
    torch.manual_seed(1)
    left, right = torch.randn(2, 12, 3, 13), torch.randn(2, 12, 3, 13)
    lv, rv = naive_pairs(left, right, 10, shift0)
    expected = (lv * rv).view(2, 4, 3, 10, 3, 13).mean(2)
    got = gwc_volume(left, right, 10, 4, shift0)
    assert got.shape == (2, 4, 10, 3, 13)
    assert torch.allclose(got, expected, atol=1e-6)
    # chunking over shifts (the traced form) gives the same volume
    assert torch.allclose(gwc_volume(left, right, 10, 4, shift0, max_chunk_elements=1), got, atol=1e-7)


@pytest.mark.parametrize("volume", ["gwc", "concat"])
def test_volume_forms_agree_in_value_and_gradient(volume, monkeypatch):
    """The per-shift writes and the gathered form give the same volume and the same gradients (training
    runs the first), also with shifts past the width (columns with no partner at all)."""
    torch.manual_seed(3)
    left0, right0 = torch.randn(2, 8, 3, 7, dtype=torch.float64), torch.randn(2, 8, 3, 7, dtype=torch.float64)
    weight = torch.randn(2, 4 if volume == "gwc" else 16, 10, 3, 7, dtype=torch.float64)
    results = []
    for traced in (False, True):
        monkeypatch.setattr(ops, "_tracing", lambda traced=traced: traced)
        left, right = left0.clone().requires_grad_(), right0.clone().requires_grad_()
        v = gwc_volume(left, right, 10, 4, -2) if volume == "gwc" else concat_volume(left, right, 10, -2)
        (v * weight).sum().backward()
        results.append((v.detach(), left.grad, right.grad))
    for a, b in zip(*results):
        torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-12)
    assert (results[0][0][:, :, -1] == 0).all()  # shift 7 = the width: no column has a partner


def test_official_zero_columns():
    left, right = torch.ones(1, 2, 1, 6), torch.ones(1, 2, 1, 6)
    v = concat_volume(left, right, 4, 0)
    for i in range(4):
        assert (v[0, :, i, 0, :i] == 0).all()
        assert (v[0, :, i, 0, i:] == 1).all()
    neg = gwc_volume(left, right, 3, 1, -2)  # shifts -2, -1, 0
    assert neg[0, 0, 0, 0].tolist() == [1, 1, 1, 1, 0, 0]
    assert neg[0, 0, 1, 0].tolist() == [1, 1, 1, 1, 1, 0]


@pytest.mark.parametrize("shift0", [0, -3])
def test_interlaced_volume_equals_naive_loop(shift0):
    torch.manual_seed(2)
    left, right = torch.randn(1, 3, 2, 9), torch.randn(1, 3, 2, 9)
    weights = torch.randn(6)
    calls = []

    def reduce(x):  # [B, 1, 2C, h, w'] -> [B, 1, h, w']: a fixed weighted sum plus a horizontal blur
        calls.append(x.shape[-1])
        y = (x[:, 0] * weights.view(1, 6, 1, 1)).sum(1, keepdim=True)
        return F.avg_pool2d(y, (1, 3), stride=1, padding=(0, 1), count_include_pad=True)

    got = interlaced_volume(left, right, 6, shift0, reduce)
    expected = torch.zeros(1, 6, 2, 9)
    for i in range(6):
        s = shift0 + i
        cols = [x for x in range(9) if 0 <= x - s < 9]
        a = left[..., cols]
        r = right[..., [x - s for x in cols]]
        inter = torch.empty(1, 6, 2, len(cols))
        inter[:, 0::2], inter[:, 1::2] = a, r
        y = (inter * weights.view(1, 6, 1, 1)).sum(1, keepdim=True)
        expected[:, i, :, cols] = F.avg_pool2d(y, (1, 3), stride=1, padding=(0, 1))[:, 0]
    assert torch.allclose(got, expected, atol=1e-6)
    assert calls == [9 - abs(shift0 + i) for i in range(6)]  # cropped first, then reduced


def test_shifted_right_reads_the_right_columns():
    right = torch.arange(5.0).view(1, 1, 1, 5)
    out = shifted_right(right, 3, -1)  # shifts -1, 0, 1
    assert out[0, 0, 0, 0].tolist() == [1, 2, 3, 4, 0]
    assert out[0, 0, 1, 0].tolist() == [0, 1, 2, 3, 4]
    assert out[0, 0, 2, 0].tolist() == [0, 0, 1, 2, 3]


def test_bin_mapping_round_trip():
    d = torch.tensor([-16.0, 0.0, 3.5, 191.0])
    for mode in ("bilinear", "trilinear"):
        assert torch.allclose(bin_to_disparity(disparity_to_bin(d, 16, mode), 16, mode), d)
    assert bin_disparities(56, 16, "bilinear")[:3].tolist() == [-16, -12, -8]
    assert bin_disparities(56, 16, "trilinear")[[0, -1]].tolist() == [-16, 207]
    assert disparity_to_bin(torch.tensor(0.0), 16, "bilinear").item() == 4.0


def test_trilinear_regression_with_no_extension_is_the_plain_soft_argmax():
    torch.manual_seed(3)
    logits = torch.randn(2, 48, 4, 8)
    reg = regress(logits, (16, 32), "trilinear", 0)
    up = F.interpolate(logits.unsqueeze(1), size=(192, 16, 32), mode="trilinear", align_corners=False).squeeze(1)
    p = F.softmax(up, 1)
    expected = torch.sum(p * torch.arange(192.0).view(1, 192, 1, 1), 1)
    torch.testing.assert_close(reg.disparity, expected, rtol=1e-6, atol=1e-5)  # the formula, not the same ops
    assert reg.probability.shape == (2, 192, 16, 32)


@pytest.mark.parametrize("interpolation, d_ext, bins, rows, exact", [
    ("trilinear", 0, 48, 32, False), ("trilinear", 16, 12, 8, False), ("bilinear", 16, 56, 32, True),
    ("bilinear", 0, 7, 4, False)])
def test_banded_regression_equals_the_whole_image(interpolation, d_ext, bins, rows, exact):
    """``regress_moments`` (bands of rows; trilinear as bilinear + a matrix product over the bins) gives
    the disparity and std of ``regress``'s whole-image distribution: float64 to 1e-12 px, float32 to float
    rounding, and bit for bit at the SG configuration's 56 bilinear bins (the same operations; with very
    few bins the reductions' vector tails differ between the band and the whole image)."""
    torch.manual_seed(7)
    logits = (3 * torch.randn(2, bins, 11, 9, dtype=torch.float64))
    size = (44, 36)
    for dtype in (torch.float64, torch.float32):
        x = logits.to(dtype)
        whole = regress(x, size, interpolation, d_ext)
        std = uncertainty(whole.probability, whole.bin_values)
        disparity, banded_std = regress_moments(x, size, interpolation, d_ext, rows_per_chunk=rows)
        assert disparity.shape == std.shape == banded_std.shape == (2, 44, 36)
        if dtype == torch.float64:
            torch.testing.assert_close(disparity, whole.disparity, rtol=0, atol=1e-12)
            torch.testing.assert_close(banded_std, std, rtol=0, atol=1e-12)
        elif exact:
            assert torch.equal(disparity, whole.disparity) and torch.equal(banded_std, std)
        else:
            torch.testing.assert_close(disparity, whole.disparity, rtol=0, atol=1e-4)
            torch.testing.assert_close(banded_std, std, rtol=0, atol=1e-4)
    with pytest.raises(ValueError, match="4 x the logits"):
        regress_moments(logits, (40, 36), interpolation, d_ext)


def test_moments_are_the_mean_and_std_of_the_distribution():
    """``moments`` against a per-pixel loop in float64, the in-place path (the banded inference) equal to the
    out-of-place one (autograd, ONNX export), and gradients through the mean and the std."""
    torch.manual_seed(3)
    p = torch.softmax(2 * torch.randn(2, 14, 3, 5, dtype=torch.float64), 1)
    values = bin_disparities(14, 16, "bilinear", dtype=torch.float64)
    with torch.no_grad():
        mean, std = moments(p, values, in_place=True)
    for b in range(2):
        for y in range(3):
            for x in range(5):
                q = p[b, :, y, x]
                m = float((q * values).sum())
                assert abs(mean[b, y, x].item() - m) < 1e-12
                assert abs(std[b, y, x].item() - float((q * (values - m) ** 2).sum()) ** 0.5) < 1e-12
    torch.testing.assert_close(mean, ops.expectation(p, values), rtol=0, atol=1e-12)
    torch.testing.assert_close(std, uncertainty(p, values), rtol=0, atol=1e-12)
    leaf = p.clone().requires_grad_(True)
    g_mean, g_std = moments(leaf, values)
    torch.testing.assert_close(g_mean.detach(), mean, rtol=0, atol=1e-12)
    torch.testing.assert_close(g_std.detach(), std, rtol=0, atol=1e-12)
    (g_mean.sum() + g_std.sum()).backward()
    assert leaf.grad is not None and torch.isfinite(leaf.grad).all() and leaf.grad.abs().sum() > 0


@pytest.mark.parametrize("n_in", [3, 12, 48, 56])
def test_linear_upsampling_matrix_is_interpolate(n_in):
    """The bins' interpolation matrix reproduces ``F.interpolate(mode="linear", align_corners=False)`` x4."""
    from sg_stereo.ops import _linear_upsampling_matrix

    x = torch.randn(5, n_in, dtype=torch.float64)
    expected = F.interpolate(x.unsqueeze(1), size=4 * n_in, mode="linear", align_corners=False).squeeze(1)
    got = x @ _linear_upsampling_matrix(n_in, 4 * n_in, torch.float64).T
    torch.testing.assert_close(got, expected, rtol=0, atol=1e-14)
    assert torch.allclose(_linear_upsampling_matrix(n_in, 4 * n_in, torch.float64).sum(1), torch.ones(4 * n_in, dtype=torch.float64))


def test_bilinear_regression_keeps_the_quarter_bins():
    logits = torch.full((1, 56, 2, 2), -50.0)
    logits[:, 10] = 50.0  # bin 10 = 4 * 10 - 16 = 24 px
    reg = regress(logits, (8, 8), "bilinear", 16)
    assert reg.probability.shape == (1, 56, 8, 8)
    assert torch.allclose(reg.probability.sum(1), torch.ones(1, 8, 8))
    assert torch.allclose(reg.disparity, torch.full((1, 8, 8), 24.0))
    assert torch.allclose(uncertainty(reg.probability, reg.bin_values), torch.zeros(1, 8, 8), atol=1e-3)


def test_uncertainty_is_the_standard_deviation():
    p = torch.zeros(1, 4, 1, 1)
    p[0, 1], p[0, 3] = 0.5, 0.5
    values = torch.tensor([0.0, 4.0, 8.0, 12.0])  # two modes 8 px apart: std 4 px
    assert uncertainty(p, values).item() == pytest.approx(4.0)
