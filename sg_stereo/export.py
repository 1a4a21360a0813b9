"""ONNX export of an :class:`~sg_stereo.SGStereoModel`: :func:`to_onnx` and ``sg-stereo export``.

The exported graph is the network on **prepared** inputs, exactly what
:meth:`sg_stereo.StereoPredictor.forward` runs:

* inputs ``left`` and ``right``: ``float32 [B, 3, H, W]``, normalised as ``model.config.normalization``
  and padded (top/right) so that H and W are multiples of ``model.config.input_multiple`` and at least
  ``model.config.min_input_size`` (:class:`~sg_stereo.image_processing.StereoImageProcessor` does both);
* outputs ``disparity`` and ``uncertainty``: ``float32 [B, H, W]`` in pixels; the uncertainty is the
  standard deviation of the predicted distribution over bins (:func:`sg_stereo.ops.uncertainty`).

The batch size is always dynamic. With ``dynamic=True`` H and W are dynamic too; every backbone allows it
(checked at several sizes by ``tests/test_export.py``), with these limits, all of them fixed when the graph
is traced:

* **IGEV-Stereo**: the number of GRU iterations is ``config.valid_iters`` at export time (the Python loop is
  unrolled into the graph); export again to change it;
* **PSMNet**: the SPP branches pool with fixed 64/32/16/8 windows, so H and W must stay >= 256 (the
  model's minimum size), as in PyTorch;
* **MobileStereoNet-2D**: the Python loop over the cost-volume shifts is unrolled, and PyTorch skips a
  shift ``s`` with ``|s| >=`` the quarter-resolution width. A dynamic graph therefore needs ``W / 4 >`` the
  largest ``|s|``, i.e. ``W >= max_disp + d_ext`` (rounded up to 16; 32 px for ``max_disp=16, d_ext=16``,
  208 px for the official 192 + 16): :func:`to_onnx` refuses a narrower dynamic export, the file records
  the bound (``sg_stereo.min_dynamic_width``) and the ONNX predictor refuses narrower inputs by name;
* **GwcNet-g, MSNet3D, IGEV**: the group-wise correlation is split into chunks of shifts sized for the
  export resolution (memory only; the values do not depend on it).

The exporter is PyTorch's TorchScript-based ``torch.onnx.export(..., dynamo=False)`` at opset 17 (IGEV's
``grid_sample`` needs >= 16). Under tracing the cost volumes gather one slice per shift
(``sg_stereo.ops.shifted_right``), which exports with a symbolic width (``Tensor.unfold`` would not); eager
calls write each shift's overlap into the volume instead, the same values. The dynamo exporter (``dynamo=True``) was tried as
well: MSNet2D took about 2 minutes on 2 CPU cores, and its dynamic GwcNet-g/MSNet3D graphs kept the traced
width (ONNX Runtime failed on another size).

The sg_stereo config (JSON) and the input contract are stored in the ONNX metadata (keys
``sg_stereo.*``), so ``StereoPredictor("model.onnx", backend="onnxruntime")`` prepares images the same way.

Command line (``sg_stereo/commands/export.py``)::

    sg-stereo export MODEL_DIR OUT.onnx --height 384 --width 1248 [--dynamic]

checks the file against ONNX Runtime on the CPU and prints the max |ORT - PyTorch| in pixels.
"""

from __future__ import annotations

import math
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import torch
from torch import nn

from .ops import uncertainty as distribution_std

__all__ = [
    "DEFAULT_OPSET",
    "ExportCheck",
    "ExportError",
    "OnnxStereoGraph",
    "check_onnx",
    "metadata_for",
    "min_dynamic_width",
    "to_onnx",
]

DEFAULT_OPSET = 17
INPUT_NAMES = ("left", "right")
OUTPUT_NAMES = ("disparity", "uncertainty")
#: ONNX metadata keys written by :func:`to_onnx` (read by :mod:`sg_stereo.inference.onnx_backend`).
META_PREFIX = "sg_stereo."
FORMAT_VERSION = "1"


class ExportError(RuntimeError):
    """The export or its ONNX Runtime check failed; the message is one line naming the step, the ONNX node
    (when ONNX Runtime names one) and the input size."""


def _one_line(error: BaseException) -> str:
    text = " ".join(str(error).split()) or type(error).__name__
    return text if len(text) <= 600 else text[:597] + "..."


def describe_ort_failure(error: BaseException) -> str:
    """ONNX Runtime's error, shortened to the failing node and its message: ``Reshape node
    '/model/backbone/Reshape_29': ... Input shape:{...}, requested shape:{...}`` (source paths and C++
    signatures dropped)."""
    import re

    text = " ".join(str(error).split())
    found = re.search(r"running (\w+) node\. Name:'([^']*)' Status Message: (.*)", text)
    if not found:
        return _one_line(error)
    op, name, message = found.groups()
    message = re.sub(r"^\S+:\d+ \S+?\(.*?\)\s*", "", message)  # "file.h:91 onnxruntime::Fn(args) "
    return _one_line(RuntimeError(f"{op} node '{name}': {message}"))


class OnnxStereoGraph(nn.Module):
    """What is exported: ``(left, right) -> (disparity, uncertainty)``, ``[B, H, W]`` each, in eval mode."""

    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.model = model

    def forward(self, left: torch.Tensor, right: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out = self.model(left, right)
        if out.probability is None or out.bin_values is None:  # a head without a distribution
            return out.disparity, torch.full_like(out.disparity, float("nan"))
        return out.disparity, distribution_std(out.probability, out.bin_values)


def _check_size(model: Any, height: Any, width: Any) -> tuple[int, int]:
    cfg = model.config
    m, least = cfg.input_multiple, cfg.min_input_size
    for name, v in (("height", height), ("width", width)):
        if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
            raise ValueError(f"{name} must be a positive integer, got {v!r}")
        if v % m or v < least:
            raise ValueError(f"{cfg.backbone} needs {name} a multiple of {m}" + (f" and >= {least}" if least else "")
                             + f", got {v} (the padded input size; the predictor pads images to it)")
    return height, width


def min_dynamic_width(model: Any) -> int:
    """The narrowest input a dynamic-width graph of ``model`` is valid for (0: no bound beyond the model's).

    MobileStereoNet-2D's per-shift loop is unrolled at export; shifts at least as wide as the quarter-width
    image are skipped by PyTorch, so every traced shift must fit: ``W / 4 > max |s|``.
    """
    cfg = model.config
    if cfg.backbone != "msnet2d":
        return 0
    shift0 = -cfg.d_ext // 4
    widest = max(shift0 + cfg.num_bins - 1, -shift0)
    m = cfg.input_multiple
    return math.ceil(4 * (widest + 1) / m) * m


def metadata_for(model: Any, height: int, width: int, dynamic: bool) -> dict[str, str]:
    """The ``sg_stereo.*`` ONNX metadata of an export: the config JSON and the input contract."""
    cfg = model.config
    return {
        META_PREFIX + "format_version": FORMAT_VERSION,
        META_PREFIX + "config": cfg.to_json_string(use_diff=False),
        META_PREFIX + "backbone": cfg.backbone,
        META_PREFIX + "normalization": cfg.normalization,
        META_PREFIX + "input_multiple": str(cfg.input_multiple),
        META_PREFIX + "min_input_size": str(cfg.min_input_size),
        META_PREFIX + "dynamic": "1" if dynamic else "0",
        META_PREFIX + "min_dynamic_width": str(min_dynamic_width(model) if dynamic else 0),
        META_PREFIX + "export_height": str(height),
        META_PREFIX + "export_width": str(width),
    }


@dataclass
class ExportCheck:
    """ONNX Runtime (CPU) against PyTorch on random inputs, per checked size ``(B, H, W)``."""

    sizes: list[tuple[int, int, int]] = field(default_factory=list)
    disparity: list[float] = field(default_factory=list)  # max |ORT - PyTorch| px, per size
    uncertainty: list[float] = field(default_factory=list)

    @property
    def max_disparity_diff(self) -> float:
        return max(self.disparity, default=float("nan"))

    @property
    def max_uncertainty_diff(self) -> float:
        return max(self.uncertainty, default=float("nan"))

    def lines(self) -> list[str]:
        return [f"  {b}x3x{h}x{w}: max |ORT - PyTorch| disparity {d:.3g} px, uncertainty {u:.3g} px"
                for (b, h, w), d, u in zip(self.sizes, self.disparity, self.uncertainty)]


def _random_inputs(model: Any, batch: int, height: int, width: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """A random textured pair with a constant shift, prepared as the model expects."""
    from .image_processing import normalize

    g = torch.Generator().manual_seed(seed)
    shift = 3
    base = torch.rand(batch, 3, height, width + shift, generator=g) * 255.0
    left, right = base[..., shift:], base[..., :width]
    x = normalize(torch.cat([left, right]), model.config.normalization)
    return x[:batch].contiguous(), x[batch:].contiguous()


def check_onnx(path: str | os.PathLike, model: nn.Module, sizes: Sequence[tuple[int, int, int]], seed: int = 0,
               threads: int | None = None) -> ExportCheck:
    """Run the exported file with ONNX Runtime (CPU) and the PyTorch model on the same random inputs.

    Args:
        sizes: ``(B, H, W)`` input sizes to check (prepared sizes: multiples of the input multiple).
        threads: ONNX Runtime intra-op threads (default: its own choice).
    """
    from .inference.onnx_backend import create_session

    session = create_session(path, threads=threads)
    graph = OnnxStereoGraph(model).eval()
    result = ExportCheck()
    for k, (b, h, w) in enumerate(sizes):
        left, right = _random_inputs(model, b, h, w, seed + k)
        with torch.inference_mode():
            ref_d, ref_u = graph(left, right)
        try:
            got_d, got_u = session.run(list(OUTPUT_NAMES), {"left": left.numpy(), "right": right.numpy()})
        except Exception as error:  # noqa: BLE001  (onnxruntime's own exception types)
            raise ExportError(f"ONNX Runtime fails on {path} at input size {b}x3x{h}x{w}: "
                              f"{describe_ort_failure(error)}") from error
        result.sizes.append((b, h, w))
        result.disparity.append(float(abs(torch.from_numpy(got_d) - ref_d).max()))
        result.uncertainty.append(float(abs(torch.from_numpy(got_u) - ref_u).max()))
    return result


def to_onnx(
    model: nn.Module,
    path: str | os.PathLike,
    height: int,
    width: int,
    dynamic: bool = False,
    *,
    opset: int = DEFAULT_OPSET,
    check: bool = True,
    check_sizes: Sequence[tuple[int, int, int]] | None = None,
) -> ExportCheck | None:
    """Export ``model`` to an ONNX file ``path``.

    Args:
        model: an :class:`~sg_stereo.SGStereoModel` (float32; exported in eval mode on the CPU, its own
            mode, device and dtype are restored afterwards).
        height, width: the traced (padded) input size: multiples of ``config.input_multiple``, at least
            ``config.min_input_size``. With ``dynamic=False`` it is the only size the graph accepts.
        dynamic: dynamic H and W (see the module docstring for each backbone's limits). The batch is
            always dynamic.
        opset: ONNX opset (>= 16: IGEV's ``grid_sample``).
        check: run the file with ONNX Runtime on the CPU and compare with PyTorch (needs ``onnxruntime``).
        check_sizes: ``(B, H, W)`` sizes to check (default: ``(1, height, width)`` and, when dynamic,
            ``(2, height + m, width + 2 m)`` with ``m = config.input_multiple``).

    Returns:
        The :class:`ExportCheck` (max |ORT - PyTorch| per size), or ``None`` with ``check=False``.

    Raises:
        ExportError: tracing failed, or ONNX Runtime cannot run the file at a checked size (the message
            names the failing node and the size).
    """
    import onnx

    from .modeling_sg import SGStereoModel

    if not isinstance(model, SGStereoModel):
        raise TypeError(f"model must be an SGStereoModel, got {type(model).__name__}")
    if opset < 16:
        raise ValueError(f"opset must be >= 16 (grid_sample), got {opset}")
    height, width = _check_size(model, height, width)
    if dynamic and width < min_dynamic_width(model):
        raise ValueError(f"a dynamic {model.config.backbone} export needs width >= {min_dynamic_width(model)} "
                         f"(every cost-volume shift must fit the traced width), got {width}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    device, dtype, was_training = next(model.parameters()).device, next(model.parameters()).dtype, model.training
    model.to(device="cpu", dtype=torch.float32).eval()
    try:
        graph = OnnxStereoGraph(model).eval()
        left, right = _random_inputs(model, 1, height, width, seed=0)
        spatial = {2: "height", 3: "width"} if dynamic else {}
        out_spatial = {1: "height", 2: "width"} if dynamic else {}
        axes = {"left": {0: "batch", **spatial}, "right": {0: "batch", **spatial},
                "disparity": {0: "batch", **out_spatial}, "uncertainty": {0: "batch", **out_spatial}}
        with warnings.catch_warnings(), torch.no_grad():
            warnings.simplefilter("ignore")  # tracer warnings: Python-level shape checks are constants
            try:
                torch.onnx.export(graph, (left, right), str(path), input_names=list(INPUT_NAMES),
                                  output_names=list(OUTPUT_NAMES), dynamic_axes=axes, opset_version=opset,
                                  do_constant_folding=True, dynamo=False)
            except Exception as error:  # noqa: BLE001  (the exporter raises many kinds)
                raise ExportError(f"torch.onnx.export of {model.config.backbone} at 1x3x{height}x{width} failed: "
                                  f"{_one_line(error)}") from error
        proto = onnx.load(str(path))
        for key, value in metadata_for(model, height, width, dynamic).items():
            entry = proto.metadata_props.add()
            entry.key, entry.value = key, value
        proto.doc_string = f"sg_stereo {model.config.backbone}: (left, right) -> (disparity, uncertainty)"
        onnx.save(proto, str(path))
        if not check:
            return None
        m = model.config.input_multiple
        sizes = check_sizes or ([(1, height, width)] + ([(2, height + m, width + 2 * m)] if dynamic else []))
        return check_onnx(path, model, sizes)
    finally:
        model.to(device=device, dtype=dtype)
        model.train(was_training)
