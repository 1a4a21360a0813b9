"""Running an exported ``.onnx`` file (:func:`sg_stereo.export.to_onnx`) with ONNX Runtime.

:class:`OnnxStereoModel` reads the ``sg_stereo.*`` metadata written at export (the sg_stereo config and
the input contract: normalisation, input multiple, minimum size, a fixed size or dynamic H/W), so that
``StereoPredictor("model.onnx", backend="onnxruntime")`` prepares images exactly as for the PyTorch
model; only the network runs in ONNX Runtime.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["OnnxStereoModel", "create_session"]

_PREFIX = "sg_stereo."


def _import_ort():
    try:
        import onnxruntime
    except ImportError:
        raise ImportError("backend='onnxruntime' needs the onnxruntime package: pip install 'sg-stereo[onnx]'") from None
    return onnxruntime


def _providers(ort: Any, device: str | None) -> list[str]:
    kind = "cpu" if device is None else str(device).split(":")[0]
    if kind == "cpu":
        return ["CPUExecutionProvider"]
    if kind == "cuda":
        if "CUDAExecutionProvider" not in ort.get_available_providers():
            raise ValueError(f"device {device!r}: this onnxruntime has no CUDAExecutionProvider (install onnxruntime-gpu)")
        return ["CUDAExecutionProvider", "CPUExecutionProvider"]
    raise ValueError(f"device must be 'cpu' or 'cuda' for backend='onnxruntime', got {device!r}")


def create_session(path: str | os.PathLike, device: str | None = None, threads: int | None = None):
    """An ``onnxruntime.InferenceSession`` of ``path`` (CPU by default; ``threads`` intra-op threads)."""
    ort = _import_ort()
    options = ort.SessionOptions()
    if threads is not None:
        options.intra_op_num_threads = threads
    return ort.InferenceSession(str(path), sess_options=options, providers=_providers(ort, device))


class OnnxStereoModel:
    """An exported sg_stereo graph and what the predictor needs to know about it.

    Args:
        path: a ``.onnx`` file written by :func:`sg_stereo.export.to_onnx`.
        device: ``"cpu"`` (default) or ``"cuda"`` (needs ``onnxruntime-gpu``).
        threads: ONNX Runtime intra-op threads (default: its own choice).

    Attributes:
        config: the :class:`~sg_stereo.SGConfig` of the exported model.
        fixed_size: ``(H, W)`` of a static-size export, ``None`` for dynamic H and W.
    """

    def __init__(self, path: str | os.PathLike, device: str | None = None, threads: int | None = None) -> None:
        from ..configuration_sg import SGConfig

        self.path = Path(path)
        if not self.path.is_file():
            raise ValueError(f"{self.path}: no such ONNX file")
        self.session = create_session(self.path, device, threads)
        meta = self.session.get_modelmeta().custom_metadata_map
        if _PREFIX + "config" not in meta:
            raise ValueError(f"{self.path}: not an sg_stereo export (no {_PREFIX}config metadata; use sg_stereo.export.to_onnx)")
        config = json.loads(meta[_PREFIX + "config"])
        config.pop("transformers_version", None)
        self.config = SGConfig.from_dict(config)
        self.normalization = meta.get(_PREFIX + "normalization", self.config.normalization)
        self.input_multiple = int(meta.get(_PREFIX + "input_multiple", self.config.input_multiple))
        self.min_input_size = int(meta.get(_PREFIX + "min_input_size", self.config.min_input_size))
        self.dynamic = meta.get(_PREFIX + "dynamic", "0") == "1"
        self.export_size = (int(meta[_PREFIX + "export_height"]), int(meta[_PREFIX + "export_width"]))
        self.fixed_size: tuple[int, int] | None = None if self.dynamic else self.export_size
        self.min_width = int(meta.get(_PREFIX + "min_dynamic_width", "0"))
        self.device = "cuda" if self.session.get_providers()[0] == "CUDAExecutionProvider" else "cpu"

    def check_size(self, height: int, width: int, image_size: tuple[int, int] | None = None) -> None:
        """``ValueError`` naming the sizes when a static-size graph cannot take ``height x width``."""
        if self.fixed_size is not None and (height, width) != self.fixed_size:
            fh, fw = self.fixed_size
            image = f" (images of {image_size[0]}x{image_size[1]})" if image_size else ""
            raise ValueError(
                f"{self.path.name} was exported for a fixed input size of {fh}x{fw} (H x W); these inputs pad to "
                f"{height}x{width}{image}: export with dynamic=True (sg-stereo export --dynamic) or at {height}x{width}"
            )
        if width < self.min_width:
            image = f" (images of {image_size[0]}x{image_size[1]})" if image_size else ""
            raise ValueError(f"{self.path.name} ({self.config.backbone}, dynamic) needs inputs at least {self.min_width} px "
                             f"wide; these pad to {height}x{width}{image}")

    def __call__(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Prepared ``float32 [B, 3, H, W]`` pair -> ``(disparity, uncertainty)`` ``float32 [B, H, W]``."""
        self.check_size(*left.shape[-2:])
        feeds = {"left": np.ascontiguousarray(left, dtype=np.float32), "right": np.ascontiguousarray(right, dtype=np.float32)}
        disparity, uncertainty = self.session.run(["disparity", "uncertainty"], feeds)
        return disparity, uncertainty

    def __repr__(self) -> str:
        size = "dynamic" if self.fixed_size is None else f"{self.fixed_size[0]}x{self.fixed_size[1]}"
        return f"OnnxStereoModel({str(self.path)!r}, backbone={self.config.backbone!r}, size={size})"
