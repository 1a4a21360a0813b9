"""The predictor: :class:`StereoPredictor` (reusable) and :func:`predict` (one-off).

They take image pairs in any form :func:`~sg_stereo.inference.load_image` accepts, prepare them with
a :class:`~sg_stereo.image_processing.StereoImageProcessor` (normalise, pad at the top and on the
right), run the network, crop the outputs back and return a :class:`PredictionResult` per pair.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from ..cpu import retained_heap
from ..image_processing import Padding, StereoImageProcessor
from ..modeling_sg import SGStereoModel
from ..optimization import auto_dtype, optimize_for_inference
from ..ops import uncertainty as distribution_std
from .consistency import DEFAULT_LR_THRESHOLD, left_right_check, right_view_input
from .images import ImageInput, check_value_range, load_pair, split_images
from .tiling import DEFAULT_OVERLAP, Tile, plan_tiles, predict_tiled, tile_pixels
from .visualize import OutputOptions, PredictionResult, _as_rgb_uint8, make_prediction_result

__all__ = ["BACKENDS", "StereoPredictor", "predict"]

#: ``backend=`` of :class:`StereoPredictor`: the PyTorch model, or an exported ``.onnx`` file in ONNX Runtime.
BACKENDS = ("torch", "onnxruntime")


def _check_batch_size(batch_size: Any) -> int:
    if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
        raise ValueError(f"batch_size must be a positive integer, got {batch_size!r}")
    return batch_size


def _per_item(name: str, value: Any, n: int) -> list[Any]:
    if isinstance(value, np.ndarray) and value.ndim == 0:
        value = value.item()
    if isinstance(value, (list, tuple, np.ndarray)):
        if len(value) != n:
            raise ValueError(f"{name} has {len(value)} entries for {n} image pairs")
        return list(value)
    return [value] * n


def _resolve_dtype(dtype: torch.dtype | str | None) -> torch.dtype | None:
    if isinstance(dtype, str):
        if not isinstance(getattr(torch, dtype, None), torch.dtype):
            raise ValueError(f"unknown dtype {dtype!r}")
        dtype = getattr(torch, dtype)
    if dtype is not None and not dtype.is_floating_point:
        raise ValueError(f"dtype must be a floating-point dtype, got {dtype}")
    return dtype


#: The factors ``StereoPredictor(input_scale=...)`` accepts (inclusive).
INPUT_SCALE_RANGE = (0.25, 4.0)
#: The factor ``input_scale="auto"`` upscales by: the one the shipped model's 96 px held-out set chose among 1.25,
#: 1.5, 1.75 and 2 (``docs/learning_curves.md``, "Input upscaling").
AUTO_SCALE = 1.5
#: ``input_scale="auto"`` keeps the upscaled pass's disparity only where both passes put a pixel below this fraction
#: of the upscaled pass's reach (``max_disp / AUTO_SCALE``); elsewhere the pair's own pass answers.
AUTO_REACH_FRACTION = 0.9


def check_input_scale(value) -> float | str:
    """``value`` as a float if it is a number within :data:`INPUT_SCALE_RANGE`, ``"auto"`` as itself, else a
    ``ValueError`` naming it."""
    if isinstance(value, str) and value == "auto":
        return value
    low, high = INPUT_SCALE_RANGE
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not low <= value <= high:
        raise ValueError(f"input_scale must be a number between {low:g} and {high:g} or 'auto', got {value!r}")
    return float(value)


def parse_input_scale(text: str) -> float | str:
    """A command line's ``--input-scale`` value (``"auto"`` or a number) through :func:`check_input_scale`."""
    if text.strip() == "auto":
        return "auto"
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"input_scale must be a number between {INPUT_SCALE_RANGE[0]:g} and "
                         f"{INPUT_SCALE_RANGE[1]:g} or 'auto', got {text!r}") from None
    return check_input_scale(value)


def format_input_scale(value: float | str) -> str:
    """``1.5`` -> ``"1.5"``, ``"auto"`` -> ``"auto"``: for tables and file names."""
    return value if isinstance(value, str) else f"{value:g}"


class StereoPredictor:
    """Runs an :class:`~sg_stereo.SGStereoModel` on image pairs.

    Args:
        model: an :class:`~sg_stereo.SGStereoModel`, or a ``save_pretrained`` directory (or Hub id) to
            load one from; ``None`` (default): the shipped default model
            (:func:`sg_stereo.pretrained.default_model_path`; a ``FileNotFoundError`` says how to get it
            when it is not installed).
        device: where to run (default: the model's device for a model object; ``cuda`` if available,
            else ``cpu``, for a directory). A model object is moved there (``Module.to`` is in place).
        dtype: run the network in this dtype (e.g. ``torch.float16`` / ``torch.bfloat16`` on a GPU, or
            the string ``"float16"``); ``"auto"``: bfloat16 where it is fast (a CUDA device, a CPU with
            native bf16), else float32 (:func:`sg_stereo.optimization.auto_dtype`); default: the model's
            dtype (float32 when loading). A model object is converted in place. Outputs are always float32 numpy.
        optimize: run an inference-optimised copy of the model (BatchNorm folded, channels-last, the
            regression in bands of rows; :mod:`sg_stereo.optimization`): the same disparities up to float
            rounding, less time and memory. The copy is rebuilt when the model's weights change.
        batch_size: how many pairs of one size go through the network together when lists are given.
        padding_mode: ``"replicate"`` (default) or ``"zeros"`` -- see :mod:`sg_stereo.image_processing`.
        backend: ``"torch"`` (default) or ``"onnxruntime"``: then ``model`` is a ``.onnx`` file written by
            :func:`sg_stereo.export.to_onnx` (or an :class:`~sg_stereo.inference.onnx_backend.OnnxStereoModel`),
            run by ONNX Runtime on ``device`` ``"cpu"`` (default) or ``"cuda"``; ``dtype`` must be float32. The
            images are prepared exactly as for PyTorch, from the config stored in the file; a static-size
            export only takes images that pad to its size (else a ``ValueError`` names both sizes).
        max_megapixels: the largest network input per pass, in megapixels (``None``, default: the whole pair
            in one pass). A larger pair is cut into overlapping tiles that each fit, run one by one and blended
            (:mod:`sg_stereo.inference.tiling`), so that peak memory stays that of one tile whatever the image
            size; the result differs from the one-pass result only near the tile seams (``docs/performance.md``
            measures by how much).
        tile_overlap: the band (px) over which neighbouring tiles are blended; as much context again is
            added beyond it.
        retain_heap: with ``optimize`` on the CPU, keep freed memory in the process heap while a call runs
            and return it afterwards (:func:`sg_stereo.cpu.retained_heap`; glibc only): 0.8-0.9x the time of
            a large pass, for a higher peak (PSMNet at 384x1248: 2.6 GB instead of 1.9 GB;
            ``docs/performance.md``). ``False`` keeps the lower peak.
        input_scale: resize both images by this factor (bicubic; area-averaged when shrinking) before the
            network, and bring the disparity and uncertainty back to the input size (bilinear, divided by the
            factor). ``1`` (default) runs the images as they are. A factor above 1 costs about its square in time
            and memory and lowers the largest disparity the model can reach to ``(max_disp + d_ext) / factor``;
            on the shipped model 1.5 cuts the 96 px held-out set's bad-2 from 13.0 to 11.1 % and Motorcycle's from
            12.8 to 8.5 %, at about 2x the time and memory (``docs/learning_curves.md``, "Input upscaling").
            ``"auto"`` keeps the whole range and most of that precision: the pair runs as it is and upscaled by
            :data:`AUTO_SCALE`, and each pixel takes the upscaled answer where both passes put it within
            :data:`AUTO_REACH_FRACTION` of the upscaled pass's reach (``max_disp / AUTO_SCALE``), the pair's own
            answer elsewhere (the two passes' cost added: about 3.5x the default's time at 500x741).
            :meth:`padded_size` and :meth:`tiles` describe the network input, i.e. the resized pair (the pair
            itself under ``"auto"``), and a static-size ONNX export must match the resized size.

    ``processor`` (a :class:`~sg_stereo.image_processing.StereoImageProcessor`, made from the model's
    config at construction) prepares the images. The model is run under ``torch.inference_mode`` in
    eval mode; a model object that was in training mode is put back in training mode afterwards.
    """

    def __init__(
        self,
        model: SGStereoModel | str | os.PathLike | None = None,
        device: str | torch.device | None = None,
        dtype: torch.dtype | str | None = None,
        batch_size: int = 1,
        padding_mode: str = "replicate",
        backend: str = "torch",
        optimize: bool = True,
        max_megapixels: float | None = None,
        tile_overlap: int = DEFAULT_OVERLAP,
        retain_heap: bool = True,
        input_scale: float | str = 1.0,
    ) -> None:
        self.input_scale = check_input_scale(input_scale)
        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
        if max_megapixels is not None:
            if isinstance(max_megapixels, bool) or not isinstance(max_megapixels, (int, float)) or not max_megapixels > 0:
                raise ValueError(f"max_megapixels must be a number > 0 (or None), got {max_megapixels!r}")
            if backend == "onnxruntime":
                raise ValueError("max_megapixels (tiled inference) needs backend='torch'")
        if isinstance(tile_overlap, bool) or not isinstance(tile_overlap, int) or tile_overlap < 0:
            raise ValueError(f"tile_overlap must be an integer >= 0, got {tile_overlap!r}")
        self.max_megapixels = max_megapixels
        self.tile_overlap = tile_overlap
        self.backend = backend
        self.optimize = bool(optimize)
        if not isinstance(retain_heap, bool):
            raise TypeError(f"retain_heap must be True or False, got {retain_heap!r}")
        self.retain_heap = retain_heap
        self._optimized: tuple[tuple, SGStereoModel] | None = None
        auto = dtype == "auto"
        dtype = None if auto else _resolve_dtype(dtype)
        self.batch_size = _check_batch_size(batch_size)
        if model is None:
            if backend == "onnxruntime":
                raise ValueError("backend='onnxruntime' needs model= the path of an exported .onnx file")
            from ..pretrained import default_model_path

            model = default_model_path()
        if backend == "onnxruntime":
            from .onnx_backend import OnnxStereoModel

            if dtype not in (None, torch.float32):
                raise ValueError(f"backend='onnxruntime' runs the exported float32 graph, got dtype={dtype}")
            if not isinstance(model, OnnxStereoModel):
                if not isinstance(model, (str, os.PathLike)):
                    raise TypeError(f"backend='onnxruntime' needs the path of an exported .onnx file, got {type(model).__name__}")
                model = OnnxStereoModel(model, device=None if device is None else str(device))
            self.processor = StereoImageProcessor(model.normalization, model.input_multiple, model.min_input_size, padding_mode)
            self.model = model
            return
        if isinstance(model, (str, os.PathLike)):
            model = SGStereoModel.from_pretrained(model)
            if device is None:
                device = "cuda" if torch.cuda.is_available() else "cpu"
        elif not isinstance(model, SGStereoModel):
            raise TypeError(f"model must be an SGStereoModel or a save_pretrained directory, got {type(model).__name__}")
        if device is not None:
            model.to(torch.device(device))
        if auto:
            dtype = auto_dtype(next(model.parameters()).device)
        if dtype is not None:
            model.to(dtype)
        self.processor = StereoImageProcessor.from_model(model, padding_mode=padding_mode)
        self.model = model

    # ------------------------------------------------------------------------------ properties
    @property
    def config(self):
        return self.model.config

    @property
    def device(self) -> torch.device:
        """Where the inputs are prepared: the model's device (the CPU for ONNX Runtime, which copies them)."""
        if self.backend == "onnxruntime":
            return torch.device("cpu")
        return next(self.model.parameters()).device

    @property
    def dtype(self) -> torch.dtype:
        if self.backend == "onnxruntime":
            return torch.float32
        return next(self.model.parameters()).dtype

    @property
    def padding_mode(self) -> str:
        return self.processor.padding_mode

    def padded_size(self, height: int, width: int) -> tuple[int, int]:
        """The network input size for an ``H x W`` image: multiples of ``config.input_multiple``, at
        least the model's minimum input size."""
        return self.processor.padded_size(height, width)

    # --------------------------------------------------------------------------------- stages
    def prepare_pair(self, left: ImageInput, right: ImageInput, index: int | None = None, value_range: str = "auto"):
        """Load and check one pair: ``(left, right)`` ``float32 [3, H, W]`` in 0..255."""
        return load_pair(left, right, index, value_range)

    def pad(self, x: torch.Tensor) -> tuple[torch.Tensor, Padding]:
        """Pad ``[B, C, H, W]`` at the top and on the right; returns ``(padded, (top, right))``."""
        return self.processor.pad(x)

    def forward(self, left: torch.Tensor, right: torch.Tensor, padding: tuple[int, int]) -> tuple[torch.Tensor, torch.Tensor]:
        """The network on prepared inputs (``processor.preprocess``): ``(disparity, uncertainty)``,
        float32 ``[B, H, W]`` on the CPU, the padding cropped."""
        if self.backend == "onnxruntime":
            disp, unc = self.model(left.numpy(), right.numpy())
            return (self.processor.postprocess(torch.from_numpy(disp), padding),
                    self.processor.postprocess(torch.from_numpy(unc), padding))
        if self.optimize:
            with torch.inference_mode():
                disp, unc = self._optimized_model().disparity_and_uncertainty(left, right)
                return (self.processor.postprocess(disp, padding).float().cpu(),
                        self.processor.postprocess(unc, padding).float().cpu())
        model = self.model
        was_training = model.training
        model.eval()
        try:
            with torch.inference_mode():
                out = model(left, right)
                disp = self.processor.postprocess(out.disparity, padding).float()
                if out.probability is None or out.bin_values is None:  # a head without a distribution
                    unc = torch.full_like(disp, float("nan"))
                else:
                    prob = self.processor.postprocess(out.probability, padding).float()
                    unc = distribution_std(prob, out.bin_values.float())
                return disp.cpu(), unc.cpu()
        finally:
            if was_training:
                model.train()

    def _optimized_model(self) -> SGStereoModel:
        """The inference-optimised copy of ``self.model``, rebuilt when a weight, buffer, dtype or device
        changed (parameter versions count in-place updates such as optimiser steps)."""
        tensors = list(self.model.parameters()) + list(self.model.buffers())
        key = tuple((id(t), t._version, t.dtype, t.device) for t in tensors)
        if self._optimized is None or self._optimized[0] != key:
            self._optimized = (key, optimize_for_inference(self.model))
        return self._optimized[1]

    def infer(self, left: torch.Tensor, right: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Run the network on a batch of same-size pairs.

        Args:
            left, right: ``[B, 3, H, W]`` float images with values 0..255 (any device).

        Returns:
            ``(disparity, uncertainty)``, float32 ``[B, H, W]`` on the CPU, cropped to ``H x W``.
        """
        if self.input_scale == "auto":
            return self._infer_auto(left, right)
        if self.input_scale != 1.0:
            return self._infer_rescaled(left, right, self.input_scale)
        return self._infer_at_size(left, right)

    def _infer_auto(self, left: torch.Tensor, right: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`infer` with ``input_scale="auto"``: the pair's own pass, and the pass upscaled by
        :data:`AUTO_SCALE` where both put the pixel within :data:`AUTO_REACH_FRACTION` of the upscaled reach."""
        disp, unc = self._infer_at_size(left, right)
        limit = AUTO_REACH_FRACTION * float(self.config.max_disp) / AUTO_SCALE
        if not bool((disp <= limit).any()):  # nothing the upscaled pass could reach: skip it
            return disp, unc
        fine_disp, fine_unc = self._infer_rescaled(left, right, AUTO_SCALE)
        fine = (disp <= limit) & (fine_disp <= limit)
        return torch.where(fine, fine_disp, disp), torch.where(fine, fine_unc, unc)

    def _infer_rescaled(self, left: torch.Tensor, right: torch.Tensor, s: float) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`infer` at input scale ``s``: the pair resized by it, the maps resized back and divided by the
        horizontal factor the network actually saw (``round(W * s) / W``, which differs from ``s`` on narrow images)."""
        height, width = left.shape[-2:]
        size = (max(1, round(height * s)), max(1, round(width * s)))
        mode = dict(mode="bicubic", align_corners=False) if s > 1 else dict(mode="area")
        with torch.inference_mode():
            lx, rx = (torch.nn.functional.interpolate(x.to(self.device).float(), size=size, **mode).clamp_(0, 255)
                      for x in (left, right))
        disp, unc = self._infer_at_size(lx, rx)
        factor = size[1] / width
        back = lambda m: torch.nn.functional.interpolate(m[:, None], size=(height, width), mode="bilinear",  # noqa: E731
                                                         align_corners=False)[:, 0] / factor
        return back(disp), back(unc)

    def _infer_at_size(self, left: torch.Tensor, right: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if self.backend == "onnxruntime":
            self.model.check_size(*self.padded_size(*left.shape[-2:]), image_size=tuple(left.shape[-2:]))
        tiles = self.tiles(*left.shape[-2:])
        # the optimised CPU path also keeps freed memory in the heap for the call (sg_stereo.cpu.retained_heap)
        with retained_heap(self.retain_heap and self.backend == "torch" and self.optimize and self.device.type == "cpu"):
            if len(tiles) == 1:
                return self._infer_one(left, right)
            from tqdm.auto import tqdm

            with tqdm(total=len(tiles), desc="tiles", unit="tile", leave=False, disable=None) as bar:
                return predict_tiled(left, right, self._infer_one, tiles, self.tile_overlap,
                                     progress=lambda done, total: bar.update(1))

    def tiles(self, height: int, width: int) -> list[Tile]:
        """The tiles an ``H x W`` pair is run in (one, the whole image, without ``max_megapixels``)."""
        if self.max_megapixels is None:
            return plan_tiles(height, width, height * width, 0, 0, 0)
        reach = int(self.config.max_disp + self.config.d_ext)
        return plan_tiles(height, width, int(self.max_megapixels * 1e6), reach, self.tile_overlap, self.tile_overlap,
                          pixels=tile_pixels(self.processor.input_multiple, self.processor.min_input_size))

    def _infer_one(self, left: torch.Tensor, right: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        with torch.inference_mode():
            lx, rx, padding = self.processor.preprocess(left, right, device=self.device, dtype=self.dtype)
        return self.forward(lx, rx, padding)

    def make_result(
        self,
        disparity: torch.Tensor | np.ndarray,
        uncertainty: torch.Tensor | np.ndarray,
        focal_length: float | None = None,
        baseline: float | None = None,
        colormap: str = "turbo",
        color_range: tuple[float, float] | None = None,
        left_image: torch.Tensor | np.ndarray | None = None,
    ) -> PredictionResult:
        """Numpy outputs, colour map and depth for one pair (``[H, W]`` maps; ``left_image`` 0..255)."""
        options = OutputOptions.create(focal_length, baseline, colormap, color_range)
        return make_prediction_result(disparity, uncertainty, options, left_image)

    # ---------------------------------------------------------------------------------- public
    def predict(
        self,
        left: ImageInput | Sequence[ImageInput],
        right: ImageInput | Sequence[ImageInput],
        *,
        focal_length: float | Sequence[float] | None = None,
        baseline: float | Sequence[float] | None = None,
        value_range: str = "auto",
        colormap: str = "turbo",
        color_range: tuple[float, float] | None = None,
        batch_size: int | None = None,
        rectify: Any = None,
        lr_check: bool = False,
        lr_threshold: float = DEFAULT_LR_THRESHOLD,
    ) -> PredictionResult | list[PredictionResult]:
        """Predict the disparity of one pair, or of lists of pairs.

        Args:
            left, right: one image each, or equally long lists (or ``[B, 3, H, W]`` tensors) of images.
            focal_length, baseline: for ``depth`` (both or neither); a number, or one per pair.
            value_range: ``"auto"``, ``"0-1"`` or ``"0-255"`` for float inputs (:mod:`~sg_stereo.inference.images`).
            colormap: colour map of ``colored`` (:data:`COLORMAPS`).
            color_range: ``(vmin, vmax)`` of the colour map (default: 0 to the 99th percentile).
            batch_size: overrides the predictor's ``batch_size``.
            rectify: rectify each pair first (:mod:`sg_stereo.rectify`): a calibration file (OpenCV YAML/XML,
                KITTI ``calib_cam_to_cam.txt``, Middlebury ``calib.txt``) or :class:`~sg_stereo.rectify.StereoRig`,
                or ``"auto"`` (from feature matches, no calibration). Every output is then in the rectified
                left view (``result.rectification`` holds the rectified pair; ``result.left_image`` is the
                rectified left view); from a calibration, depth uses the rectified focal length and baseline
                unless ``focal_length``/``baseline`` are given.
            lr_check: also run the mirrored, swapped pair and mark in ``result.valid`` the pixels whose left
                and right disparities agree within ``lr_threshold`` px (:mod:`~sg_stereo.inference.consistency`;
                twice the network time).

        Returns:
            A :class:`PredictionResult`, or a list of them (in input order) for list/batch inputs.
        """
        # every option is checked once, here, before any image is loaded (depth per pair)
        options = OutputOptions.create(None, None, colormap, color_range)
        check_value_range(value_range)
        bs = _check_batch_size(self.batch_size if batch_size is None else batch_size)
        lefts, left_batch = split_images(left, "left")
        rights, right_batch = split_images(right, "right")
        if left_batch != right_batch or len(lefts) != len(rights):
            raise ValueError(
                f"left and right must both be single images or both lists of the same length, got "
                f"{len(lefts) if left_batch else 'one image'} left and {len(rights) if right_batch else 'one image'} right"
            )
        n = len(lefts)
        if not isinstance(lr_check, bool):
            raise TypeError(f"lr_check must be True or False, got {lr_check!r}")
        if lr_check and not (isinstance(lr_threshold, (int, float)) and not isinstance(lr_threshold, bool) and lr_threshold > 0):
            raise ValueError(f"lr_threshold must be a number > 0, got {lr_threshold!r}")
        rectifications = self._check_rectify(rectify, n)
        per_pair = [options.with_depth(f, b) for f, b in zip(_per_item("focal_length", focal_length, n), _per_item("baseline", baseline, n))]
        # Consecutive pairs of equal size are batched (padding, and so the result, is then the same
        # as one pair at a time); images are loaded lazily, so long lists do not fill the memory.
        results: list[PredictionResult] = []
        batch: list[tuple[int, torch.Tensor, torch.Tensor]] = []
        rectified: dict[int, Any] = {}

        def flush() -> None:
            lb = torch.stack([lt for _, lt, _ in batch]).to(self.device)
            rb = torch.stack([rt for _, _, rt in batch]).to(self.device)
            disp, unc = self.infer(lb, rb)
            valid = None
            if lr_check:
                disp_right = self.infer(*right_view_input(lb, rb))[0].flip(-1)
                valid = left_right_check(disp, disp_right, float(lr_threshold))
            for k, (i, lt, _) in enumerate(batch):
                results.append(make_prediction_result(disp[k], unc[k], per_pair[i], lt,
                                                      None if valid is None else valid[k], rectified.pop(i, None)))
            batch.clear()

        for i in range(n):
            lt, rt = load_pair(lefts[i], rights[i], i if left_batch else None, value_range, checked=True)
            if rectifications[i] is not None:
                lt, rt, rectified[i], per_pair[i] = self._rectify(lt, rt, rectifications[i], per_pair[i],
                                                                  focal_length is None)
            if batch and (batch[0][1].shape != lt.shape or len(batch) == bs):
                flush()
            batch.append((i, lt, rt))
        flush()
        return results if left_batch else results[0]

    __call__ = predict

    @staticmethod
    def _check_rectify(rectify: Any, n: int) -> list[Any]:
        """``rectify`` per pair, each calibration file read once (its errors raised before any image is loaded)."""
        if rectify is None:
            return [None] * n
        from ..rectify import StereoRig, load_calibration

        if isinstance(rectify, (list, tuple)):
            items = _per_item("rectify", list(rectify), n)
        else:
            items = [rectify] * n
        loaded: dict[Any, Any] = {}
        out = []
        for item in items:
            if item is None or (isinstance(item, str) and item == "auto") or isinstance(item, StereoRig):
                out.append(item)
            elif isinstance(item, (str, os.PathLike)):
                if item not in loaded:
                    loaded[item] = load_calibration(item)
                out.append(loaded[item])
            else:
                raise TypeError(f"rectify must be None, 'auto', a calibration file or a StereoRig, got {type(item).__name__}")
        return out

    @staticmethod
    def _rectify(left: torch.Tensor, right: torch.Tensor, how: Any, options: OutputOptions, default_depth: bool):
        """The rectified pair as ``[3, H, W]`` 0..255 tensors, the :class:`~sg_stereo.rectify.RectifiedPair`
        and the output options (depth from the rectified calibration when none was given)."""
        from ..rectify import rectify

        pair = rectify(_as_rgb_uint8(left), _as_rgb_uint8(right), how)
        calib = pair.calibration
        if default_depth and calib is not None and calib.doffs == 0 and options.depth is None:
            options = options.with_depth(calib.fx, calib.baseline)
        as_tensor = lambda a: torch.from_numpy(a).permute(2, 0, 1).float()  # noqa: E731
        return as_tensor(pair.left), as_tensor(pair.right), pair, options

    def __repr__(self) -> str:
        if self.backend == "onnxruntime":
            return (f"StereoPredictor(backend='onnxruntime', model={self.model!r}, batch_size={self.batch_size}, "
                    f"padding_mode={self.padding_mode!r})")
        return (
            f"StereoPredictor(backbone={self.config.backbone!r}, device={self.device}, dtype={self.dtype}, "
            f"batch_size={self.batch_size}, padding_mode={self.padding_mode!r}"
            + (f", input_scale={self.input_scale!r})" if self.input_scale == "auto" else
               f", input_scale={self.input_scale:g})" if self.input_scale != 1.0 else ")")
        )


def predict(
    left: ImageInput | Sequence[ImageInput],
    right: ImageInput | Sequence[ImageInput],
    model: SGStereoModel | str | os.PathLike | None = None,
    *,
    device: str | torch.device | None = None,
    dtype: torch.dtype | str | None = None,
    batch_size: int = 1,
    padding_mode: str = "replicate", backend: str = "torch", optimize: bool = True,
    max_megapixels: float | None = None,
    input_scale: float | str = 1.0,
    **options: Any,
) -> PredictionResult | list[PredictionResult]:
    """One-off prediction: ``StereoPredictor(model, device, dtype, batch_size, padding_mode, backend, optimize,
    max_megapixels, input_scale=input_scale).predict(left, right, **options)``.

    ``options``: ``focal_length``, ``baseline``, ``value_range``, ``colormap``, ``color_range``, ``rectify``,
    ``lr_check``, ``lr_threshold`` (see :meth:`StereoPredictor.predict`). ``model=None`` (default) uses the shipped default model
    (:mod:`sg_stereo.pretrained`). For many calls, build a :class:`StereoPredictor` once (a directory is
    loaded on every ``predict`` call).
    """
    predictor = StereoPredictor(model, device=device, dtype=dtype, batch_size=batch_size, padding_mode=padding_mode,
                                backend=backend, optimize=optimize, max_megapixels=max_megapixels,
                                input_scale=input_scale)
    return predictor.predict(left, right, **options)
