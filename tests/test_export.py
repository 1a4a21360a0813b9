"""ONNX export (sg_stereo.export) and the ONNX Runtime backend of StereoPredictor.

Every backbone is exported (random init, dynamic H/W) in the shipped model's configuration (range 96 + 16,
bilinear) and in the official one (192, trilinear), with cost volumes split into size-dependent chunks, and
checked against ONNX Runtime on the CPU at two sizes, one of them a batch of two; the ONNX predictor must
then give the PyTorch predictor's results on odd-sized images (27x45, padded) in both padding modes.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

pytest.importorskip("onnx")
pytest.importorskip("onnxruntime")

from helpers import torch_threads  # noqa: E402
from sg_stereo import SGConfig, SGStereoModel, StereoPredictor  # noqa: E402
from sg_stereo.commands.export import main  # noqa: E402
from sg_stereo.export import min_dynamic_width, to_onnx  # noqa: E402
from sg_stereo.inference.onnx_backend import OnnxStereoModel  # noqa: E402
from sg_stereo.ops import shifted_right  # noqa: E402

pytestmark = pytest.mark.usefixtures("single_thread")  # PSMNet's cases take two (below)

TOLERANCE = 1e-3  # px, fp32
BACKBONES = ("psmnet", "gwcnet-g", "msnet2d", "msnet3d", "igev")
#: The shipped model's configuration (range 96 + 16, bilinear) and the official networks' (192, trilinear).
SETTINGS = {
    "shipped": {"max_disp": 96, "d_ext": 16, "interpolation": "bilinear"},
    "official": {"max_disp": 192, "d_ext": 0, "interpolation": "trilinear"},
}
#: (backbone, setting) -> export H, W: PSMNet's pyramid needs >= 256 px; a dynamic MSNet2D needs every
#: cost-volume shift inside the traced width (W >= 208 for the official range).
EXPORT_SIZE = {("psmnet", s): (256, 256) for s in SETTINGS} | {("msnet2d", "official"): (64, 224)}
#: A cost-volume chunk far below the default (2**26 elements), so that the group-wise volumes of these small
#: exports are split into several chunks whose count depends on the size, as at full resolution.
SMALL_CHUNK = 2**19
CASES = [(b, s) for s in SETTINGS for b in BACKBONES]
#: Odd image sizes for the ONNX predictor (padded by it); the shipped MSNet2D graph needs >= 112 px wide.
ODD_SIZE = {"msnet2d": (27, 101)}


def make_model(backbone: str, setting: str = "shipped") -> SGStereoModel:
    """Random init, with each classifier's last convolution scaled so that its logits have unit spread on a
    random pair of the export size. Random deep networks give saturated near-one-hot distributions whose
    expectation float32 rounding alone moves by pixels (PSMNet's official head: 0.77 px between float32 and
    float64 PyTorch); a trained model's distributions are wide, and so are these."""
    from sg_stereo.export import _random_inputs
    from sg_stereo.training.models import logit_layers

    torch.manual_seed(0)
    extra = {"valid_iters": 2} if backbone == "igev" else {}
    model = SGStereoModel(SGConfig(backbone=backbone, **SETTINGS[setting], **extra)).eval()
    spread: dict[str, float] = {}
    hooks = [layer.register_forward_hook(lambda _m, _i, out, name=name: spread.__setitem__(name, out.std().item()))
             for name, layer in logit_layers(model.backbone).items()]
    h, w = EXPORT_SIZE.get((backbone, setting), (64, 128))
    with torch.no_grad():
        model(*_random_inputs(model, 1, h, w, seed=99))
        for hook in hooks:
            hook.remove()
        for name, layer in logit_layers(model.backbone).items():
            if name in spread:  # the heads that run at inference
                layer.weight.div_(max(spread[name], 1e-6))
    return model


def tiny_model(backbone: str) -> SGStereoModel:
    """A small range (16 + 16) for the tests of the export's arguments and command line."""
    torch.manual_seed(0)
    return SGStereoModel(SGConfig(backbone=backbone, max_disp=16)).eval()


def rand_pair(h: int, w: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    left = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    return left, np.roll(left, -3, axis=1)


@pytest.fixture(scope="module")
def exports(tmp_path_factory):
    """(backbone, setting) -> (model, dynamic .onnx path, ExportCheck), built on first use with small
    cost-volume chunks, checked at the export size and at a larger one with a batch of two."""
    import functools

    import sg_stereo.backbones.igev as igev
    import sg_stereo.backbones.layers as layers
    from sg_stereo.ops import gwc_volume

    cache: dict = {}

    def get(backbone: str, setting: str = "shipped"):
        if (backbone, setting) not in cache:
            model = make_model(backbone, setting)
            h, w = EXPORT_SIZE.get((backbone, setting), (64, 128))
            m = model.config.input_multiple
            sizes = [(1, h, w), (2, h, w + m)] if backbone == "psmnet" else [(1, h, w), (2, h + m, w + 2 * m)]
            path = tmp_path_factory.mktemp("onnx") / f"{backbone}-{setting}.onnx"
            with pytest.MonkeyPatch.context() as patch, torch_threads(2 if backbone == "psmnet" else 1):
                small = functools.partial(gwc_volume, max_chunk_elements=SMALL_CHUNK)
                patch.setattr(layers, "gwc_volume", small)
                patch.setattr(igev, "gwc_volume", small)
                cache[backbone, setting] = (model, path, to_onnx(model, path, h, w, dynamic=True, check_sizes=sizes))
        return cache[backbone, setting]

    return get


@pytest.mark.parametrize("backbone, setting", CASES, ids=[f"{b}-{s}" for b, s in CASES])
def test_every_backbone_exports_dynamic_and_matches_onnxruntime(exports, backbone, setting):
    model, path, check = exports(backbone, setting)
    assert len(check.sizes) == 2 and check.sizes[1][0] == 2  # a second size, batch of two
    print(backbone, setting, check.lines())
    assert check.max_disparity_diff <= TOLERANCE, check.lines()
    assert check.max_uncertainty_diff <= TOLERANCE, check.lines()
    onnx_model = OnnxStereoModel(path)
    assert onnx_model.fixed_size is None and onnx_model.dynamic
    for key in ("backbone", "max_disp", "d_ext", "interpolation", "valid_iters", "num_bins"):
        assert getattr(onnx_model.config, key) == getattr(model.config, key), key
    assert (onnx_model.normalization, onnx_model.input_multiple, onnx_model.min_input_size) == (
        model.config.normalization, model.config.input_multiple, model.config.min_input_size)


def test_chunked_group_correlation_exports_with_symbolic_sizes(tmp_path):
    """The group-wise volume split into size-dependent chunks (what a full-resolution export of the shipped
    GwcNet-g does) stays valid at other sizes: no chunk size is traced as a constant."""
    import onnxruntime as ort

    from sg_stereo.ops import gwc_volume

    class Volume(torch.nn.Module):
        def forward(self, left, right):
            return gwc_volume(left, right, 12, 4, -2, max_chunk_elements=16 * 8 * 16 * 3)

    left, right = torch.randn(1, 16, 8, 16), torch.randn(1, 16, 8, 16)  # 3 shifts a chunk here, 1 at 2x12x24
    path = tmp_path / "volume.onnx"
    axes = {name: {0: "b", 2: "h", 3: "w"} for name in ("left", "right")}
    torch.onnx.export(Volume(), (left, right), str(path), input_names=["left", "right"], output_names=["volume"],
                      dynamic_axes=axes, opset_version=17, dynamo=False)
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    for shape in ((1, 16, 8, 16), (2, 16, 12, 24)):
        a, b = torch.randn(shape), torch.randn(shape)
        (got,) = session.run(None, {"left": a.numpy(), "right": b.numpy()})
        np.testing.assert_allclose(got, gwc_volume(a, b, 12, 4, -2).numpy(), atol=1e-5, rtol=0)


@pytest.mark.parametrize("backbone", BACKBONES)
def test_onnx_predictor_equals_torch_predictor_on_odd_sizes(exports, backbone):
    """The shipped configuration's graph through the ONNX predictor."""
    model, path, _ = exports(backbone)
    h, w = ODD_SIZE.get(backbone, (27, 45))
    pairs = [rand_pair(h, w, 2), rand_pair(h, w, 3)]
    with torch_threads(2 if backbone == "psmnet" else 1):  # PSMNet's 256 px minimum: big enough for two threads
        _compare_onnx_and_torch_predictors(model, path, pairs, backbone, h, w)


def _compare_onnx_and_torch_predictors(model, path, pairs, backbone: str, h: int, w: int) -> None:
    for mode in ("replicate", "zeros") if backbone == "gwcnet-g" else ("replicate",):
        ref = StereoPredictor(model, padding_mode=mode, batch_size=2).predict([p[0] for p in pairs], [p[1] for p in pairs])
        ort = StereoPredictor(path, backend="onnxruntime", padding_mode=mode, batch_size=2)
        got = ort.predict([p[0] for p in pairs], [p[1] for p in pairs], focal_length=100.0, baseline=0.5)
        for r, g in zip(ref, got):
            assert g.disparity.shape == (h, w) and g.disparity.dtype == np.float32
            np.testing.assert_allclose(g.disparity, r.disparity, atol=TOLERANCE, rtol=0)
            np.testing.assert_allclose(g.uncertainty, r.uncertainty, atol=TOLERANCE, rtol=0)
            assert g.depth is not None and g.left_image.shape == (h, w, 3)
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
    model = tiny_model("msnet3d")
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
    model = tiny_model("msnet2d")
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
    tiny_model("msnet3d").save_pretrained(model_dir)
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


def test_a_failing_export_check_is_one_error_line(tmp_path, capsys, monkeypatch):
    """A graph with a size traced as a constant (planted: the volume reshaped to the export size) fails in
    ONNX Runtime at the second size: one error line naming the node and that size, no traceback."""
    import sg_stereo.backbones.layers as layers
    from sg_stereo.ops import gwc_volume

    def planted(left, right, num_bins, num_groups, shift0):
        volume = gwc_volume(left, right, num_bins, num_groups, shift0)
        return volume.reshape(-1, num_groups, num_bins, int(left.shape[2]), int(left.shape[3]))  # a traced constant

    model_dir = tmp_path / "model"
    tiny_model("gwcnet-g").save_pretrained(model_dir)
    monkeypatch.setattr(layers, "gwc_volume", planted)
    assert main([str(model_dir), str(tmp_path / "m.onnx"), "--height", "32", "--width", "64", "--dynamic"]) == 1
    captured = capsys.readouterr()
    err = [line for line in captured.err.splitlines() if line.startswith("error:")]  # beside the loading bars
    assert len(err) == 1 and err[0].startswith("error: ONNX Runtime fails on "), captured.err
    assert "at input size 2x3x48x96" in err[0] and "Reshape node '" in err[0], err[0]
    assert "Traceback" not in captured.err + captured.out and "onnxruntime_src" not in err[0]
