"""Benchmark evaluation: run a model over a stereo dataset and score it.

:func:`evaluate` predicts every pair of a dataset (a :class:`datasets.Dataset` from
:mod:`sg_stereo.data`, or any sequence of sample dicts), with :class:`~sg_stereo.StereoPredictor`
(full images, padded and unpadded), and scores the prediction with
:class:`~sg_stereo.metrics.MetricAccumulator` (EPE, D1, bad-1/2/3; per image and over the set) on
each available mask. Each part of the result is computed by a scorer of :mod:`sg_stereo.scorers` (one
class each, fed batch by batch), and :mod:`sg_stereo.evaluation_tables` prints the result as text
(re-exported here).

**The masking rule** (the one rule of the package: ``scripts/evaluate.py`` and the evaluations that
:mod:`sg_stereo.training` writes into ``eval_results.json`` and the model card both go through
:func:`evaluate`):

* ``all``: the sample's ``valid`` and ``0 < gt``, finite: KITTI ``disp_occ`` (all pixels with ground
  truth), Middlebury finite ground truth, SceneFlow-format sets (``sceneflow``, ``synthetic``)
  ``0 < gt < max_disp``;
* ``noc``: ``valid_noc`` when the sample has it (KITTI ``disp_noc``, Middlebury ``mask0nocc``);
* KITTI 2015 (samples with an ``obj_map``): ``all_bg``/``all_fg`` and ``noc_bg``/``noc_fg``, with
  ``obj_map > 0`` the foreground (the benchmark's D1-bg / D1-fg / D1-all).

The upper bound ``gt < max_disp`` is applied to the SceneFlow-format sets only, with ``max_disp`` the
model's range by default (the PSMNet/GwcNet/MSNet SceneFlow protocol); KITTI and Middlebury are scored
on every pixel with ground truth, as their benchmarks are (whatever the model's range). An explicit
``max_disp`` restricts every mask of every dataset. Samples without ground truth (test splits) are only
predicted (e.g. to write a KITTI submission).

``evaluate`` returns a JSON-serialisable dict::

    {"dataset": ..., "model": ..., "images": N, "seconds": ..., "masks": ["all", "noc", ...],
     "summary": {"all": {"images", "epe", "d1", "bad1", "bad2", "bad3", "epe_pooled", ...}, ...},
     "per_image": [{"name": "000000_10", "height": H, "width": W, "all": {...}, "noc": {...}}, ...]}

``summary[mask][metric]`` is the mean over images (the GwcNet/MSNet convention) and
``summary[mask][metric + "_pooled"]`` the value over all valid pixels of all images (the KITTI devkit
convention). :func:`format_summary` prints them as a table.

Optional extras (keywords of :func:`evaluate`, flags of ``sg-stereo evaluate``):

* ``by_range=True`` / ``--by-range``: ``result["by_range"][mask][bin]`` with ``bin`` one of ``low``
  (``gt < 10``), ``mid`` (``10 <= gt < max_disp - 10``) and ``high`` (``gt >= max_disp - 10``), with
  ``max_disp`` the **model's** range (``config.max_disp``), pooled over all pixels of all images
  (:class:`~sg_stereo.metrics.RangeAccumulator`). Each bin only holds pixels of its mask, so ``low`` is
  ``0 < gt < 10`` and, on the SceneFlow-format sets (masks ``gt < max_disp``), ``high`` is
  ``max_disp - 10 <= gt < max_disp``; on KITTI / Middlebury / folders (no upper bound) ``high`` also
  holds every pixel beyond the model's range. :func:`format_by_range` prints it.
* ``confidence=True`` / ``--confidence``: ``result["confidence"]``: the sparsification curve of the
  predictor's ``uncertainty`` (the std of the predicted distribution) against the ``all`` mask's errors,
  its oracle and the AUSE (:func:`sg_stereo.metrics.sparsification`, curves in px, not normalised;
  ``ause_normalized`` divides by the EPE), over at most ``confidence_pixels`` pixels per image (a fixed
  random subset, seed 0). :func:`format_confidence` prints it.
* ``multimodality=True`` / ``--multimodality``: ``result["multimodality"]``: the mean share of the
  predicted distribution's mass outside +-1 bin of its mode over the ``all`` pixels
  (:func:`sg_stereo.metrics.multimodality`); it needs the full-resolution distribution, which the
  predictor does not keep, so it costs a second forward pass per batch (:func:`multimodality_of`,
  PyTorch backend only).
* ``scorers=[...]``: any :class:`~sg_stereo.scorers.Scorer` of your own (``update(sample, prediction)``
  per pair, then ``write(result)``): an extra is one class.
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np
import torch

from .inference import PredictionResult, StereoPredictor
from .evaluation_tables import format_by_range, format_confidence, format_summary
from .metrics import MetricAccumulator
from .data.registry import DATASET_SPECS, dataset_names, get_dataset_spec
from .modeling_sg import SGStereoModel
from .scorers import (
    ConfidenceScorer,
    KittiSubmissionWriter,
    MetricScorer,
    MultimodalityScorer,
    Prediction,
    RangeScorer,
    Scorer,
    accumulator_summary,
    multimodality_of,
)

__all__ = ["EVAL_DATASETS", "Scorer", "constant_prediction", "dataset_root", "evaluate", "evaluation_max_disp",
           "format_by_range", "format_confidence", "format_summary", "load_eval_dataset", "median_disparity",
           "multimodality_of", "same_size_batches", "sample_masks"]

#: Dataset names understood by :func:`load_eval_dataset` (and ``sg-stereo evaluate``): the dataset registry's,
#: :mod:`sg_stereo.data.registry` (``folder``: your own folders, :func:`sg_stereo.data.load_folder`).
EVAL_DATASETS = dataset_names()
#: The SceneFlow-format datasets, scored on ``gt < max_disp`` (the masking rule above: ``DatasetSpec.bounded``).
SCENEFLOW_FORMAT = tuple(n for n in EVAL_DATASETS if DATASET_SPECS[n].bounded)
#: The default split of each dataset for evaluation (the held-out split of a training run).
DEFAULT_SPLITS = {n: DATASET_SPECS[n].eval_split for n in EVAL_DATASETS}


def canonical_dataset(name: str) -> str:
    """``"KITTI_2015"`` -> ``"kitti2015"``; raises ``ValueError`` for a name outside :data:`EVAL_DATASETS`."""
    try:
        return get_dataset_spec(name).name
    except ValueError:
        raise ValueError(f"unknown evaluation dataset {name!r}; expected one of {EVAL_DATASETS}") from None


def evaluation_max_disp(name: str | None, model_max_disp: float, max_disp: float | None = None) -> float | None:
    """The upper bound of the masks (the masking rule): ``max_disp`` if given, else the model's range for
    the SceneFlow-format sets and none for the others."""
    if max_disp is not None:
        return max_disp
    try:
        return model_max_disp if name is not None and get_dataset_spec(name).bounded else None
    except ValueError:  # a dataset of the caller's own, not of the table: no upper bound
        return None


def dataset_root(name: str, root: Any) -> Any:
    """The root argument of the loaders: ``kitti-mix`` also takes ``"ROOT2012,ROOT2015"``."""
    if get_dataset_spec(name).multi_root and isinstance(root, (str, os.PathLike)) and "," in str(root):
        return tuple(p.strip() for p in str(root).split(","))
    return root


def load_eval_dataset(name: str, root: str | os.PathLike, split: str | None = None, max_disp: float | None = None, **kwargs: Any):
    """The evaluation dataset (uint8 images, no augmentation) by name.

    Args:
        name: one of :data:`EVAL_DATASETS`.
        root: the dataset root (the layouts of :mod:`sg_stereo.data.loaders`; ``kitti-mix``: a folder
            holding both KITTI sets or ``"ROOT2012,ROOT2015"``).
        split: SceneFlow/synthetic ``"test"``/``"train"``; KITTI ``"val"``/``"train"``/``"trainval"``/``"test"``;
            Middlebury ``"train"``/``"test"``; folder ``"val"``/``"train"``/``"all"`` (default: :data:`DEFAULT_SPLITS`).
        max_disp: SceneFlow-format sets: ``valid`` requires ``gt < max_disp`` (default 192); ignored otherwise
            (pass ``max_disp`` to :func:`evaluate` to restrict every dataset).
        **kwargs: loader options (``pass_``, ``list_file``, ``resolution``, ``val_ids``, ...).
    """
    from .data import build_dataset

    spec = get_dataset_spec(canonical_dataset(name))
    split = spec.eval_split if split is None else split
    for option, value in spec.eval_options.items():  # KITTI: ``all`` = disp_occ; ``noc`` from disp_noc as valid_noc
        kwargs.setdefault(option, value)
    if max_disp is None and spec.bounded:  # the others are scored on every pixel with ground truth
        max_disp = 192
    return build_dataset(spec.name, dataset_root(spec.name, root), split, max_disp=max_disp, **kwargs)


def _to_numpy(x: Any) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        return x.detach().cpu().numpy()
    return np.asarray(x)


def sample_masks(sample: dict[str, Any], max_disp: float | None = None) -> dict[str, np.ndarray]:
    """The evaluation masks of one sample (see the module docstring); ``{}`` without ground truth."""
    if "disparity" not in sample:
        return {}
    gt = _to_numpy(sample["disparity"]).astype(np.float32)
    base = np.isfinite(gt) & (gt > 0)
    if max_disp is not None:
        base &= gt < max_disp
    valid = _to_numpy(sample["valid"]).astype(bool) if "valid" in sample else np.ones_like(base)
    masks = {"all": base & valid}
    if "valid_noc" in sample:
        masks["noc"] = base & _to_numpy(sample["valid_noc"]).astype(bool)
    if "obj_map" in sample:
        fg = _to_numpy(sample["obj_map"]) > 0
        for key in list(masks):
            masks[f"{key}_bg"] = masks[key] & ~fg
            masks[f"{key}_fg"] = masks[key] & fg
    for key, m in masks.items():
        if m.shape != gt.shape:
            raise ValueError(f"sample {sample.get('name', '?')}: mask {key} is {m.shape}, ground truth {gt.shape}")
    return masks


def _prediction(sample: dict[str, Any], index: int, result: PredictionResult, max_disp: float | None) -> Prediction:
    """What the scorers see of one predicted sample: the predictor's output with its ground truth and masks."""
    name = str(sample.get("name") or f"{index:06d}")
    masks = sample_masks(sample, max_disp)
    gt = _to_numpy(sample["disparity"]).astype(np.float32) if masks else None
    if gt is not None and gt.shape != result.disparity.shape:
        raise ValueError(f"sample {name}: ground truth {gt.shape} and prediction {result.disparity.shape} "
                         "differ in size")
    return Prediction(index, name, result.disparity, getattr(result, "uncertainty", None), gt, masks)


def _size(sample: dict[str, Any]) -> tuple[int, ...]:
    """The left image's ``(H, W)`` without loading it; a path or a PIL image gets a key of its own."""
    left = sample["left"]
    shape = getattr(left, "shape", None)
    if shape is None:
        return (id(left),)  # a path or a PIL image: never batched with another size assumption
    if isinstance(left, torch.Tensor) and left.dim() == 3:
        return tuple(left.shape[-2:])
    return tuple(shape[:2])


def same_size_batches(dataset: Sequence[dict[str, Any]] | Any, n: int,
                      batch_size: int) -> Iterator[list[dict[str, Any]]]:
    """The first ``n`` samples of ``dataset``, in order, as batches of consecutive samples of one image size,
    at most ``batch_size`` each (a path or PIL image, whose size is unknown before loading, is a batch of its own).

    :func:`evaluate` hands each to :meth:`StereoPredictor.predict`, which runs it as one batch. The grouping
    stays here rather than handing the predictor plain chunks of ``batch_size`` samples because a batch's
    composition changes a model's floating-point rounding (a chunk boundary inside a run of one size would
    give other batches, hence other numbers), :func:`multimodality_of` stacks one size per batch, and only
    one batch of samples (with their ground truth) is held at a time.
    """
    batch: list[dict[str, Any]] = []
    for i in range(n):
        sample = dataset[i]
        if batch and (len(batch) >= batch_size or _size(batch[0]) != _size(sample)):
            yield batch
            batch = []
        batch.append(sample)
    if batch:
        yield batch


def evaluate(
    model: SGStereoModel | StereoPredictor | str | os.PathLike,
    dataset: Sequence[dict[str, Any]] | Any,
    *,
    dataset_name: str | None = None,
    max_disp: float | None = None,
    max_images: int | None = None,
    batch_size: int = 1,
    device: str | torch.device | None = None,
    dtype: torch.dtype | str | None = None,
    padding_mode: str = "replicate",
    save_kitti_submission: str | os.PathLike | None = None,
    progress: bool = False,
    by_range: bool = False,
    range_low: float = 10.0,
    range_high_margin: float = 10.0,
    confidence: bool = False,
    confidence_pixels: int = 20000,
    multimodality: bool = False,
    multimodality_radius: float | None = None,
    scorers: Sequence[Scorer] = (),
) -> dict[str, Any]:
    """Predict and score every pair of ``dataset``.

    Args:
        model: an :class:`~sg_stereo.SGStereoModel`, a :class:`~sg_stereo.StereoPredictor` or a
            ``save_pretrained`` directory.
        dataset: indexable samples with ``name``, ``left``, ``right`` (uint8 ``[3, H, W]`` tensors or
            anything :func:`~sg_stereo.inference.load_image` accepts) and optionally ``disparity``,
            ``valid``, ``valid_noc``, ``obj_map`` (the layout of :mod:`sg_stereo.data.loaders`).
        dataset_name: recorded in the result. For the SceneFlow-format sets (``"sceneflow"``,
            ``"synthetic"``) the masks also require ``gt < max_disp`` with ``max_disp`` defaulting to
            ``model.config.max_disp`` (:func:`evaluation_max_disp`).
        max_disp: if set, every mask also requires ``gt < max_disp``.
        max_images: only the first ``max_images`` samples.
        batch_size: consecutive samples of one size predicted together.
        device, dtype, padding_mode: for the :class:`StereoPredictor` (ignored for a predictor).
        save_kitti_submission: a folder to write every prediction to as a KITTI 16-bit PNG
            (``round(d * 256)``, ``0`` where ``d <= 0``) named ``<sample name>.png`` (the left
            image's name, e.g. ``000000_10.png``). For the KITTI 2015 server, zip them as ``disp_0/``.
        progress: show a tqdm progress bar.
        by_range: add ``result["by_range"]``: the metrics of every mask for ground truth ``< range_low``,
            in ``[range_low, config.max_disp - range_high_margin)`` and ``>= config.max_disp -
            range_high_margin`` (pooled over the set; see the module docstring for what each bin holds).
        confidence: add ``result["confidence"]``: sparsification curve, oracle and AUSE of the predicted
            ``uncertainty`` on the ``all`` mask (``None`` when the model gives no uncertainty).
        confidence_pixels: at most this many ``all`` pixels per image enter the curve (a fixed random
            subset, seed 0, so runs are reproducible).
        multimodality: add ``result["multimodality"]``: mean share of the distribution's mass outside
            +-1 bin of its mode over the ``all`` pixels (a second forward pass per batch; PyTorch backend).
        multimodality_radius: the window's half-width in pixels instead of one bin width (to compare
            models whose bins differ in width: 4 px in bilinear mode, 1 px in trilinear mode).
        scorers: more :class:`~sg_stereo.scorers.Scorer` instances (fresh ones: a scorer keeps its
            state), run after the built-in ones on every batch; each writes its own keys into the result.

    Returns:
        The result dict described in the module docstring (and the keys of ``scorers``).
    """
    predictor = model if isinstance(model, StereoPredictor) else StereoPredictor(
        model, device=device, dtype=dtype, batch_size=batch_size, padding_mode=padding_mode
    )
    max_disp = evaluation_max_disp(dataset_name, predictor.config.max_disp, max_disp)
    if max_images is not None and max_images < 1:
        raise ValueError(f"max_images must be >= 1, got {max_images}")
    n = len(dataset) if max_images is None else min(len(dataset), max_images)
    if n == 0:
        raise ValueError("the dataset is empty")
    metrics = MetricScorer()
    parts: list[Scorer] = [metrics]
    if by_range:
        parts.append(RangeScorer(predictor.config.max_disp, range_low, range_high_margin))
    if confidence:
        parts.append(ConfidenceScorer(confidence_pixels, seed=0))
    if multimodality:
        parts.append(MultimodalityScorer(predictor, multimodality_radius))
    if save_kitti_submission is not None:
        parts.append(KittiSubmissionWriter(save_kitti_submission))
    parts.extend(scorers)
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=n, desc=f"evaluate {dataset_name or ''}".strip(), unit="pair")
    start, done = time.perf_counter(), 0
    for batch in same_size_batches(dataset, n, predictor.batch_size):
        results = predictor.predict([s["left"] for s in batch], [s["right"] for s in batch])
        predictions = [_prediction(s, done + k, r, max_disp) for k, (s, r) in enumerate(zip(batch, results))]
        for part in parts:
            part.update_batch(batch, predictions)
        done += len(batch)
        if bar is not None:
            bar.update(len(batch))
            if (running := metrics.running("all")) is not None:
                bar.set_postfix(epe=f"{running['epe']:.3f}", d1=f"{running['d1']:.2f}")
    if bar is not None:
        bar.close()
    seconds = time.perf_counter() - start
    out = {"dataset": dataset_name, "model": predictor.config.backbone, "max_disp": max_disp, "images": n,
           "seconds": seconds, "seconds_per_image": seconds / n}
    for part in parts:
        part.write(out)
    return out


def constant_prediction(dataset, value: float, max_disp: float | None = None, max_images: int | None = None) -> dict[str, Any]:
    """The scores of predicting one disparity, ``value``, at every pixel: the reference a trained model must
    beat to have learnt matching rather than the data's disparity prior (``value``: e.g. the training
    ground truth's median, see :func:`median_disparity`). Same masks and metrics as :func:`evaluate`;
    returns ``{mask: summary}`` (``summary["all"]["epe"]`` is the constant's EPE)."""
    accumulators: dict[str, MetricAccumulator] = {}
    n = len(dataset) if max_images is None else min(len(dataset), max_images)
    for i in range(n):
        sample = dataset[i]
        masks = sample_masks(sample, max_disp)
        if not masks:
            continue
        gt = _to_numpy(sample["disparity"]).astype(np.float32)
        guess = np.full_like(gt, float(value))
        for key, mask in masks.items():
            accumulators.setdefault(key, MetricAccumulator()).update(guess, gt, mask, str(sample.get("name", i)))
    if not accumulators:
        raise ValueError("no sample of the dataset has ground truth")
    summary = accumulator_summary(accumulators)
    for s in summary.values():
        s["value"] = float(value)
    return summary


def median_disparity(dataset, max_images: int = 100, max_disp: float | None = None) -> float:
    """The median valid ground-truth disparity over (at most ``max_images``, evenly spread) samples of
    ``dataset``: the best single guess in L1 that a model can learn from its training data alone."""
    n = len(dataset)
    if n == 0:
        raise ValueError("the dataset is empty")
    picks = np.unique(np.linspace(0, n - 1, min(n, max_images)).round().astype(int))
    values = []
    for i in picks:
        sample = dataset[int(i)]
        masks = sample_masks(sample, max_disp)
        if masks:
            values.append(_to_numpy(sample["disparity"]).astype(np.float32)[masks["all"]])
    if not values:
        raise ValueError("no sample of the dataset has ground truth")
    return float(np.median(np.concatenate(values)))
