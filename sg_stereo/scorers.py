"""Scorers: the parts of :func:`sg_stereo.evaluation.evaluate`'s result, one class each.

:func:`~sg_stereo.evaluation.evaluate` predicts a dataset batch by batch and hands every scorer each
batch: the dataset's sample dicts and one :class:`Prediction` per sample (the predicted disparity and
uncertainty with the ground truth and the masks of the masking rule, :func:`~sg_stereo.evaluation.sample_masks`).
When every pair is predicted, each scorer writes its part into the result dict, in the order the scorers
were given.

A scorer (a :class:`Scorer`) has

* ``update(sample, prediction)``: one pair (the default ``update_batch`` calls it once per pair, in
  dataset order);
* ``update_batch(samples, predictions)``: one batch, the consecutive pairs of one size that the predictor
  ran together; override it for a score that needs the whole batch (:class:`MultimodalityScorer` runs a
  second forward pass on it);
* ``write(result)``: adds its keys to ``evaluate``'s result dict; the default writes ``result()`` under
  the class's ``key``.

The scorers of ``evaluate``'s keywords: :class:`MetricScorer` (``masks``, ``summary``, ``per_image``:
always), :class:`RangeScorer` (``by_range=True``), :class:`ConfidenceScorer` (``confidence=True``),
:class:`MultimodalityScorer` (``multimodality=True``) and :class:`KittiSubmissionWriter`
(``save_kitti_submission=``, writes files, no key). :class:`EdgeScorer` (errors near ground-truth depth
edges and away from them) has no keyword: pass it as ``evaluate(..., scorers=[EdgeScorer()])``, as any new
extra, which is one more subclass.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .inference import StereoPredictor
from .metrics import EDGE_JUMP, EDGE_RADIUS, EdgeAccumulator, MetricAccumulator, RangeAccumulator, sparsification
from .metrics import multimodality as _multimodality
from .modeling_sg import SGStereoModel

__all__ = ["ConfidenceScorer", "EdgeScorer", "KittiSubmissionWriter", "MetricScorer", "MultimodalityScorer", "Prediction",
           "RangeScorer", "Scorer", "accumulator_summary", "finite_or_none", "multimodality_of"]


def finite_or_none(value: Any) -> Any:
    """``None`` for ``None`` or a NaN float (JSON has no NaN), else ``value`` unchanged."""
    return None if value is None or (isinstance(value, float) and math.isnan(value)) else value


def accumulator_summary(accumulators: Mapping[str, MetricAccumulator]) -> dict[str, dict[str, Any]]:
    """``{mask: MetricAccumulator.summary()}`` made JSON-ready: NaN -> ``None``, ``images`` an int."""
    summary = {key: {k: finite_or_none(v) for k, v in acc.summary().items()} for key, acc in accumulators.items()}
    for record in summary.values():
        record["images"] = int(record["images"])
    return summary


@dataclass
class Prediction:
    """One predicted pair with what it is scored against.

    Attributes:
        index: the sample's position in the dataset.
        name: the sample's ``name`` (``f"{index:06d}"`` when it has none): per-image records, file names.
        disparity: float32 ``[H, W]``, the predicted disparity in pixels.
        uncertainty: float32 ``[H, W]``, the predictor's uncertainty (the std of the predicted distribution;
            NaN for a head without one), or ``None`` when the predictor gives none.
        ground_truth: float32 ``[H, W]`` disparity, or ``None`` for a sample without ground truth.
        masks: ``{mask name: bool [H, W]}``, the masks of the masking rule in their order (``all`` first);
            ``{}`` without ground truth.
    """

    index: int
    name: str
    disparity: np.ndarray
    uncertainty: np.ndarray | None
    ground_truth: np.ndarray | None
    masks: dict[str, np.ndarray]


class Scorer:
    """The base of the scorers: subclasses override ``update`` (or ``update_batch``) and ``result`` (or
    ``write``). A scorer is stateful: one instance scores one ``evaluate`` call."""

    #: the result key :meth:`write` fills with :meth:`result`.
    key: str = ""

    def update(self, sample: dict[str, Any], prediction: Prediction) -> None:
        """Take one predicted pair into the score."""

    def update_batch(self, samples: Sequence[dict[str, Any]], predictions: Sequence[Prediction]) -> None:
        """Take one batch (consecutive pairs of one size, as the predictor ran them): ``update`` per pair."""
        for sample, prediction in zip(samples, predictions):
            self.update(sample, prediction)

    def result(self) -> Any:
        """The JSON-serialisable value of :attr:`key` once every pair is in."""
        raise NotImplementedError(f"{type(self).__name__} defines neither result() nor write()")

    def write(self, result: dict[str, Any]) -> None:
        """Add this scorer's part to ``evaluate``'s result dict: ``result[self.key] = self.result()``."""
        if not self.key:
            raise ValueError(f"{type(self).__name__} has no key to write its result under")
        result[self.key] = self.result()


class MetricScorer(Scorer):
    """EPE, D1 and bad-1/2/3 of every mask: ``result["masks"]`` (in the order first seen),
    ``result["summary"][mask]`` (mean over images and ``*_pooled``, :class:`~sg_stereo.metrics.MetricAccumulator`)
    and ``result["per_image"]``: one ``{"name", "height", "width", mask: metrics, ...}`` per pair, pairs
    without ground truth included (no mask keys)."""

    def __init__(self) -> None:
        self.accumulators: dict[str, MetricAccumulator] = {}
        self.per_image: list[dict[str, Any]] = []

    def update(self, sample: dict[str, Any], prediction: Prediction) -> None:
        height, width = prediction.disparity.shape
        record: dict[str, Any] = {"name": prediction.name, "height": int(height), "width": int(width)}
        for key, mask in prediction.masks.items():
            accumulator = self.accumulators.setdefault(key, MetricAccumulator())
            metrics = accumulator.update(prediction.disparity, prediction.ground_truth, mask, prediction.name)
            record[key] = {k: finite_or_none(v) for k, v in metrics.items() if k != "name"}
        self.per_image.append(record)

    def running(self, mask: str = "all") -> dict[str, float] | None:
        """The summary of ``mask`` so far (for a progress bar); ``None`` before its first image."""
        accumulator = self.accumulators.get(mask)
        return accumulator.summary() if accumulator is not None and accumulator.per_image else None

    def write(self, result: dict[str, Any]) -> None:
        result["masks"] = list(self.accumulators)
        result["summary"] = accumulator_summary(self.accumulators)
        result["per_image"] = self.per_image


class RangeScorer(Scorer):
    """``result["by_range"][mask][bin]``: the metrics of every mask split by the ground truth's place in the
    model's range (bins ``low``/``mid``/``high``, :class:`~sg_stereo.metrics.RangeAccumulator`, pooled over
    all pixels), and ``result["by_range_model_max_disp"]``, the range the bins are cut from.

    Args:
        model_max_disp: the model's ``config.max_disp``.
        low: ``low`` is ``gt < low``.
        high_margin: ``high`` is ``gt >= model_max_disp - high_margin``.
    """

    def __init__(self, model_max_disp: float, low: float = 10.0, high_margin: float = 10.0) -> None:
        self.model_max_disp = float(model_max_disp)
        self.low, self.high_margin = low, high_margin
        self.accumulators: dict[str, RangeAccumulator] = {}

    def update(self, sample: dict[str, Any], prediction: Prediction) -> None:
        for key, mask in prediction.masks.items():
            if key not in self.accumulators:
                self.accumulators[key] = RangeAccumulator(self.model_max_disp, self.low, self.high_margin)
            self.accumulators[key].update(prediction.disparity, prediction.ground_truth, mask)

    def write(self, result: dict[str, Any]) -> None:
        result["by_range"] = {key: {name: {k: finite_or_none(v) for k, v in record.items()}
                                    for name, record in acc.summary().items()}
                              for key, acc in self.accumulators.items()}
        result["by_range_model_max_disp"] = self.model_max_disp


class EdgeScorer(Scorer):
    """``result["by_edge"][mask][region]``: the metrics of every mask split into the pixels within ``radius``
    px of a ground-truth depth edge (``edge``) and the others (``interior``), pooled over all pixels
    (:class:`~sg_stereo.metrics.EdgeAccumulator`), and ``result["by_edge_settings"]``.

    The edges are found on the whole ground truth (every finite pixel ``> 0``, whatever the mask), so a mask
    that leaves out far disparities does not make edges of its own.

    Args:
        radius: the ``edge`` region's half-width (px) around an edge pixel.
        jump: a difference of more than ``jump`` px between 4-neighbours is an edge.
        holes_are_edges: a pixel beside one without ground truth is on an edge (right for a dense ground
            truth, whose holes are occlusions; pass ``False`` for a sparse one such as KITTI's).
    """

    def __init__(self, radius: int = EDGE_RADIUS, jump: float = EDGE_JUMP, holes_are_edges: bool = True) -> None:
        self.radius, self.jump, self.holes_are_edges = int(radius), float(jump), bool(holes_are_edges)
        self.accumulators: dict[str, EdgeAccumulator] = {}

    def update(self, sample: dict[str, Any], prediction: Prediction) -> None:
        if prediction.ground_truth is None:
            return
        gt = prediction.ground_truth
        gt = np.where(np.isfinite(gt) & (gt > 0), gt, np.nan).astype(np.float32)
        for key, mask in prediction.masks.items():
            if key not in self.accumulators:
                self.accumulators[key] = EdgeAccumulator(self.radius, self.jump, self.holes_are_edges)
            self.accumulators[key].update(prediction.disparity, gt, mask)

    def write(self, result: dict[str, Any]) -> None:
        result["by_edge"] = {key: {name: {k: finite_or_none(v) for k, v in record.items()}
                                   for name, record in acc.summary().items()}
                             for key, acc in self.accumulators.items()}
        result["by_edge_settings"] = {"radius": self.radius, "jump": self.jump, "holes_are_edges": self.holes_are_edges}


class ConfidenceScorer(Scorer):
    """``result["confidence"]``: the sparsification curve of the predicted uncertainty against the ``all``
    mask's errors, its oracle and the AUSE (:func:`~sg_stereo.metrics.sparsification`; curves in px, not
    normalised), or ``None`` without any pixel with ground truth and a finite uncertainty.

    Pixels whose error or uncertainty is not finite are dropped (counted in ``dropped_nonfinite``); of the
    rest, at most ``pixels_per_image`` per image enter the curve, a random subset drawn from one generator
    seeded with ``seed`` and advanced image by image in dataset order, so a run is reproducible.
    """

    key = "confidence"

    def __init__(self, pixels_per_image: int = 20000, seed: int = 0) -> None:
        if pixels_per_image < 1:
            raise ValueError(f"confidence_pixels must be >= 1, got {pixels_per_image}")
        self.pixels_per_image = pixels_per_image
        self.rng = np.random.default_rng(seed)
        self.errors: list[np.ndarray] = []  # float64 [n_i] per image
        self.uncertainty: list[np.ndarray] = []  # float64 [n_i] per image
        self.dropped = 0

    def update(self, sample: dict[str, Any], prediction: Prediction) -> None:
        mask, uncertainty = prediction.masks.get("all"), prediction.uncertainty
        if mask is None or uncertainty is None or not np.isfinite(np.asarray(uncertainty)[mask]).any():
            return
        errors = np.abs(prediction.disparity.astype(np.float64) - prediction.ground_truth)[mask]
        uncertainty = np.asarray(uncertainty, dtype=np.float64)[mask]
        finite = np.isfinite(errors) & np.isfinite(uncertainty)
        self.dropped += int((~finite).sum())
        errors, uncertainty = errors[finite], uncertainty[finite]
        if errors.size > self.pixels_per_image:
            pick = np.sort(self.rng.choice(errors.size, self.pixels_per_image, replace=False))
            errors, uncertainty = errors[pick], uncertainty[pick]
        self.errors.append(errors)
        self.uncertainty.append(uncertainty)

    def result(self) -> dict[str, Any] | None:
        if sum(e.size for e in self.errors) == 0:
            return None
        sp = sparsification(np.concatenate(self.errors), np.concatenate(self.uncertainty))
        return {"mask": "all", "pixels": sp["pixels"], "pixels_per_image": self.pixels_per_image,
                "dropped_nonfinite": self.dropped, "epe": sp["epe"], "ause": sp["ause"],
                "ause_normalized": sp["ause_normalized"], "normalized": False,
                "fractions": [float(v) for v in sp["fractions"]], "curve": [float(v) for v in sp["curve"]],
                "oracle": [float(v) for v in sp["oracle"]]}


class MultimodalityScorer(Scorer):
    """``result["multimodality"]``: the mean share of the predicted distribution's mass outside +-1 bin of
    its mode (or ``radius`` px) over the ``all`` pixels of every image (``mean`` is ``None`` without any).

    The predictor keeps no full-resolution distribution, so every batch goes through the network a second
    time (:func:`multimodality_of`, stacked as the predictor batched it: one size per batch).

    Args:
        predictor: a PyTorch-backend :class:`~sg_stereo.StereoPredictor` (its model, device, dtype, padding).
        radius: the window's half-width in pixels (default: one bin width).
    """

    key = "multimodality"

    def __init__(self, predictor: StereoPredictor, radius: float | None = None) -> None:
        if getattr(predictor, "backend", "torch") != "torch":
            raise ValueError("multimodality needs the PyTorch backend (the ONNX graph returns no distribution)")
        self.predictor, self.radius = predictor, radius
        self.total, self.pixels = 0.0, 0

    def update_batch(self, samples: Sequence[dict[str, Any]], predictions: Sequence[Prediction]) -> None:
        pairs = [self.predictor.prepare_pair(s["left"], s["right"]) for s in samples]
        lefts, rights = torch.stack([left for left, _ in pairs]), torch.stack([right for _, right in pairs])
        share, _ = multimodality_of(self.predictor, lefts, rights, radius=self.radius)  # [B, H, W]
        for k, prediction in enumerate(predictions):
            if "all" in prediction.masks:
                values = share[k].numpy()[prediction.masks["all"]]
                self.total += float(values.astype(np.float64).sum())
                self.pixels += int(values.size)

    def result(self) -> dict[str, Any]:
        return {"mask": "all", "pixels": self.pixels, "radius_px": self.radius,
                "mean": self.total / self.pixels if self.pixels else None}


class KittiSubmissionWriter(Scorer):
    """Writes every prediction to ``folder/<name>.png`` as a KITTI 16-bit PNG (``round(d * 256)``, ``0``
    where ``d <= 0``; :func:`~sg_stereo.data.formats.write_kitti_disparity`); adds nothing to the result."""

    def __init__(self, folder: str | os.PathLike) -> None:
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)

    def update(self, sample: dict[str, Any], prediction: Prediction) -> None:
        from .data.formats import write_kitti_disparity

        write_kitti_disparity(self.folder / f"{prediction.name}.png", prediction.disparity)

    def write(self, result: dict[str, Any]) -> None:
        pass


def multimodality_of(model: SGStereoModel | StereoPredictor, left: torch.Tensor, right: torch.Tensor,
                     valid: torch.Tensor | np.ndarray | None = None, radius: float | None = None,
                     padding_mode: str = "replicate") -> tuple[torch.Tensor, float]:
    """:func:`sg_stereo.metrics.multimodality` of a model's predicted distribution on one batch.

    Runs the (non-optimised) PyTorch model once in eval mode, takes its full-resolution distribution
    ``probability`` ``[B, D, H, W]`` and ``bin_values``, crops the padding and measures the share of mass
    outside +-1 bin of the mode.

    Args:
        model: an :class:`~sg_stereo.SGStereoModel` or a PyTorch-backend :class:`StereoPredictor` (its
            device, dtype and padding are used).
        left, right: ``[B, 3, H, W]`` (or ``[3, H, W]``) images with values 0..255.
        valid: optional bool ``[B, H, W]`` pixels for the mean.
        radius: window half-width in pixels (default: one bin width).
        padding_mode: for a model (a predictor keeps its own).

    Returns:
        ``(share, mean)``: float32 ``[B, H, W]`` on the CPU and its mean over ``valid`` (NaN if none).
    """
    predictor = model if isinstance(model, StereoPredictor) else StereoPredictor(model, padding_mode=padding_mode)
    if getattr(predictor, "backend", "torch") != "torch":
        raise ValueError("multimodality_of needs the PyTorch backend (the ONNX graph returns no distribution)")
    left, right = torch.as_tensor(left), torch.as_tensor(right)
    if left.dim() == 3:
        left, right = left.unsqueeze(0), right.unsqueeze(0)
    net = predictor.model
    was_training = net.training
    net.eval()
    try:
        with torch.inference_mode():
            lx, rx, padding = predictor.processor.preprocess(left.float(), right.float(), device=predictor.device, dtype=predictor.dtype)
            out = net(lx, rx)
            if out.probability is None or out.bin_values is None:
                raise ValueError("this model's head returns no distribution over bins")
            prob = predictor.processor.postprocess(out.probability, padding).float()
            share, _ = _multimodality(prob, out.bin_values.float(), None, radius)
    finally:
        if was_training:
            net.train()
    share = share.cpu()
    if valid is None:
        return share, float(share.double().mean())
    mask = torch.as_tensor(np.asarray(valid) if not isinstance(valid, torch.Tensor) else valid).to(torch.bool).reshape(share.shape)
    return share, float(share[mask].double().mean()) if bool(mask.any()) else float("nan")
