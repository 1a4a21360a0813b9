"""Benchmark evaluation: run a model over a stereo dataset and score it.

:func:`evaluate` predicts every pair of a dataset (a :class:`datasets.Dataset` from
:mod:`sg_stereo.data`, or any sequence of sample dicts), with :class:`~sg_stereo.StereoPredictor`
(full images, padded and unpadded), and scores the prediction with
:class:`~sg_stereo.metrics.MetricAccumulator` (EPE, D1, bad-1/2/3; per image and over the set) on
each available mask.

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
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch

from .inference import StereoPredictor
from .metrics import (
    METRIC_NAMES,
    RANGE_NAMES,
    MetricAccumulator,
    RangeAccumulator,
    sparsification,
)
from .metrics import multimodality as _multimodality
from .model_card import DATASETS
from .modeling_sg import SGStereoModel

__all__ = ["EVAL_DATASETS", "constant_prediction", "dataset_root", "evaluate", "median_disparity", "evaluation_max_disp", "format_summary", "load_eval_dataset",
           "main", "sample_masks", "format_by_range", "format_confidence", "multimodality_of"]

#: Dataset names understood by :func:`load_eval_dataset` (and ``scripts/evaluate.py``): the keys of the
#: package's one table of datasets, :data:`sg_stereo.model_card.DATASETS` (``folder``: your own folders,
#: :func:`sg_stereo.data.load_folder`).
EVAL_DATASETS = tuple(DATASETS)
#: The SceneFlow-format datasets, scored on ``gt < max_disp`` (see the masking rule above).
SCENEFLOW_FORMAT = ("synthetic", "sceneflow")
#: The default split of each dataset for evaluation (the held-out split of a training run).
DEFAULT_SPLITS = {name: "test" if name in SCENEFLOW_FORMAT else "train" if name == "middlebury" else "val"
                  for name in EVAL_DATASETS}


def canonical_dataset(name: str) -> str:
    """``"KITTI_2015"`` -> ``"kitti2015"``; raises ``ValueError`` for a name outside :data:`EVAL_DATASETS`."""
    keys = {k.replace("-", ""): k for k in EVAL_DATASETS}
    key = keys.get(str(name).lower().replace("_", "").replace("-", ""))
    if key is None:
        raise ValueError(f"unknown evaluation dataset {name!r}; expected one of {EVAL_DATASETS}")
    return key


def evaluation_max_disp(name: str | None, model_max_disp: float, max_disp: float | None = None) -> float | None:
    """The upper bound of the masks (the masking rule): ``max_disp`` if given, else the model's range for
    the SceneFlow-format sets and none for the others."""
    if max_disp is not None:
        return max_disp
    try:
        return model_max_disp if name is not None and canonical_dataset(name) in SCENEFLOW_FORMAT else None
    except ValueError:  # a dataset of the caller's own, not of the table: no upper bound
        return None


def dataset_root(name: str, root: Any) -> Any:
    """The root argument of the loaders: ``kitti-mix`` also takes ``"ROOT2012,ROOT2015"``."""
    if canonical_dataset(name) == "kitti-mix" and isinstance(root, (str, os.PathLike)) and "," in str(root):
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

    key = canonical_dataset(name)
    split = DEFAULT_SPLITS[key] if split is None else split
    if key.startswith("kitti"):
        kwargs.setdefault("mask", "occ")  # ``all`` = disp_occ; ``noc`` comes from disp_noc as valid_noc
    if max_disp is None and key != "folder":  # a folder is scored on every pixel with ground truth, like KITTI
        max_disp = 192
    return build_dataset(key, dataset_root(key, root), split, max_disp=max_disp, **kwargs)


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


def _finite(value: float) -> float | None:
    return None if value is None or (isinstance(value, float) and math.isnan(value)) else value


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

    Returns:
        The result dict described in the module docstring.
    """
    predictor = model if isinstance(model, StereoPredictor) else StereoPredictor(
        model, device=device, dtype=dtype, batch_size=batch_size, padding_mode=padding_mode
    )
    max_disp = evaluation_max_disp(dataset_name, predictor.config.max_disp, max_disp)
    n = len(dataset)
    if max_images is not None:
        if max_images < 1:
            raise ValueError(f"max_images must be >= 1, got {max_images}")
        n = min(n, max_images)
    if n == 0:
        raise ValueError("the dataset is empty")
    if confidence and confidence_pixels < 1:
        raise ValueError(f"confidence_pixels must be >= 1, got {confidence_pixels}")
    if multimodality and getattr(predictor, "backend", "torch") != "torch":
        raise ValueError("multimodality needs the PyTorch backend (the ONNX graph returns no distribution)")
    submission = Path(save_kitti_submission) if save_kitti_submission is not None else None
    if submission is not None:
        from .data.formats import write_kitti_disparity

        submission.mkdir(parents=True, exist_ok=True)

    accumulators: dict[str, MetricAccumulator] = {}
    range_accumulators: dict[str, RangeAccumulator] = {}
    model_max_disp = float(predictor.config.max_disp)
    rng = np.random.default_rng(0)
    conf_errors: list[np.ndarray] = []
    conf_uncertainty: list[np.ndarray] = []
    conf_state = {"missing": False, "dropped": 0}
    modality = {"sum": 0.0, "pixels": 0}
    per_image: list[dict[str, Any]] = []
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=n, desc=f"evaluate {dataset_name or ''}".strip(), unit="pair")

    def score(sample: dict[str, Any], disparity: np.ndarray, uncertainty: np.ndarray | None = None) -> None:
        name = str(sample.get("name") or f"{len(per_image):06d}")
        record: dict[str, Any] = {"name": name, "height": int(disparity.shape[0]), "width": int(disparity.shape[1])}
        masks = sample_masks(sample, max_disp)
        if masks:
            gt = _to_numpy(sample["disparity"]).astype(np.float32)
            if gt.shape != disparity.shape:
                raise ValueError(f"sample {name}: ground truth {gt.shape} and prediction {disparity.shape} differ in size")
            for key, mask in masks.items():
                acc = accumulators.setdefault(key, MetricAccumulator())
                metrics = acc.update(disparity, gt, mask, name)
                record[key] = {k: _finite(v) for k, v in metrics.items() if k != "name"}
                if by_range:
                    range_accumulators.setdefault(key, RangeAccumulator(model_max_disp, range_low, range_high_margin)).update(
                        disparity, gt, mask)
            if confidence and "all" in masks:
                collect_confidence(disparity, gt, masks["all"], uncertainty)
        per_image.append(record)
        if submission is not None:
            write_kitti_disparity(submission / f"{name}.png", disparity)

    def collect_confidence(disparity: np.ndarray, gt: np.ndarray, mask: np.ndarray, uncertainty: np.ndarray | None) -> None:
        if uncertainty is None or not np.isfinite(np.asarray(uncertainty)[mask]).any():
            conf_state["missing"] = conf_state["missing"] or bool(mask.any())
            return
        err = np.abs(disparity.astype(np.float64) - gt)[mask]
        unc = np.asarray(uncertainty, dtype=np.float64)[mask]
        finite = np.isfinite(err) & np.isfinite(unc)
        conf_state["dropped"] += int((~finite).sum())
        err, unc = err[finite], unc[finite]
        if err.size > confidence_pixels:
            pick = np.sort(rng.choice(err.size, confidence_pixels, replace=False))
            err, unc = err[pick], unc[pick]
        conf_errors.append(err)
        conf_uncertainty.append(unc)

    def collect_multimodality(samples: list[dict[str, Any]]) -> None:
        pairs = [predictor.prepare_pair(s["left"], s["right"]) for s in samples]
        lefts, rights = torch.stack([a for a, _ in pairs]), torch.stack([b for _, b in pairs])
        share, _ = multimodality_of(predictor, lefts, rights, radius=multimodality_radius)
        for k, sample in enumerate(samples):
            masks = sample_masks(sample, max_disp)
            if "all" in masks:
                values = share[k].numpy()[masks["all"]]
                modality["sum"] += float(values.astype(np.float64).sum())
                modality["pixels"] += int(values.size)

    start = time.perf_counter()
    batch: list[dict[str, Any]] = []

    def flush() -> None:
        results = predictor.predict([s["left"] for s in batch], [s["right"] for s in batch], batch_size=max(1, len(batch)))
        for sample, result in zip(batch, results):
            score(sample, result.disparity, getattr(result, "uncertainty", None))
        if multimodality:
            collect_multimodality(batch)
        if bar is not None:
            bar.update(len(batch))
            if "all" in accumulators and accumulators["all"].per_image:
                s = accumulators["all"].summary()
                bar.set_postfix(epe=f"{s['epe']:.3f}", d1=f"{s['d1']:.2f}")
        batch.clear()

    for i in range(n):
        sample = dataset[i]
        if batch and (len(batch) >= predictor.batch_size or _size(batch[0]) != _size(sample)):
            flush()
        batch.append(sample)
    if batch:
        flush()
    if bar is not None:
        bar.close()
    seconds = time.perf_counter() - start

    summary = {key: {k: _finite(v) for k, v in acc.summary().items()} for key, acc in accumulators.items()}
    for s in summary.values():
        s["images"] = int(s["images"])
    out = {
        "dataset": dataset_name,
        "model": predictor.config.backbone,
        "max_disp": max_disp,
        "images": n,
        "seconds": seconds,
        "seconds_per_image": seconds / n,
        "masks": list(accumulators),
        "summary": summary,
        "per_image": per_image,
    }
    if by_range:
        out["by_range"] = {key: {name: {k: _finite(v) for k, v in r.items()} for name, r in acc.summary().items()}
                           for key, acc in range_accumulators.items()}
        out["by_range_model_max_disp"] = model_max_disp
    if confidence:
        out["confidence"] = _confidence_record(conf_errors, conf_uncertainty, conf_state, confidence_pixels)
    if multimodality:
        out["multimodality"] = {"mask": "all", "pixels": modality["pixels"], "radius_px": multimodality_radius,
                                "mean": modality["sum"] / modality["pixels"] if modality["pixels"] else None}
    return out


def _confidence_record(errors: list[np.ndarray], uncertainty: list[np.ndarray], state: dict[str, Any],
                       per_image: int) -> dict[str, Any] | None:
    """``result["confidence"]`` from the collected pixels; ``None`` without any (no ground truth, or no
    uncertainty from the model)."""
    if not errors or sum(e.size for e in errors) == 0:
        return None
    sp = sparsification(np.concatenate(errors), np.concatenate(uncertainty))
    return {"mask": "all", "pixels": sp["pixels"], "pixels_per_image": per_image, "dropped_nonfinite": state["dropped"],
            "epe": sp["epe"], "ause": sp["ause"], "ause_normalized": sp["ause_normalized"], "normalized": False,
            "fractions": [float(v) for v in sp["fractions"]], "curve": [float(v) for v in sp["curve"]],
            "oracle": [float(v) for v in sp["oracle"]]}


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
    summary = {key: {k: _finite(v) for k, v in acc.summary().items()} for key, acc in accumulators.items()}
    for s in summary.values():
        s["images"] = int(s["images"])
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


def _size(sample: dict[str, Any]) -> tuple[int, ...]:
    left = sample["left"]
    shape = getattr(left, "shape", None)
    if shape is None:
        return (id(left),)  # a path or a PIL image: never batched with another size assumption
    if isinstance(left, torch.Tensor) and left.dim() == 3:
        return tuple(left.shape[-2:])
    return tuple(shape[:2])


def format_summary(result: dict[str, Any], pooled: bool = True) -> str:
    """A plain-text table of ``result["summary"]``: one row per mask (and its pooled values)."""
    header = ["mask", "images", "EPE", "D1 %", ">1px %", ">2px %", ">3px %"]
    rows = []
    for key, s in result.get("summary", {}).items():
        def fmt(v: Any, digits: int) -> str:
            return "-" if v is None else f"{v:.{digits}f}"

        rows.append([key, str(s["images"])] + [fmt(s[m], 3 if m == "epe" else 2) for m in METRIC_NAMES])
        if pooled:
            rows.append([f"{key} (pooled)", ""] + [fmt(s.get(f"{m}_pooled"), 3 if m == "epe" else 2) for m in METRIC_NAMES])
    title = f"{result.get('model')} on {result.get('dataset') or 'dataset'}: {result.get('images')} pairs, {result.get('seconds_per_image', 0):.3f} s/pair"
    if not rows:
        return title + "\n(no ground truth: nothing scored)"
    return _table(title, header, rows)


def _table(title: str, header: list[str], rows: list[list[str]]) -> str:
    widths = [max(len(r[i]) for r in [header] + rows) for i in range(len(header))]
    line = "  ".join(h.ljust(w) if i == 0 else h.rjust(w) for i, (h, w) in enumerate(zip(header, widths)))
    out = [title, line, "-" * len(line)]
    for r in rows:
        out.append("  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths))))
    return "\n".join(out)


def format_by_range(result: dict[str, Any], masks: Sequence[str] | None = ("all", "noc")) -> str:
    """A plain-text table of ``result["by_range"]`` (pooled metrics per ground-truth range), one row per
    mask and range; ``masks=None`` prints every mask."""
    by_range = result.get("by_range") or {}

    def fmt(v: Any, digits: int) -> str:
        return "-" if v is None else f"{v:.{digits}f}"

    def span(r: dict[str, Any]) -> str:
        lo, hi = r["range"]
        return f"[{'-inf' if lo is None else f'{lo:g}'}, {'inf' if hi is None else f'{hi:g}'})"

    rows = []
    for key, bins in by_range.items():
        if masks is not None and key not in masks:
            continue
        for name in RANGE_NAMES:
            r = bins[name]
            rows.append([f"{key} {name}", span(r), str(r["pixels"])] + [fmt(r[m], 3 if m == "epe" else 2) for m in METRIC_NAMES])
    title = f"errors by ground-truth range (model max_disp {result.get('by_range_model_max_disp', '?')}, pooled over pixels)"
    if not rows:
        return title + "\n(no ground truth: nothing scored)"
    return _table(title, ["mask range", "gt px", "pixels", "EPE", "D1 %", ">1px %", ">2px %", ">3px %"], rows)


def format_confidence(result: dict[str, Any]) -> str:
    """One block of text on ``result["confidence"]`` (AUSE, the curves at a few fractions) and
    ``result["multimodality"]``."""
    lines = []
    conf = result.get("confidence", False)
    if conf is None:
        lines.append("confidence: no pixel with ground truth and a finite uncertainty")
    elif conf:
        lines.append(f"confidence ({conf['mask']}, {conf['pixels']} pixels): AUSE {conf['ause']:.4f} px "
                     f"(normalised by EPE {conf['epe']:.3f}: {conf['ause_normalized']:.4f})")
        fr = np.asarray(conf["fractions"])
        rows = []
        for target in (0.0, 0.1, 0.25, 0.5, 0.75, 0.9):
            j = int(np.argmin(np.abs(fr - target)))
            rows.append([f"{fr[j]:.2f}", f"{conf['curve'][j]:.3f}", f"{conf['oracle'][j]:.3f}"])
        lines.append(_table("sparsification (mean EPE of the pixels kept after removing a fraction)",
                            ["removed", "model", "oracle"], rows))
    mm = result.get("multimodality")
    if mm:
        mean = "-" if mm["mean"] is None else f"{mm['mean']:.4f}"
        lines.append(f"multimodality ({mm['mask']}, {mm['pixels']} pixels): mean mass outside +-1 bin of the mode {mean}")
    return "\n".join(lines)


# ============================================================================================
# Command line: sg-stereo evaluate / scripts/evaluate.py
# ============================================================================================
CLI_DOC = """Evaluate an sg_stereo model on SceneFlow, KITTI 2012/2015, Middlebury, a synthetic set or your own folders.

    sg-stereo evaluate --model outputs/msnet2d-sg --dataset kitti2015 --data-root data/kitti2015 \\
        --split val --output-json kitti15_val.json

Reports EPE (px), D1 (% of pixels with error > 3 px and > 5 %) and bad-1/2/3 (%): on SceneFlow (and the
synthetic SceneFlow-format sets) over pixels with ``0 < gt < max_disp``; on KITTI over the ``all`` (disp_occ)
and ``noc`` (disp_noc) masks, with bg/fg splits from ``obj_map`` on KITTI 2015; on Middlebury over all (and
non-occluded) pixels; on a folder (``--dataset folder``: left/, right/, disparity/, optional valid/ and
splits/{train,val}.txt) over every pixel with ground truth (split ``val``, ``train`` or ``all``).
Each row gives the mean over images and, as "(pooled)", the value over all pixels of all images.
``--save-kitti-submission DIR`` writes the predictions as the benchmark's 16-bit PNGs named like
the left images (use ``--split test`` for the test set; zip them as ``disp_0/`` for KITTI 2015).
"""


def parse_args(argv: Sequence[str] | None = None):
    from .cli import ArgumentParser, _prog

    summary, epilog = CLI_DOC.split("\n\n", 1)
    p = ArgumentParser(prog=_prog("evaluate"), description=summary, epilog=epilog,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", required=True, help="a save_pretrained directory (or Hub id) of an SGStereoModel")
    p.add_argument("--dataset", required=True, choices=EVAL_DATASETS)
    p.add_argument("--data-root", required=True, help="dataset root folder")
    p.add_argument("--split", default=None, help=f"dataset split (default: {DEFAULT_SPLITS})")
    p.add_argument("--output-json", default=None, help="write the summary and per-image metrics here")
    p.add_argument("--save-kitti-submission", default=None, metavar="DIR", help="write 16-bit PNG predictions (KITTI format) to DIR")
    p.add_argument("--max-images", type=int, default=None, help="only the first N pairs")
    p.add_argument("--max-disp", type=float, default=None, help="score only pixels with gt < MAX_DISP (default: the model's max_disp on SceneFlow/synthetic, none elsewhere)")
    p.add_argument("--pass", dest="pass_", default="finalpass", choices=["finalpass", "cleanpass"], help="SceneFlow render pass")
    p.add_argument("--list-file", default=None, help="SceneFlow: a GwcNet-style list of 'left right disparity' paths")
    p.add_argument("--resolution", default="F", choices=["F", "H", "Q"], help="Middlebury (MiddEval3) resolution")
    p.add_argument("--device", default=None, help="cpu, cuda, ... (default: cuda if available)")
    p.add_argument("--dtype", default=None, choices=["float32", "float16", "bfloat16"])
    p.add_argument("--batch-size", type=int, default=1, help="pairs per forward pass (same-size pairs only)")
    p.add_argument("--padding", default="replicate", choices=["replicate", "zeros"], help="padding mode (zeros = official KITTI test protocol)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--by-range", action="store_true",
                   help="also report the metrics for gt < 10, 10 <= gt < max_disp - 10 and gt >= max_disp - 10 (the model's max_disp)")
    p.add_argument("--confidence", action="store_true",
                   help="also report the sparsification curve and AUSE of the predicted uncertainty")
    p.add_argument("--multimodality", action="store_true",
                   help="also report the mean share of the distribution's mass outside +-1 bin of its mode (a second forward pass)")
    args = p.parse_args(argv)
    if args.batch_size < 1:
        p.error(f"--batch-size must be at least 1, got {args.batch_size}")
    if args.max_images is not None and args.max_images < 1:
        p.error(f"--max-images must be at least 1, got {args.max_images}")
    return args


def main(argv: Sequence[str] | None = None) -> int:
    """``sg-stereo evaluate`` / ``scripts/evaluate.py``: 0 on success, 2 (one ``error:`` line) on a bad
    argument, model or dataset folder."""
    from .cli import fail
    from .configuration_sg import SGConfig
    from .data.formats import StereoDataError

    args = parse_args(argv)
    kwargs: dict[str, Any] = {}
    if args.dataset in SCENEFLOW_FORMAT:
        kwargs = {"pass_": args.pass_, "list_file": args.list_file}
    elif args.dataset == "middlebury":
        kwargs = {"resolution": args.resolution}
    try:  # a missing or malformed model / dataset folder: one line, exit status 2 (checked before the weights load)
        config = SGConfig.from_pretrained(args.model)
        max_disp = evaluation_max_disp(args.dataset, config.max_disp, args.max_disp)
        dataset = load_eval_dataset(args.dataset, args.data_root, args.split, max_disp=max_disp, **kwargs)
        predictor = StereoPredictor(args.model, device=args.device, dtype=args.dtype, batch_size=args.batch_size,
                                    padding_mode=args.padding)
        result = evaluate(predictor, dataset, dataset_name=args.dataset, max_disp=max_disp, max_images=args.max_images,
                          save_kitti_submission=args.save_kitti_submission, progress=not args.no_progress,
                          by_range=args.by_range, confidence=args.confidence, multimodality=args.multimodality)
    except (OSError, ValueError, StereoDataError) as error:
        return fail(error)
    result["split"] = args.split or DEFAULT_SPLITS[args.dataset]
    result["model_path"] = str(args.model)
    result["data_root"] = str(args.data_root)
    print(format_summary(result))
    if args.by_range:
        print(format_by_range(result))
    if args.confidence or args.multimodality:
        print(format_confidence(result))
    if args.output_json:
        path = Path(args.output_json)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(result, indent=2))
        print(f"wrote {path}")
    if args.save_kitti_submission:
        print(f"wrote {len(result['per_image'])} submission PNGs to {args.save_kitti_submission}")
    sys.stdout.flush()
    return 0
