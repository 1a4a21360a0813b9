"""Tests of sg_stereo.image_processing (normalise, pad, unpad, StereoImageProcessor) and of the checks
of the inference options (each done once per call)."""

from __future__ import annotations


import numpy as np
import pytest
import torch

import sg_stereo.inference.images as images_module
import sg_stereo.inference.predictor as predictor_module
import sg_stereo.inference.visualize as visualize_module
from sg_stereo import SGConfig, SGStereoModel
from sg_stereo.image_processing import (
    Padding,
    StereoImageProcessor,
    denormalize,
    normalize,
    pad,
    padded_size,
    unpad,
)
from sg_stereo.inference import StereoPredictor, disparity_to_depth


def test_padded_size_and_minimum():
    assert padded_size(21, 37, 16) == (32, 48)
    assert padded_size(32, 48, 16) == (32, 48)
    assert padded_size(20, 300, 16, least=256) == (256, 304)


@pytest.mark.parametrize("mode", ["replicate", "zeros"])
def test_pad_top_right_and_unpad(mode):
    x = torch.arange(2 * 3 * 5 * 7, dtype=torch.float32).view(2, 3, 5, 7) + 1
    padded, padding = pad(x, 4, mode=mode)
    assert padding == Padding(top=3, right=1) == (3, 1)
    assert padded.shape == (2, 3, 8, 8)
    torch.testing.assert_close(padded[:, :, 3:, :7], x)  # the image sits bottom-left
    if mode == "zeros":
        assert padded[:, :, :3].abs().max() == 0 and padded[:, :, :, 7:].abs().max() == 0
    else:
        torch.testing.assert_close(padded[:, :, :3, :7], x[:, :, :1].expand(-1, -1, 3, -1))
        torch.testing.assert_close(padded[:, :, 3:, 7], x[:, :, :, -1])
    torch.testing.assert_close(unpad(padded, padding), x)
    torch.testing.assert_close(unpad(padded[:, 0], padding), x[:, 0])  # any leading dimensions
    same, none = pad(x[:, :, :4, :4], 4, mode=mode)
    assert none == (0, 0) and same.shape == (2, 3, 4, 4)
    with pytest.raises(ValueError, match="padding_mode must be one of"):
        pad(x, 4, mode="reflect")


def test_normalize_lives_here_and_in_data():
    from sg_stereo.data import normalize as data_normalize

    assert data_normalize is normalize
    x = torch.rand(1, 3, 4, 5) * 255
    torch.testing.assert_close(denormalize(normalize(x)), x, atol=1e-3, rtol=0)
    with pytest.raises(ValueError, match="normalize: mode must be one of"):
        normalize(x, "unit")


def test_processor_preprocess_postprocess():
    proc = StereoImageProcessor("imagenet", input_multiple=16, padding_mode="zeros")
    left, right = torch.rand(2, 3, 21, 37) * 255, torch.rand(2, 3, 21, 37) * 255
    lx, rx, padding = proc.preprocess(left, right, dtype=torch.float64)
    assert lx.shape == rx.shape == (2, 3, 32, 48) and lx.dtype == torch.float64
    assert padding == (11, 11)
    torch.testing.assert_close(proc.postprocess(lx, padding), normalize(left).double())
    assert proc.postprocess(rx, padding).shape == (2, 3, 21, 37)
    raw, _, _ = StereoImageProcessor("0-255", 16)(left[0], right[0])  # [3, H, W] pairs too
    torch.testing.assert_close(raw[0, :, 11:, :37], left[0])
    assert "zeros" in repr(proc)
    with pytest.raises(ValueError, match="left and right differ in shape"):
        proc.preprocess(left, right[:, :, :20])
    with pytest.raises(ValueError, match="input_multiple must be an integer"):
        StereoImageProcessor(input_multiple=0)
    with pytest.raises(ValueError, match="mode must be one of"):
        StereoImageProcessor("unit")


def test_processor_from_model_and_min_input_size():
    model = SGStereoModel(SGConfig(backbone="gwcnet-g", max_disp=16))
    proc = StereoImageProcessor.from_model(model, padding_mode="zeros")
    assert proc.to_dict() == {"normalization": model.config.normalization, "input_multiple": model.config.input_multiple,
                              "min_input_size": 0, "padding_mode": "zeros"}
    assert StereoPredictor(model).processor.padding_mode == "replicate"
    psmnet = SGStereoModel(SGConfig(backbone="psmnet", max_disp=16))
    assert StereoImageProcessor.from_model(psmnet).min_input_size == 256
    assert StereoPredictor(psmnet).padded_size(20, 20) == (256, 256)


def test_options_are_checked_once_per_call(monkeypatch):
    calls = {"colormap": 0, "value_range": 0}

    def counting(name, check):
        def wrapped(value):
            calls[name] += 1
            return check(value)
        return wrapped

    monkeypatch.setattr(visualize_module, "check_colormap", counting("colormap", visualize_module.check_colormap))
    monkeypatch.setattr(images_module, "check_value_range", counting("value_range", images_module.check_value_range))
    monkeypatch.setattr(predictor_module, "check_value_range", images_module.check_value_range)
    torch.manual_seed(0)
    predictor = StereoPredictor(SGStereoModel(SGConfig(backbone="gwcnet-g", max_disp=16)).eval())
    img = np.zeros((16, 16, 3), np.uint8)
    results = predictor.predict([img] * 3, [img] * 3, focal_length=[1.0, 2.0, 4.0], baseline=1.0, colormap="magma")
    assert calls == {"colormap": 1, "value_range": 1}
    assert len(results) == 3
    for r, f in zip(results, (1.0, 2.0, 4.0)):
        np.testing.assert_array_equal(r.depth, disparity_to_depth(r.disparity, f, 1.0))
    with pytest.raises(ValueError, match="baseline must be a positive"):
        predictor.predict([img] * 2, [img] * 2, focal_length=1.0, baseline=[1.0, -1.0])


@pytest.mark.parametrize("mode", ["imagenet", "0-255"])
def test_numpy_normalisation_of_the_data_path_equals_normalize(mode):
    from sg_stereo.image_processing import normalize_hwc

    image = np.random.default_rng(0).integers(0, 256, (5, 7, 3), dtype=np.uint8)
    ours = normalize_hwc(image, mode)
    assert ours.shape == (3, 5, 7)
    assert ours.dtype == torch.float32
    torch.testing.assert_close(ours, normalize(torch.from_numpy(image).permute(2, 0, 1), mode), atol=1e-5, rtol=0)
