"""Tests of sg_stereo.inference (StereoPredictor / predict), the stereo-matching pipeline and scripts/predict.py.

Two kinds of models keep the tests fast on a small CPU:

* ``gwc``: a real, randomly initialised GwcNet-g (``max_disp=16``) on tiny odd-sized images (21x37,
  padded to 32x48), for the checks that must go through a real backbone and ``save_pretrained``;
* ``cheap``: an ``SGStereoModel`` whose backbone is replaced by a one-convolution stand-in (so the
  full model forward -- input checks, regression, distribution -- still runs), for the KITTI-size
  375x1242 check and the many input-handling checks.
"""

from __future__ import annotations

import contextlib

import importlib.util
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
import torch.nn.functional as F
from torch import nn

from sg_stereo import SGConfig, SGStereoModel
from sg_stereo.backbones import BackboneOutput
from sg_stereo.image_processing import StereoImageProcessor
from sg_stereo.inference import (
    COLORMAPS,
    PredictionResult,
    StereoPredictor,
    colorize,
    disparity_to_depth,
    load_image,
    predict,
)
from sg_stereo.ops import uncertainty
from sg_stereo.optimization import OneDNNConv3d, OneDNNConvTranspose3d

REPO = Path(__file__).resolve().parents[1]
MEAN = torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1)
STD = torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1)

pytestmark = pytest.mark.usefixtures("single_thread")


class CheapBackbone(nn.Module):
    """Stand-in backbone: quarter-resolution logits from one 3x3 convolution of both pooled images."""

    training_only_modules = ()
    min_input_size = 0

    def __init__(self, config: SGConfig) -> None:
        super().__init__()
        self.proj = nn.Conv2d(6, config.num_bins, 3, padding=1)
        self.seen: tuple[torch.Tensor, torch.Tensor] | None = None

    def forward(self, left: torch.Tensor, right: torch.Tensor) -> BackboneOutput:
        self.seen = (left.clone(), right.clone())
        x = torch.cat([F.avg_pool2d(left, 4), F.avg_pool2d(right, 4)], 1)
        return BackboneOutput(logits=(3.0 * self.proj(x),))

    def init_weights(self, module: nn.Module) -> None:
        pass


def make_cheap(seed: int = 0, **config) -> SGStereoModel:
    torch.manual_seed(seed)
    model = SGStereoModel(SGConfig(backbone="gwcnet-g", max_disp=16, **config))
    model.backbone = CheapBackbone(model.config)
    return model.eval()


def rand_pair(h: int, w: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    left = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    right = np.roll(left, -3, axis=1)  # a 3 px disparity, roughly
    return left, right


def reference_forward(model: SGStereoModel, left: np.ndarray, right: np.ndarray, mode: str = "replicate"):
    """The model on the top/right padded, ImageNet-normalised pair, cropped back: (disparity, std)."""
    h, w = left.shape[:2]
    m = model.config.input_multiple
    ph, pw = math.ceil(h / m) * m, math.ceil(w / m) * m
    xs = []
    for img in (left, right):
        x = torch.from_numpy(img).permute(2, 0, 1)[None].float()
        x = (x / 255.0 - MEAN) / STD
        if mode == "replicate":
            x = F.pad(x, (0, pw - w, ph - h, 0), mode="replicate")
        else:
            x = F.pad(x, (0, pw - w, ph - h, 0), value=0.0)
        xs.append(x)
    with torch.no_grad():
        out = model(*xs)
    top = ph - h
    disp = out.disparity[0, top:, :w]
    std = uncertainty(out.probability[:, :, top:, :w], out.bin_values)[0]
    return disp.numpy(), std.numpy()


@pytest.fixture(scope="module")
def gwc() -> SGStereoModel:
    torch.manual_seed(0)
    return SGStereoModel(SGConfig(backbone="gwcnet-g", max_disp=16)).eval()


@pytest.fixture(scope="module")
def gwc_dir(gwc, tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("gwc_model")
    gwc.save_pretrained(d)
    return d


@pytest.fixture(scope="module")
def cheap() -> SGStereoModel:
    return make_cheap()


@pytest.fixture(scope="module")
def pair():
    return rand_pair(21, 37, seed=1)


@pytest.fixture(scope="module")
def gwc_single(gwc, pair) -> PredictionResult:
    return predict(*pair, model=gwc)


# ------------------------------------------------------------------------------ input_scale
@pytest.mark.parametrize("scale", [2.0, 1.5, 0.5])
def test_input_scale_runs_the_resized_pair_and_brings_the_maps_back(cheap, scale):
    left, right = rand_pair(40, 56, seed=3)
    predictor = StereoPredictor(cheap, input_scale=scale, optimize=False)
    res = predictor.predict(left, right)
    size = (round(40 * scale), round(56 * scale))
    assert tuple(cheap.backbone.seen[0].shape[-2:]) == predictor.padded_size(*size)  # the resized pair, padded
    as_batch = lambda a: torch.from_numpy(a).permute(2, 0, 1)[None].float()  # noqa: E731
    mode = dict(mode="bicubic", align_corners=False) if scale > 1 else dict(mode="area")
    lx, rx = (F.interpolate(as_batch(a), size=size, **mode).clamp(0, 255) for a in (left, right))
    disp, unc = StereoPredictor(cheap, optimize=False).infer(lx, rx)
    back = lambda m: F.interpolate(m[:, None], size=(40, 56), mode="bilinear", align_corners=False)[0, 0] / scale  # noqa: E731
    assert res.disparity.shape == res.uncertainty.shape == (40, 56)
    np.testing.assert_allclose(res.disparity, back(disp).numpy(), atol=1e-4)
    np.testing.assert_allclose(res.uncertainty, back(unc).numpy(), atol=1e-4)


def test_input_scale_divides_the_networks_disparity_by_the_factor():
    model = make_cheap()
    with torch.no_grad():  # a network that answers bin 6 (8 px, with d_ext 16) everywhere, whatever the images
        model.backbone.proj.weight.zero_()
        model.backbone.proj.bias.zero_()
        model.backbone.proj.bias[6] = 10.0
    left, right = rand_pair(32, 48, seed=4)
    plain = StereoPredictor(model, optimize=False).predict(left, right).disparity
    np.testing.assert_allclose(plain, 8.0, atol=1e-3)
    np.testing.assert_allclose(StereoPredictor(model, input_scale=2, optimize=False).predict(left, right).disparity, 4.0,
                               atol=1e-3)
    # a narrow image: 5 columns at 0.5 become round(2.5) = 2, so the network saw the pair 0.4 times as wide
    narrow = rand_pair(32, 5, seed=5)
    np.testing.assert_allclose(StereoPredictor(model, input_scale=0.5, optimize=False).predict(*narrow).disparity,
                               8.0 / 0.4, atol=1e-2)
    assert "input_scale=2" in repr(StereoPredictor(model, input_scale=2))
    assert "input_scale" not in repr(StereoPredictor(model))


def test_auto_input_scale_takes_the_upscaled_pass_only_where_both_passes_are_within_its_reach(monkeypatch):
    model = SGStereoModel(SGConfig(backbone="gwcnet-g", max_disp=48))  # the upscaled pass reaches 48 / 1.5 = 32 px:
    model.backbone = CheapBackbone(model.config)  # auto trusts it below 0.9 * 32 = 28.8 px
    predictor = StereoPredictor(model, input_scale="auto", optimize=False)
    assert predictor.input_scale == "auto" and "input_scale='auto'" in repr(predictor)
    sizes = []

    def fake(left, right):  # the pair's own pass answers 10 px on the left half and 40 px on the right half
        h, w = left.shape[-2:]
        sizes.append((h, w))
        if (h, w) == (32, 48):
            d = torch.full((1, h, w), 10.0)
            d[..., w // 2:] = 40.0
            return d, torch.full((1, h, w), 1.0)
        d = torch.full((1, h, w), 1.5 * 11.0)  # the upscaled pass: 11 px once brought back, 31 px in the top two rows
        d[:, :3] = 1.5 * 31.0
        return d, torch.full((1, h, w), 1.5 * 2.0)

    monkeypatch.setattr(predictor, "_infer_at_size", fake)
    res = predictor.predict(*rand_pair(32, 48, seed=6))
    assert sizes == [(32, 48), (48, 72)]
    expected = np.full((32, 48), 11.0, dtype=np.float32)
    expected[:, 24:] = 40.0  # beyond the upscaled reach: the pair's own pass
    expected[:2, :24] = 10.0  # the upscaled pass beyond its reach: the pair's own pass
    np.testing.assert_allclose(res.disparity, expected, atol=1e-3)
    unc = np.where(expected == 11.0, 2.0, 1.0)
    np.testing.assert_allclose(res.uncertainty, unc, atol=1e-3)

    # nothing within the upscaled reach: the upscaled pass is not run at all
    sizes.clear()
    monkeypatch.setattr(predictor, "_infer_at_size", lambda l, r: (sizes.append(tuple(l.shape[-2:])) or
                                                                   (torch.full((1, 32, 48), 40.0), torch.ones(1, 32, 48))))
    np.testing.assert_allclose(predictor.predict(*rand_pair(32, 48, seed=6)).disparity, 40.0)
    assert sizes == [(32, 48)]


def test_auto_input_scale_runs_end_to_end_and_matches_its_two_passes(cheap):
    left, right = rand_pair(40, 56, seed=7)
    auto = StereoPredictor(cheap, input_scale="auto", optimize=False).predict(left, right).disparity
    plain = StereoPredictor(cheap, optimize=False).predict(left, right).disparity
    fine = StereoPredictor(cheap, input_scale=1.5, optimize=False).predict(left, right).disparity
    limit = 0.9 * cheap.config.max_disp / 1.5
    np.testing.assert_allclose(auto, np.where((plain <= limit) & (fine <= limit), fine, plain), atol=1e-5)


@pytest.mark.parametrize("bad", [0, 0.1, 5, True, "2", None, "Auto"])
def test_bad_input_scale_is_refused(cheap, bad):
    with pytest.raises(ValueError, match="input_scale"):
        StereoPredictor(cheap, input_scale=bad)


# ------------------------------------------------------------------------------ padding, sizes
def test_odd_size_equals_padded_forward_cropped(gwc, pair, gwc_single):
    res = gwc_single
    assert isinstance(res, PredictionResult)
    assert res.disparity.shape == (21, 37)
    assert res.disparity.dtype == np.float32
    assert res.uncertainty.shape == (21, 37)
    assert res.uncertainty.dtype == np.float32
    assert res.colored.shape == (21, 37, 3)
    assert res.colored.dtype == np.uint8
    assert res.depth is None
    disp, std = reference_forward(gwc, *pair)
    np.testing.assert_allclose(res.disparity, disp, atol=1e-5, rtol=0)
    np.testing.assert_allclose(res.uncertainty, std, atol=1e-5, rtol=0)
    assert (res.uncertainty >= 0).all()
    assert not gwc.training


@pytest.mark.parametrize("mode", ["replicate", "zeros"])
def test_kitti_size_375x1242(cheap, mode):
    left, right = rand_pair(375, 1242, seed=2)
    res = StereoPredictor(cheap, padding_mode=mode, optimize=False).predict(left, right)  # inspect the network input
    assert res.disparity.shape == (375, 1242)
    assert tuple(cheap.backbone.seen[0].shape) == (1, 3, 384, 1248)
    disp, std = reference_forward(cheap, left, right, mode)
    np.testing.assert_allclose(res.disparity, disp, atol=1e-5, rtol=0)
    np.testing.assert_allclose(res.uncertainty, std, atol=1e-5, rtol=0)


def test_min_input_size_padding(cheap, monkeypatch):
    # the minimum input size is a property of the config (SGConfig.min_input_size)
    monkeypatch.setattr(type(cheap.config), "min_input_size", property(lambda self: 40), raising=False)
    assert StereoImageProcessor.from_model(cheap).min_input_size == 40
    predictor = StereoPredictor(cheap, optimize=False)  # inspect the network input
    assert predictor.padded_size(33, 50) == (48, 64)
    assert predictor.padded_size(20, 20) == (48, 48)
    res = predictor.predict(*rand_pair(20, 20, 3))
    assert res.disparity.shape == (20, 20)
    assert tuple(cheap.backbone.seen[0].shape[-2:]) == (48, 48)


def test_padding_is_top_right_and_normalised(cheap):
    left, right = rand_pair(30, 40, 4)
    StereoPredictor(cheap, padding_mode="zeros", optimize=False).predict(left, right)
    seen = cheap.backbone.seen[0][0]
    assert seen.shape == (3, 32, 48)
    expected = (torch.from_numpy(left).permute(2, 0, 1).float() / 255.0 - MEAN[0]) / STD[0]
    torch.testing.assert_close(seen[:, 2:, :40], expected, atol=1e-6, rtol=0)
    assert seen[:, :2].abs().max() == 0
    assert seen[:, :, 40:].abs().max() == 0


def test_igev_style_normalisation_passes_raw_pixels():
    model = make_cheap()
    model.config = SGConfig(backbone="igev", max_disp=64, d_ext=0, interpolation="bilinear")
    model.backbone = CheapBackbone(model.config)
    assert model.config.normalization == "0-255"
    assert model.config.input_multiple == 32
    left, right = rand_pair(32, 64, 5)
    StereoPredictor(model, optimize=False).predict(left, right)
    seen = model.backbone.seen[0][0]
    torch.testing.assert_close(seen, torch.from_numpy(left).permute(2, 0, 1).float())
    assert seen.max() > 1


# ---------------------------------------------------------------------------------- batching
def test_batch_equals_single(gwc, pair, gwc_single):
    other = rand_pair(21, 37, seed=7)
    batch = StereoPredictor(gwc, batch_size=2).predict([pair[0], other[0]], [pair[1], other[1]])
    assert isinstance(batch, list)
    assert len(batch) == 2
    single_other = predict(*other, model=gwc)
    np.testing.assert_allclose(batch[0].disparity, gwc_single.disparity, atol=1e-4, rtol=0)
    np.testing.assert_allclose(batch[1].disparity, single_other.disparity, atol=1e-4, rtol=0)
    np.testing.assert_allclose(batch[0].uncertainty, gwc_single.uncertainty, atol=1e-4, rtol=0)


def test_batches_of_mixed_sizes_keep_order(cheap):
    pairs = [rand_pair(33, 50, 10), rand_pair(33, 50, 11), rand_pair(20, 70, 12), rand_pair(33, 50, 13)]
    singles = [StereoPredictor(cheap).predict(l, r) for l, r in pairs]
    batched = StereoPredictor(cheap, batch_size=3).predict([p[0] for p in pairs], [p[1] for p in pairs])
    assert [b.disparity.shape for b in batched] == [(33, 50), (33, 50), (20, 70), (33, 50)]
    for s, b in zip(singles, batched):
        np.testing.assert_allclose(b.disparity, s.disparity, atol=1e-4, rtol=0)
    # a [B, 3, H, W] tensor is a batch too
    lt = torch.stack([torch.from_numpy(p[0]).permute(2, 0, 1) for p in pairs[:2]])
    rt = torch.stack([torch.from_numpy(p[1]).permute(2, 0, 1) for p in pairs[:2]])
    out = StereoPredictor(cheap).predict(lt, rt)
    assert len(out) == 2
    np.testing.assert_allclose(out[1].disparity, singles[1].disparity, atol=1e-4, rtol=0)


# ------------------------------------------------------------------------------- input forms
def test_input_forms_agree(cheap, tmp_path):
    from PIL import Image

    left, right = rand_pair(33, 50, 20)
    predictor = StereoPredictor(cheap)
    ref = predictor.predict(left, right).disparity
    lp, rp = tmp_path / "l.png", tmp_path / "r.png"
    cv2.imwrite(str(lp), left[:, :, ::-1])
    cv2.imwrite(str(rp), right[:, :, ::-1])
    chw = lambda a: torch.from_numpy(a).permute(2, 0, 1)  # noqa: E731
    forms = {
        "path": (str(lp), rp),
        "pil": (Image.fromarray(left), Image.fromarray(right)),
        "pil_rgba": (Image.fromarray(left).convert("RGBA"), Image.fromarray(right).convert("RGBA")),
        "float01": (left / 255.0, right.astype(np.float32) / 255.0),
        "float255": (left.astype(np.float64), right.astype(np.float32)),
        "uint16": (left.astype(np.uint16) * 257, right.astype(np.uint16) * 257),
        "tensor_u8": (chw(left), chw(right)),
        "tensor_float01": (chw(left).float() / 255, chw(right).float() / 255),
    }
    for name, (l, r) in forms.items():
        got = predictor.predict(l, r).disparity
        np.testing.assert_allclose(got, ref, atol=1e-4, rtol=0, err_msg=name)
    # an explicit range overrides the guess: a 0..255 float image that happens to be dark
    dark = np.full((33, 50), 0.5, np.float32)
    a = load_image(dark, value_range="0-255")
    b = load_image(dark)  # auto: max <= 1 -> taken as 0..1
    assert float(a.max()) == 0.5
    assert float(b.max()) == pytest.approx(127.5)


def test_grayscale_is_expanded(cheap):
    gray = np.random.default_rng(0).integers(0, 256, (33, 50), dtype=np.uint8)
    gray_r = np.roll(gray, -2, axis=1)
    predictor = StereoPredictor(cheap)
    ref = predictor.predict(np.repeat(gray[:, :, None], 3, 2), np.repeat(gray_r[:, :, None], 3, 2)).disparity
    for l, r in [(gray, gray_r), (gray[:, :, None], gray_r[:, :, None]), (torch.from_numpy(gray), torch.from_numpy(gray_r)[None])]:
        np.testing.assert_allclose(predictor.predict(l, r).disparity, ref, atol=1e-5, rtol=0)


def test_device_dtype_and_training_mode(cheap):
    left, right = rand_pair(33, 50, 30)
    ref = StereoPredictor(cheap).predict(left, right).disparity
    model = make_cheap()
    model.train()
    p64 = StereoPredictor(model, device="cpu", dtype="float64")
    res = p64.predict(left, right)
    assert res.disparity.dtype == np.float32
    assert p64.dtype == torch.float64
    np.testing.assert_allclose(res.disparity, ref, atol=1e-4, rtol=0)
    assert model.training, "a model in training mode is put back in training mode"
    assert "float64" in repr(p64)


# ------------------------------------------------------------------------- outputs: depth, colour
def test_depth_from_focal_and_baseline(cheap):
    left, right = rand_pair(33, 50, 40)
    res = StereoPredictor(cheap).predict(left, right, focal_length=720.0, baseline=0.54)
    d = res.disparity
    assert res.depth.shape == d.shape
    assert res.depth.dtype == np.float32
    pos = d > 0
    np.testing.assert_allclose(res.depth[pos], 720.0 * 0.54 / d[pos], rtol=1e-5)
    assert np.isinf(res.depth[~pos]).all()
    # per-pair focal lengths
    two = StereoPredictor(cheap).predict([left, left], [right, right], focal_length=[700.0, 350.0], baseline=1.0)
    np.testing.assert_allclose(two[0].depth[pos], 2 * two[1].depth[pos], rtol=1e-5)


def test_disparity_to_depth_edge_cases():
    d = np.array([[10.0, 0.0, -1.0, np.nan]], np.float32)
    z = disparity_to_depth(d, 100.0, 0.5)
    assert z[0, 0] == pytest.approx(5.0)
    assert np.isinf(z[0, 1])
    assert np.isinf(z[0, 2])
    assert np.isnan(z[0, 3])
    with pytest.raises(ValueError, match="focal_length must be a positive"):
        disparity_to_depth(d, 0.0, 0.5)
    with pytest.raises(TypeError, match="baseline must be a number"):
        disparity_to_depth(d, 1.0, "x")


def test_colorize_is_rgb_with_range():
    d = np.array([[0.0, 5.0, 10.0, np.nan, 20.0]], np.float32)
    rgb = colorize(d, vmin=0, vmax=10, colormap="turbo")
    assert rgb.shape == (1, 5, 3)
    assert rgb.dtype == np.uint8
    lut = cv2.applyColorMap(np.arange(256, dtype=np.uint8)[None], COLORMAPS["turbo"])[0, :, ::-1]
    np.testing.assert_array_equal(rgb[0, 0], lut[0])
    np.testing.assert_array_equal(rgb[0, 2], lut[255])
    np.testing.assert_array_equal(rgb[0, 4], lut[255])  # clipped
    np.testing.assert_array_equal(rgb[0, 3], [0, 0, 0])  # NaN -> black
    auto = colorize(np.linspace(0, 100, 1000, dtype=np.float32).reshape(10, 100))
    assert auto.shape == (10, 100, 3)
    with pytest.raises(ValueError, match="colormap must be one of"):
        colorize(d, colormap="nope")


# ------------------------------------------------------------------------------------ errors
def _bad_file(tmp_path: Path) -> Path:
    p = tmp_path / "corrupt.png"
    p.write_bytes(b"\x89PNG\r\n\x1a\nnot really")
    return p


GOOD = np.zeros((33, 50, 3), np.uint8)


@pytest.mark.parametrize(
    "left, right, error, match",
    [
        (GOOD, np.zeros((33, 51, 3), np.uint8), ValueError, r"left and right images differ in size: 50x33 vs 51x33"),
        (np.zeros((3, 33, 50)), GOOD, ValueError, r"left: .*looks like \[C, H, W\]"),
        (GOOD, np.zeros((33, 50, 5), np.uint8), ValueError, r"right: a numpy image must be \[H, W\]"),
        (np.zeros(50), GOOD, ValueError, r"left: a numpy image must be \[H, W\] or \[H, W, 3\], got 1 dimensions"),
        (torch.zeros(33, 50, 3), GOOD, ValueError, r"left: an image tensor must be \[3, H, W\].*looks like \[H, W, C\]"),
        (torch.zeros(5, 33, 50), GOOD, ValueError, r"left: a batch tensor must be|left: an image tensor must be"),
        (np.zeros((0, 50, 3), np.uint8), np.zeros((0, 50, 3), np.uint8), ValueError, r"left: empty image"),
        ([], [], ValueError, r"empty input"),
        (np.full((33, 50, 3), np.nan, np.float32), GOOD, ValueError, r"left: image contains NaN or inf"),
        (GOOD, np.full((33, 50, 3), np.inf), ValueError, r"right: image contains NaN or inf"),
        (np.full((33, 50, 3), -0.5), GOOD, ValueError, r"outside 0\.\.1"),
        (np.full((33, 50, 3), 300.0), GOOD, ValueError, r"outside 0\.\.255"),
        (np.full((33, 50, 3), 300, np.int32), GOOD, ValueError, r"integer images must hold values in 0\.\.255"),
        (np.zeros((33, 50, 3), bool), GOOD, TypeError, r"left: images must be real numbers"),
        (np.array([["a"]]), GOOD, TypeError, r"left: expected a numeric image array"),
        (None, GOOD, TypeError, r"left: got None instead of an image"),
        (GOOD, 42, TypeError, r"right: expected a path, PIL image, numpy array or torch tensor, got int"),
        ("", GOOD, ValueError, r"left: empty path"),
        ([GOOD, GOOD], [GOOD], ValueError, r"same length"),
        ([GOOD], GOOD, ValueError, r"both be single images or both lists"),
        ([GOOD, GOOD], [GOOD, np.zeros((33, 50, 3), np.float32) + np.nan], ValueError, r"right\[1\]: image contains NaN"),
    ],
)
def test_bad_inputs_raise_clear_errors(cheap, left, right, error, match):
    with pytest.raises(error, match=match):
        StereoPredictor(cheap).predict(left, right)


def test_unreadable_files_name_the_path(cheap, tmp_path):
    missing = tmp_path / "missing_left.png"
    with pytest.raises(ValueError, match=r"left: cannot read image file: .*missing_left\.png: does not exist"):
        predict(missing, GOOD, model=cheap)
    bad = _bad_file(tmp_path)
    with pytest.raises(ValueError, match=r"right: cannot read image file: .*corrupt\.png: could not decode"):
        predict(GOOD, bad, model=cheap)


def test_bad_options(cheap):
    p = StereoPredictor(cheap)
    with pytest.raises(ValueError, match="both focal_length and baseline"):
        p.predict(GOOD, GOOD, focal_length=700.0)
    with pytest.raises(ValueError, match="colormap must be one of"):
        p.predict(GOOD, GOOD, colormap="rainbow-unicorn")
    with pytest.raises(ValueError, match="value_range must be one of"):
        p.predict(GOOD, GOOD, value_range="0-100")
    with pytest.raises(ValueError, match="focal_length has 1 entries for 2 image pairs"):
        p.predict([GOOD, GOOD], [GOOD, GOOD], focal_length=[1.0], baseline=1.0)
    with pytest.raises(ValueError, match="padding_mode must be one of"):
        StereoPredictor(cheap, padding_mode="reflect")
    with pytest.raises(ValueError, match="batch_size must be a positive integer"):
        StereoPredictor(cheap, batch_size=0)
    with pytest.raises(TypeError, match="model must be an SGStereoModel"):
        StereoPredictor(nn.Linear(2, 2))
    with pytest.raises(ValueError, match="needs model= the path of an exported .onnx file"):
        StereoPredictor(None, backend="onnxruntime")


# ---------------------------------------------------------------------------------- pipeline
def test_pipeline_matches_predict(gwc_dir, pair, gwc_single):
    import sg_stereo.pipelines  # noqa: F401  (registration; `import sg_stereo` does it once wired)
    from transformers import pipeline
    from transformers.pipelines import PIPELINE_REGISTRY

    assert "stereo-matching" in PIPELINE_REGISTRY.get_supported_tasks()
    pipe = pipeline("stereo-matching", model=str(gwc_dir), device="cpu")
    out = pipe(*pair)
    assert set(out) == {"disparity", "uncertainty", "colored", "depth"}
    # the same weights through a save_pretrained round trip: identical to predict(model=dir)
    from_dir = predict(*pair, model=gwc_dir, device="cpu")
    np.testing.assert_array_equal(out["disparity"], from_dir.disparity)
    np.testing.assert_allclose(out["disparity"], gwc_single.disparity, atol=1e-5, rtol=0)
    np.testing.assert_array_equal(out["colored"], from_dir.colored)
    # dict input and lists (batched through the predictor) give the same numbers
    as_list = pipe([pair[0]], [pair[1]], focal_length=10.0, baseline=2.0)
    assert isinstance(as_list, list)
    assert len(as_list) == 1
    np.testing.assert_allclose(as_list[0]["disparity"], out["disparity"], atol=1e-5, rtol=0)
    assert as_list[0]["depth"] is not None
    with pytest.raises(TypeError, match="the right image is missing"):
        pipe(pair[0])
    with pytest.raises(ValueError, match="needs 'left' and 'right' keys"):
        pipe({"left": pair[0]})
    with pytest.raises(TypeError, match="unknown stereo-matching option"):
        pipe(*pair, colour="red")


# ------------------------------------------------------------------------------ predict script
def _load_script(name: str):
    spec = importlib.util.spec_from_file_location(f"script_{name}", REPO / "scripts" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_predict_script_single_and_folder(gwc_dir, pair, gwc_single, tmp_path, capsys):
    from sg_stereo.data.formats import read_kitti_disparity, read_pfm

    from sg_stereo.commands import predict as script

    assert _load_script("predict").main is script.main  # scripts/predict.py is a thin wrapper
    lp, rp = tmp_path / "scene.png", tmp_path / "scene_right.png"
    cv2.imwrite(str(lp), pair[0][:, :, ::-1])
    cv2.imwrite(str(rp), pair[1][:, :, ::-1])
    out = tmp_path / "out"
    assert script.main([str(lp), str(rp), "--model", str(gwc_dir), "-o", str(out), "--uncertainty",
                        "--focal", "100", "--baseline", "0.5", "--device", "cpu"]) == 0
    names = sorted(p.name for p in out.iterdir())
    assert names == ["scene_depth.pfm", "scene_disp.pfm", "scene_disp.png", "scene_disp_color.png",
                     "scene_uncertainty.pfm", "scene_uncertainty_color.png"]
    disp = read_pfm(out / "scene_disp.pfm")
    np.testing.assert_allclose(disp, gwc_single.disparity, atol=1e-5, rtol=0)
    png, valid = read_kitti_disparity(out / "scene_disp.png")
    pos = disp > 0
    assert (valid == (np.round(disp * 256) > 0)).all()
    assert np.abs(png[pos] - disp[pos]).max() <= 1 / 256
    color = cv2.imread(str(out / "scene_disp_color.png"))[:, :, ::-1]
    # the same colouring of disparities equal to 1e-5 px: at most one level off where a value sits on a step
    assert np.abs(color.astype(int) - gwc_single.colored.astype(int)).max() <= 1
    np.testing.assert_allclose(read_pfm(out / "scene_uncertainty.pfm"), gwc_single.uncertainty, atol=1e-5, rtol=0)
    assert "scene_disp.pfm" in capsys.readouterr().out

    # folders: pairs matched by file name
    ld, rd = tmp_path / "L", tmp_path / "R"
    ld.mkdir()
    rd.mkdir()
    for name in ("a.png", "b.png"):
        cv2.imwrite(str(ld / name), pair[0][:, :, ::-1])
        cv2.imwrite(str(rd / name), pair[1][:, :, ::-1])
    out2 = tmp_path / "out2"
    assert script.main([str(ld), str(rd), "--model", str(gwc_dir), "-o", str(out2), "--batch-size", "2", "--device", "cpu"]) == 0
    assert sorted(p.name for p in out2.iterdir()) == ["a_disp.pfm", "a_disp.png", "a_disp_color.png",
                                                       "b_disp.pfm", "b_disp.png", "b_disp_color.png"]
    np.testing.assert_allclose(read_pfm(out2 / "b_disp.pfm"), gwc_single.disparity, atol=1e-4, rtol=0)

    cv2.imwrite(str(ld / "c.png"), pair[0][:, :, ::-1])
    with pytest.raises(script.UsageError, match=r"no right image for 1 left image.*c\.png"):
        script.run_predict([str(ld), str(rd), "--model", str(gwc_dir)])
    capsys.readouterr()
    assert script.main([str(lp), str(rd), "--model", str(gwc_dir)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "both be files or both be folders" in err[0]


# ------------------------------------------------------------------------------ every backbone
SMALL_CONFIGS = [
    ("psmnet", {"max_disp": 16}),
    ("gwcnet-g", {"max_disp": 16}),
    ("msnet2d", {"max_disp": 16}),
    ("msnet3d", {"max_disp": 16}),
    ("igev", {"max_disp": 32, "valid_iters": 2}),
]


@pytest.mark.parametrize("backbone, extra", SMALL_CONFIGS)
def test_every_backbone_predicts_through_the_predictor(backbone, extra):
    """Wiring per backbone: its normalisation, padding multiple and minimum size, back at the input size."""
    torch.manual_seed(0)
    model = SGStereoModel(SGConfig(backbone=backbone, **extra)).eval()
    left, right = rand_pair(27, 45, seed=2)
    res = predict(left, right, model=model)
    assert res.disparity.shape == (27, 45)
    assert np.isfinite(res.disparity).all()
    assert res.uncertainty.shape == (27, 45)
    assert res.colored.shape == (27, 45, 3)
    # the same as the model on the padded, normalised pair, cropped
    m = model.config.input_multiple
    ph = max(math.ceil(27 / m) * m, model.config.min_input_size)
    pw = max(math.ceil(45 / m) * m, model.config.min_input_size)
    xs = []
    for img in (left, right):
        x = torch.from_numpy(img).permute(2, 0, 1)[None].float()
        x = x if model.config.normalization == "0-255" else (x / 255.0 - MEAN) / STD
        xs.append(F.pad(x, (0, pw - 45, ph - 27, 0), mode="replicate"))
    with torch.no_grad():
        out = model(*xs)
    np.testing.assert_allclose(res.disparity, out.disparity[0, ph - 27:, :45].numpy(), atol=1e-4)


@contextlib.contextmanager
def bf16_convolutions_accumulate_in_float32():
    """On a CPU without native bf16, run each bf16 convolution as native bf16 hardware does: bf16 operands,
    float32 arithmetic, a bf16 result. PyTorch's emulated bf16 convolutions take ~90x float32's time on AVX2
    (PSMNet's 256x256 forward: over 4 minutes); every other operation still runs in bf16. A no-op where
    the CPU has native bf16: there the real kernels run."""
    from sg_stereo.optimization import cpu_has_native_bf16

    if cpu_has_native_bf16():
        yield
        return

    def via_float32(conv):
        def run(x, weight, bias=None, *args, **kwargs):
            if x.dtype != torch.bfloat16:
                return conv(x, weight, bias, *args, **kwargs)
            out = conv(x.float(), weight.float(), None if bias is None else bias.float(), *args, **kwargs)
            return out.to(torch.bfloat16)

        return run

    names = ("conv2d", "conv3d", "conv_transpose2d", "conv_transpose3d")
    with pytest.MonkeyPatch.context() as patch:
        for name in names:
            patch.setattr(F, name, via_float32(getattr(F, name)))
        yield


@pytest.mark.parametrize("backbone, extra", SMALL_CONFIGS)
def test_every_backbone_runs_in_bfloat16(backbone, extra):
    """Every layer follows the model's dtype (IGEV's geometry lookup used to force float32)."""
    torch.manual_seed(0)
    model = SGStereoModel(SGConfig(backbone=backbone, **extra)).eval()
    predictor = StereoPredictor(model, dtype="bfloat16")
    assert predictor.dtype == torch.bfloat16
    left, right = rand_pair(27, 45, seed=2)
    with bf16_convolutions_accumulate_in_float32():
        res = predictor(left, right)
    assert res.disparity.shape == (27, 45)
    assert np.isfinite(res.disparity).all()
    assert np.isfinite(res.uncertainty).all()


@pytest.mark.parametrize("backbone, extra", SMALL_CONFIGS)
def test_optimized_predictor_equals_the_plain_forward(backbone, extra):
    """The default (optimised: BatchNorm folded, channels-last, banded regression) gives the plain
    forward's disparity and uncertainty up to float rounding, and follows later weight changes."""
    torch.manual_seed(0)
    model = SGStereoModel(SGConfig(backbone=backbone, **extra)).eval()
    for bn in model.modules():  # non-trivial statistics, so that folding changes the arithmetic
        if isinstance(bn, (nn.BatchNorm2d, nn.BatchNorm3d)):
            bn.running_mean.uniform_(-0.1, 0.1)
            bn.running_var.uniform_(0.5, 1.5)
    left, right = rand_pair(27, 45, seed=4)
    fast, plain = StereoPredictor(model), StereoPredictor(model, optimize=False)
    a, b = fast(left, right), plain(left, right)
    # the default really ran the optimised copy (built on the first call), BatchNorm folded where it follows
    # a convolution (all of them but those of IGEV's feature and context encoders; its BasicConv blocks fold
    # themselves) and every 3D convolution on oneDNN
    assert fast._optimized is not None and plain._optimized is None
    optimized = fast._optimized[1]
    assert optimized is not model and getattr(optimized, "is_inference_optimized", False)
    if backbone != "igev":
        assert not any(isinstance(m, (nn.BatchNorm2d, nn.BatchNorm3d)) for m in optimized.modules())
    assert not any(getattr(m, "use_bn", False) for m in optimized.modules())
    assert any(hasattr(m, "use_bn") for m in optimized.modules()) == (backbone == "igev")
    wrapped = {id(m.conv) for m in optimized.modules() if isinstance(m, (OneDNNConv3d, OneDNNConvTranspose3d))}
    assert all(id(m) in wrapped for m in optimized.modules() if type(m) in (nn.Conv3d, nn.ConvTranspose3d))
    np.testing.assert_allclose(a.disparity, b.disparity, atol=1e-3, rtol=0)
    np.testing.assert_allclose(a.uncertainty, b.uncertainty, atol=1e-3, rtol=0)
    with torch.no_grad():
        for p in model.parameters():
            p.mul_(0.5)  # e.g. an optimiser step between two evaluations
    np.testing.assert_allclose(fast(left, right).disparity, plain(left, right).disparity, atol=1e-3, rtol=0)


@pytest.mark.parametrize("kernel, stride, padding, bias, channels_last", [
    (3, 1, 1, False, False), (3, 2, 1, True, True), (1, 1, 0, False, True), ((1, 3, 3), 1, (0, 1, 1), True, False)])
def test_onednn_conv3d_equals_the_convolution(kernel, stride, padding, bias, channels_last):
    """``OneDNNConv3d`` computes its convolution: float32 on oneDNN where PyTorch itself would pick the
    native kernel (``N * C * D * H = 1 * 8 * 6 * 10 <= 20480``), to float rounding, and float64 (the
    fallback the float64 fidelity tests run) exactly."""
    torch.manual_seed(5)
    conv = nn.Conv3d(8, 6, kernel, stride=stride, padding=padding, bias=bias).eval()
    x = torch.randn(1, 8, 6, 10, 40)
    if channels_last:
        conv.weight.data = conv.weight.data.contiguous(memory_format=torch.channels_last_3d)
    fast = OneDNNConv3d(conv)
    with torch.inference_mode():
        expected, got = conv(x), fast(x)
        assert got.shape == expected.shape
        torch.testing.assert_close(got, expected, rtol=1e-5, atol=1e-5)
        conv64 = conv.double()
        assert torch.equal(OneDNNConv3d(conv64)(x.double()), conv64(x.double()))
    assert not OneDNNConv3d.applies(nn.Conv3d(2, 2, 3, padding=1, padding_mode="reflect"))
    assert not OneDNNConv3d.applies(nn.ConvTranspose3d(2, 2, 3))


@pytest.mark.parametrize("groups, bias, channels_last", [(1, True, True), (1, False, False), (2, True, False)])
def test_onednn_conv_transpose3d_equals_the_convolution(groups, bias, channels_last):
    """``OneDNNConvTranspose3d`` computes its transposed convolution (stride 2, output padding 1: the
    hourglasses' upsampling) to float32 rounding, on oneDNN where PyTorch itself runs
    ``slow_conv_transpose3d`` (``N * C * D * H = 1 * 8 * 5 * 6 <= 20480``); float64 and an explicit
    ``output_size`` run the original exactly."""
    from torch.profiler import ProfilerActivity, profile

    torch.manual_seed(6)
    conv = nn.ConvTranspose3d(8, 6, 3, stride=2, padding=1, output_padding=1, groups=groups, bias=bias).eval()
    if channels_last:
        conv.weight.data = conv.weight.data.contiguous(memory_format=torch.channels_last_3d)
    x = torch.randn(1, 8, 5, 6, 30)
    fast = OneDNNConvTranspose3d(conv)
    with torch.inference_mode():
        with profile(activities=[ProfilerActivity.CPU]) as plain_run:
            expected = conv(x)
        with profile(activities=[ProfilerActivity.CPU]) as fast_run:
            got = fast(x)
        assert got.shape == expected.shape == (1, 6, 10, 12, 60)
        torch.testing.assert_close(got, expected, rtol=1e-5, atol=1e-5)
        exact = conv.double()(x.double())
        assert (got.double() - exact).abs().max() < 1e-5
        assert torch.equal(OneDNNConvTranspose3d(conv)(x.double()), exact)
        assert torch.equal(fast(x.double(), output_size=[9, 11, 59]), conv(x.double(), output_size=[9, 11, 59]))
    plain_ops = {e.key for e in plain_run.key_averages()}
    fast_ops = {e.key for e in fast_run.key_averages()}
    # the size rule this wrapper exists for (PyTorch takes oneDNN itself for groups > 1)
    assert ("aten::slow_conv_transpose3d" in plain_ops) == (groups == 1)
    assert "aten::slow_conv_transpose3d" not in fast_ops and "mkldnn::_convolution_transpose_pointwise" in fast_ops
    assert not OneDNNConvTranspose3d.applies(nn.Conv3d(2, 2, 3))
    assert not OneDNNConvTranspose3d.applies(nn.ConvTranspose2d(2, 2, 3))


def _cpu_flags() -> set[str]:
    """This CPU's feature flags, read here from ``/proc/cpuinfo`` (empty where there is none)."""
    try:
        with open("/proc/cpuinfo") as f:
            lines = f.read().splitlines()
    except OSError:
        return set()
    return {flag for line in lines if line.split(":")[0].strip() == "flags" for flag in line.split(":", 1)[1].split()}


def test_auto_dtype_picks_bf16_only_where_it_is_fast(monkeypatch):
    import sg_stereo.optimization as optimization

    # the detection against the CPU's flags, read independently
    assert optimization.cpu_has_native_bf16() == bool({"avx512_bf16", "amx_bf16"} & _cpu_flags())
    # "auto" follows the detection: bf16 where the CPU has it, float32 where it does not
    for native, expected in ((True, torch.bfloat16), (False, torch.float32)):
        monkeypatch.setattr(optimization, "cpu_has_native_bf16", lambda native=native: native)
        model = SGStereoModel(SGConfig(backbone="gwcnet-g", max_disp=16)).eval()
        assert StereoPredictor(model, dtype="auto").dtype == expected
    monkeypatch.undo()
    predictor = StereoPredictor(SGStereoModel(SGConfig(backbone="gwcnet-g", max_disp=16)).eval(), dtype="auto")
    res = predictor(*rand_pair(20, 30, seed=1))
    assert np.isfinite(res.disparity).all()


def test_the_optimized_cpu_path_runs_in_a_retained_heap(gwc, pair, monkeypatch):
    """The default (optimised, CPU) predictor runs each call inside ``retained_heap``; ``retain_heap=False``
    and ``optimize=False`` do not; the results are the same, and the setting is released after the call."""
    import sg_stereo.cpu as cpu
    import sg_stereo.inference.predictor as predictor_module

    calls = []
    original = predictor_module.retained_heap

    def recording(enabled=True):
        calls.append(enabled)
        return original(enabled)

    monkeypatch.setattr(predictor_module, "retained_heap", recording)
    default = StereoPredictor(gwc)(*pair)
    lean = StereoPredictor(gwc, retain_heap=False)(*pair)
    plain = StereoPredictor(gwc, optimize=False)(*pair)
    assert calls == [True, False, False]
    assert cpu._heap_depth == 0
    np.testing.assert_array_equal(default.disparity, lean.disparity)
    np.testing.assert_allclose(default.disparity, plain.disparity, atol=1e-3, rtol=0)
    with pytest.raises(TypeError, match="retain_heap must be True or False"):
        StereoPredictor(gwc, retain_heap="yes")
