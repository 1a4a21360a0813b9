"""Shared stereo ops against naive reference loops, negative shifts included."""

import pytest
import torch
import torch.nn.functional as F

from sg_stereo.ops import (
    bin_disparities,
    bin_to_disparity,
    concat_volume,
    disparity_to_bin,
    gwc_volume,
    interlaced_volume,
    regress,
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


@pytest.mark.parametrize("shift0", [0, -3, 2])
def test_concat_volume_equals_naive_loop(shift0):
    torch.manual_seed(0)
    left, right = torch.randn(2, 5, 3, 11), torch.randn(2, 5, 3, 11)
    lv, rv = naive_pairs(left, right, 9, shift0)
    assert torch.equal(concat_volume(left, right, 9, shift0), torch.cat([lv, rv], 1))


@pytest.mark.parametrize("shift0", [0, -4])
def test_gwc_volume_equals_naive_loop(shift0):
    torch.manual_seed(1)
    left, right = torch.randn(2, 12, 3, 13), torch.randn(2, 12, 3, 13)
    lv, rv = naive_pairs(left, right, 10, shift0)
    expected = (lv * rv).view(2, 4, 3, 10, 3, 13).mean(2)
    got = gwc_volume(left, right, 10, 4, shift0)
    assert got.shape == (2, 4, 10, 3, 13)
    assert torch.allclose(got, expected, atol=1e-6)
    # chunking over shifts gives the same volume
    assert torch.allclose(gwc_volume(left, right, 10, 4, shift0, max_chunk_elements=1), got, atol=1e-7)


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
