"""Where a model's sub-pixel errors lie on Motorcycle's interior (the pixels away from depth edges).

    python benchmarks/interior_precision.py                          # the shipped default model
    python benchmarks/interior_precision.py --model path/to/model --json interior.json

On Motorcycle the shipped model's interior bad-1 is several times the tuned SGBM's
(``benchmarks/middlebury_motorcycle.py``'s second table). This asks what kind of error that is, with three
tables over the interior pixels (:func:`sg_stereo.metrics.edge_regions`: more than 4 px from a ground-truth
depth edge), for the model and the tuned SGBM of ``benchmarks/middlebury_motorcycle.py``:

* **by texture**: the pixels in five equal-count groups of the left image's horizontal texture (the 9x9 mean of
  the absolute horizontal Sobel derivative of its grey image). An error confined to the flat groups would be a
  matching ambiguity; an error spread evenly over them is a lack of precision everywhere.
* **by the ground truth's phase in the bins**: the soft-argmax reads the disparity off bins ``spacing`` px apart
  (4 px for a bilinear volume, 1 px for a trilinear one; bin ``i`` stands for ``spacing * i - d_ext``), so the
  phase ``(gt + d_ext) mod spacing`` in eight groups. A mean signed error that swings with the phase, pulling
  predictions toward bin centres, is "pixel-locking".
* **a phase correction's upper bound**: the mean signed error of each of 16 groups of the *predicted* phase,
  subtracted from the predictions in it. Inference could only see the predicted phase. The means are fitted on
  this very pair, so the resulting bad-1 is the most such a correction could gain, not a result.

Output: the Markdown tables on stdout; ``--json PATH`` writes the numbers. Exit code 0; 2 for a usage error or
a model that does not load (one ``error:`` line on stderr).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
for p in (REPO, REPO / "benchmarks"):
    if str(p) not in sys.path:  # run as a script from a clone without installing
        sys.path.insert(0, str(p))

from middlebury_motorcycle import SGBM_PARAMS, load_motorcycle, run_sgbm, sgbm_params  # noqa: E402

TEXTURE_WINDOW = 9
TEXTURE_GROUPS = 5
PHASE_GROUPS = 8
CORRECTION_GROUPS = 16


def texture(left: np.ndarray, window: int = TEXTURE_WINDOW) -> np.ndarray:
    """float32 ``[H, W]``: the ``window`` x ``window`` mean of ``|d/dx|`` (3x3 Sobel) of ``left``'s grey image
    (``left`` uint8 RGB ``[H, W, 3]`` or grey ``[H, W]``)."""
    grey = cv2.cvtColor(left, cv2.COLOR_RGB2GRAY) if left.ndim == 3 else left
    gx = cv2.Sobel(grey.astype(np.float32), cv2.CV_32F, 1, 0, ksize=3)
    return cv2.blur(np.abs(gx), (window, window))


def _errors(err: np.ndarray) -> dict[str, float]:
    a = np.abs(err)
    return {"pixels": int(err.size), "epe": float(a.mean()), "bad1": float((a > 1).mean() * 100),
            "signed": float(err.mean())}


def by_quantile(err: np.ndarray, key: np.ndarray, groups: int = TEXTURE_GROUPS) -> list[dict]:
    """``err`` (signed, 1-D) split into ``groups`` equal-count groups of ``key`` (ties kept together by a stable
    sort), each with its ``key`` range and :func:`_errors`. Every pixel is in exactly one group."""
    if err.shape != key.shape or err.ndim != 1:
        raise ValueError(f"err {err.shape} and key {key.shape} must be the same 1-D shape")
    order = np.argsort(key, kind="stable")
    rows = []
    for idx in np.array_split(order, groups):
        rows.append(dict(_errors(err[idx]), low=float(key[idx].min()), high=float(key[idx].max())))
    return rows


def phase(disparity: np.ndarray, spacing: float, d_ext: float) -> np.ndarray:
    """Where ``disparity`` lies between two bins: ``(disparity + d_ext) mod spacing``, 0 at a bin centre."""
    return np.mod(disparity + d_ext, spacing)


def by_phase(err: np.ndarray, ph: np.ndarray, spacing: float, groups: int = PHASE_GROUPS) -> list[dict]:
    """``err`` in ``groups`` equal-width groups of the phase ``ph`` (in ``[0, spacing)``); an empty group has no
    errors (``pixels`` 0)."""
    edges = np.linspace(0.0, spacing, groups + 1)
    rows = []
    for k in range(groups):
        sel = (ph >= edges[k]) & (ph < edges[k + 1])
        rows.append(dict(_errors(err[sel]) if sel.any() else {"pixels": 0}, low=float(edges[k]), high=float(edges[k + 1])))
    return rows


def phase_corrected(err: np.ndarray, pred_phase: np.ndarray, spacing: float,
                    groups: int = CORRECTION_GROUPS) -> np.ndarray:
    """``err`` less the mean of ``err`` in each of ``groups`` equal-width groups of the predicted phase."""
    k = np.minimum((pred_phase / spacing * groups).astype(np.int64), groups - 1)
    means = np.bincount(k, weights=err, minlength=groups) / np.maximum(np.bincount(k, minlength=groups), 1)
    return err - means[k]


def bin_geometry(config) -> tuple[float, float]:
    """``(spacing, d_ext)`` in pixels of a model's output bins (``docs/bins.md``)."""
    spacing = 4.0 if getattr(config, "interpolation", "bilinear") == "bilinear" else 1.0
    return spacing, float(getattr(config, "d_ext", 0))


def analyse(pred: np.ndarray, gt: np.ndarray, left: np.ndarray, spacing: float, d_ext: float) -> dict:
    """The three tables (and the overall interior errors) of one method's prediction ``pred`` ``[H, W]``."""
    import torch

    from sg_stereo.metrics import edge_regions

    if pred.shape != gt.shape:
        raise ValueError(f"prediction {pred.shape} and ground truth {gt.shape} differ in shape")
    if not np.isfinite(pred).all():
        raise ValueError("the prediction has non-finite values")
    interior = edge_regions(torch.from_numpy(np.asarray(gt, np.float32)))["interior"].numpy()
    g, p = gt[interior].astype(np.float64), pred[interior].astype(np.float64)
    err = p - g
    corrected = phase_corrected(err, phase(p, spacing, d_ext), spacing)
    return {"interior": _errors(err),
            "by_texture": by_quantile(err, texture(left)[interior].astype(np.float64)),
            "by_gt_phase": by_phase(err, phase(g, spacing, d_ext), spacing),
            "phase_corrected_upper_bound": _errors(corrected)}


def tables(results: dict[str, dict], spacing: float) -> str:
    names = list(results)
    out = ["| interior | " + " | ".join(f"{n} EPE / bad-1 % / signed" for n in names) + " |",
           "|---|" + "---|" * len(names)]
    row = lambda r: f"{r['epe']:.3f} / {r['bad1']:.1f} / {r['signed']:+.3f}" if r["pixels"] else "-"  # noqa: E731
    out.append("| all | " + " | ".join(row(results[n]["interior"]) for n in names) + " |")
    for k, first in enumerate(results[names[0]]["by_texture"]):
        out.append(f"| texture group {k + 1} ({first['low']:.1f}-{first['high']:.1f}) | "
                   + " | ".join(row(results[n]["by_texture"][k]) for n in names) + " |")
    for k, first in enumerate(results[names[0]]["by_gt_phase"]):
        out.append(f"| gt phase {first['low']:.2f}-{first['high']:.2f} of {spacing:g} px | "
                   + " | ".join(row(results[n]["by_gt_phase"][k]) for n in names) + " |")
    out.append("| phase-corrected (upper bound) | "
               + " | ".join(row(results[n]["phase_corrected_upper_bound"]) for n in names) + " |")
    return "\n".join(out)


def parse_args(argv):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default=None, help="a save_pretrained folder (default: the shipped model)")
    ap.add_argument("--threads", type=int, default=2, help="PyTorch and OpenCV threads (default 2)")
    ap.add_argument("--json", type=Path, default=None, help="write the numbers here")
    args = ap.parse_args(argv)
    if args.threads < 1:
        ap.error("--threads must be >= 1")
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    import torch

    from sg_stereo import StereoPredictor
    from sg_stereo.pretrained import default_model_path

    torch.set_num_threads(args.threads)
    cv2.setNumThreads(args.threads)
    model = args.model or str(default_model_path())
    shown = Path(model).resolve()
    shown = str(shown.relative_to(REPO)) if shown.is_relative_to(REPO) else model  # no machine path for the shipped model
    try:
        predictor = StereoPredictor(model)
    except (OSError, ValueError) as e:
        print(f"error: could not load the model {model!r}: {e}", file=sys.stderr)
        return 2
    left, right, gt = load_motorcycle()
    spacing, d_ext = bin_geometry(predictor.config)
    preds = {"ours": np.asarray(predictor.predict(left, right).disparity, dtype=np.float32),
             "sgbm (tuned on the pair)": run_sgbm(left, right, sgbm_params())}
    results = {name: analyse(p, gt, left, spacing, d_ext) for name, p in preds.items()}
    print(f"Motorcycle interior pixels (more than 4 px from a depth edge): model {shown}, bins {spacing:g} px apart, "
          f"d_ext {d_ext:g}; {args.threads} threads; signed = mean(pred - gt)")
    print()
    print(tables(results, spacing))
    if args.json:
        args.json.write_text(json.dumps({"model": shown, "spacing": spacing, "d_ext": d_ext,
                                         "sgbm_params": SGBM_PARAMS, "methods": results}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
