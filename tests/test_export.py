"""ONNX export (sg_stereo.export) and the ONNX Runtime backend of StereoPredictor.

Every backbone is exported once per module (tiny, random-init configs, dynamic H/W) and checked against
ONNX Runtime on the CPU at two sizes, one of them a batch of two; the ONNX predictor must then give the
PyTorch predictor's results on odd-sized images (27x45, padded) in both padding modes.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

pytest.importorskip("onnx")
pytest.importorskip("onnxruntime")

from sg_stereo import SGConfig, SGStereoModel, StereoPredictor  # noqa: E402
from sg_stereo.export import main, min_dynamic_width, to_onnx  # noqa: E402
from sg_stereo.inference.onnx_backend import OnnxStereoModel  # noqa: E402
from sg_stereo.ops import shifted_right  # noqa: E402

pytestmark = pytest.mark.usefixtures("single_thread")

TOLERANCE = 1e-3  # px, fp32
#: backbone -> (config overrides, export H, W)
CONFIGS = {
    "psmnet": ({"max_disp": 16}, 256, 256),
    "gwcnet-g": ({"max_disp": 16}, 64, 128),
    "msnet2d": ({"max_disp": 16}, 64, 128),
    "msnet3d": ({"max_disp": 16}, 64, 128),
    "igev": ({"max_disp": 32, "valid_iters": 2}, 64, 128),
}


def make_model(backbone: str) -> SGStereoModel:
    torch.manual_seed(0)
    return SGStereoModel(SGConfig(backbone=backbone, **CONFIGS[backbone][0])).eval()


def rand_pair(h: int, w: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    left = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    return left, np.roll(left, -3, axis=1)


@pytest.fixture(scope="module")
def exports(tmp_path_factory):
    """backbone -> (model, dynamic .onnx path, ExportCheck), built on first use."""
    cache: dict = {}

    def get(backbone: str):
        if backbone not in cache:
            model = make_model(backbone)
            _, h, w = CONFIGS[backbone]
            m = model.config.input_multiple
            sizes = [(1, h, w), (2, h, w + m)] if backbone == "psmnet" else [(1, h, w), (2, h + m, w + 2 * m)]
            path = tmp_path_factory.mktemp("onnx") / f"{backbone}.onnx"
            cache[backbone] = (model, path, to_onnx(model, path, h, w, dynamic=True, check_sizes=sizes))
        return cache[backbone]

    return get


@pytest.mark.parametrize("backbone", list(CONFIGS))
def test_every_backbone_exports_dynamic_and_matches_onnxruntime(exports, backbone):
    model, path, check = exports(backbone)
    assert len(check.sizes) == 2 and check.sizes[1][0] == 2  # a second size, batch of two
    print(backbone, check.lines())
    assert check.max_disparity_diff <= TOLERANCE, check.lines()
    assert check.max_uncertainty_diff <= TOLERANCE, check.lines()
    onnx_model = OnnxStereoModel(path)
    assert onnx_model.fixed_size is None and onnx_model.dynamic
    for key in ("backbone", "max_disp", "d_ext", "interpolation", "valid_iters", "num_bins"):
        assert getattr(onnx_model.config, key) == getattr(model.config, key), key
    assert (onnx_model.normalization, onnx_model.input_multiple, onnx_model.min_input_size) == (
        model.config.normalization, model.config.input_multiple, model.config.min_input_size)


@pytest.mark.parametrize("backbone", list(CONFIGS))
def test_onnx_predictor_equals_torch_predictor_on_odd_sizes(exports, backbone):
    model, path, _ = exports(backbone)
    pairs = [rand_pair(27, 45, 2), rand_pair(27, 45, 3)]
    for mode in ("replicate", "zeros") if backbone == "gwcnet-g" else ("replicate",):
        ref = StereoPredictor(model, padding_mode=mode, batch_size=2).predict([p[0] for p in pairs], [p[1] for p in pairs])
        ort = StereoPredictor(path, backend="onnxruntime", padding_mode=mode, batch_size=2)
        got = ort.predict([p[0] for p in pairs], [p[1] for p in pairs], focal_length=100.0, baseline=0.5)
        for r, g in zip(ref, got):
            assert g.disparity.shape == (27, 45) and g.disparity.dtype == np.float32
            np.testing.assert_allclose(g.disparity, r.disparity, atol=TOLERANCE, rtol=0)
            np.testing.assert_allclose(g.uncertainty, r.uncertainty, atol=TOLERANCE, rtol=0)
            assert g.depth is not None and g.left_image.shape == (27, 45, 3)
        np.testing.assert_array_equal(got[1].left_image, pairs[1][0])


def test_shift_gather_is_the_definition():
    """``shifted_right`` (the slice-per-shift gather the export relies on): ``out[:, :, i, :, x] =
    right[..., x - (shift0 + i)]``, 0 where that column does not exist."""
    right = torch.randn(2, 5, 3, 11)
    for n, shift0 in ((6, 0), (7, -2), (3, -5), (12, -4)):
        expected = torch.zeros(2, 5, n, 3, 11)
        for i in range(n):
            for x in range(11):
                if 0 <= x - (shift0 + i) < 11:
                    expected[:, :, i, :, x] = right[..., x - (shift0 + i)]
        torch.testing.assert_close(shifted_right(right, n, shift0), expected, rtol=0, atol=0)


def test_static_export_takes_only_its_size(tmp_path):
    model = make_model("msnet3d")
    path = tmp_path / "static.onnx"
    check = to_onnx(model, path, 32, 48)
    assert check.sizes == [(1, 32, 48)] and check.max_disparity_diff <= TOLERANCE
    predictor = StereoPredictor(str(path), backend="onnxruntime")
    assert predictor.model.fixed_size == (32, 48)
    left, right = rand_pair(27, 45, 4)  # pads to 32x48
    np.testing.assert_allclose(predictor(left, right).disparity, StereoPredictor(model)(left, right).disparity, atol=TOLERANCE)
    with pytest.raises(ValueError, match=r"fixed input size of 32x48.*pad to 48x64 \(images of 40x50\)"):
        predictor(*rand_pair(40, 50, 5))


def test_export_argument_checks(tmp_path):
    model = make_model("msnet2d")
    with pytest.raises(ValueError, match="multiple of 16"):
        to_onnx(model, tmp_path / "a.onnx", 60, 128)
    assert min_dynamic_width(model) == 32
    with pytest.raises(ValueError, match="needs width >= 32"):
        to_onnx(model, tmp_path / "a.onnx", 32, 16, dynamic=True)
    with pytest.raises(ValueError, match="opset must be >= 16"):
        to_onnx(model, tmp_path / "a.onnx", 32, 32, opset=13)
    with pytest.raises(ValueError, match="backend must be one of"):
        StereoPredictor(model, backend="tensorrt")
    with pytest.raises(ValueError, match="no such ONNX file"):
        StereoPredictor(tmp_path / "missing.onnx", backend="onnxruntime")


def test_export_command_line(tmp_path, capsys):
    model_dir = tmp_path / "model"
    make_model("msnet3d").save_pretrained(model_dir)
    out = tmp_path / "m.onnx"
    assert main([str(model_dir), str(out), "--height", "32", "--width", "64", "--dynamic"]) == 0
    stdout = capsys.readouterr().out
    assert f"wrote {out}" in stdout and stdout.count("max |ORT - PyTorch| disparity") == 2
    assert OnnxStereoModel(out).dynamic
    for argv, fragment in (
        ([str(model_dir), str(out), "--height", "30", "--width", "64"], "multiple of 16"),
        ([str(model_dir), str(out), "--width", "64"], "--height"),
        ([str(tmp_path / "nope"), str(out), "--height", "32", "--width", "64"], "nope"),
        ([str(model_dir), str(tmp_path), "--height", "32", "--width", "64"], "is a folder"),
        ([str(model_dir), str(out), "--height", "32", "--width", "64", "--opset", "12"], "--opset"),
    ):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error: ") and fragment in err[0], err
