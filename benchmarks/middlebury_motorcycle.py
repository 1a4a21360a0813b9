"""Our model against OpenCV StereoSGBM on the Middlebury 2014 Motorcycle pair (scikit-image's copy).

    python benchmarks/middlebury_motorcycle.py                                # the shipped default model
    python benchmarks/middlebury_motorcycle.py --model path/to/save_pretrained_dir --repeats 3
    python benchmarks/middlebury_motorcycle.py --json motorcycle.json --figure docs/motorcycle_predict.png
    python benchmarks/middlebury_motorcycle.py --scale 0.5 --threads 1        # half resolution, one thread
    python benchmarks/middlebury_motorcycle.py --lr-check --lr-figure docs/lr_check_motorcycle.png
    python benchmarks/middlebury_motorcycle.py --input-scale 1.5             # our model on the pair resized by 1.5

The pair is ``skimage.data.stereo_motorcycle()``: 500x741 RGB, ground-truth disparities of about 7..60 px,
non-finite where there is none (about 7 % of the pixels, mostly occlusions). Two methods run on it:

* ``ours``: :class:`sg_stereo.StereoPredictor` on ``--model`` (default:
  :func:`sg_stereo.pretrained.default_model_path`), on ``--device`` (default: CUDA if available, else CPU);
* ``sgbm``: OpenCV ``StereoSGBM`` (``MODE_SGBM_3WAY``) with fixed parameters (:data:`SGBM_PARAMS`, chosen by
  a small grid *on this very pair*, see there -- an optimistic baseline), its invalid pixels filled from
  their neighbours (:func:`fill_invalid`) so that both methods give a value at every pixel;
* ``sgbm-untuned`` (``--untuned-sgbm``): the same with one setting not tuned on any pair
  (:data:`SGBM_UNTUNED_PARAMS`).

Metrics (:func:`sg_stereo.metrics.image_metrics`) are taken over every pixel with finite ground truth (the
pair has no separate occlusion mask, so there is no "non-occluded" variant): EPE (px), bad-1/2/3 (% of
pixels with error > 1/2/3 px) and D1 (%, the KITTI rule: error > 3 px and > 5 % of the ground truth).
Times are the median of ``--repeats`` calls after one warm-up call, with ``--threads`` threads for both
PyTorch and OpenCV; SGBM's time includes the hole filling. A second table splits every method's errors into
the pixels within 4 px of a ground-truth depth edge (a jump of more than 2 px between neighbours, or the
border of a hole, which here is an occlusion) and the others (:func:`sg_stereo.metrics.edge_breakdown`),
with the share of the method's bad-2 pixels that lie near edges; the JSON has it as ``by_edge``.

``--scale s`` resizes both images by ``s`` (area interpolation) and the ground truth by ``s`` (nearest
neighbour, so no invalid pixel leaks into valid ones) multiplying its disparities by ``s``; SGBM's
disparity range is scaled with it. Default 1 (the full 500x741 pair).

Output: the Markdown tables (one row per method) on stdout; ``--json PATH`` writes the numbers;
``--figure PATH`` writes one PNG with five panels side by side, each half the full pair's size (370x250,
whatever ``--scale``): left image, ground truth, ours, SGBM (the three disparity maps on one colour scale)
and our error map ``|ours - gt|`` (black where there is no ground truth), titled with EPE and bad-3; should
the PNG exceed 600 KB (a noisy prediction), its panels are shrunk until it does not.

Exit code 0; 2 for a usage error or a missing model (one ``error:`` line on stderr).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:  # run as a script from a clone without installing
    sys.path.insert(0, str(REPO))

from sg_stereo.inference.predictor import format_input_scale  # noqa: E402  (after the path set-up above)
from sg_stereo.metrics import EDGE_RADIUS, edge_breakdown, image_metrics  # noqa: E402

METRICS = ("epe", "bad1", "bad2", "bad3", "d1")
METRIC_HEADERS = {"epe": "EPE (px)", "bad1": "bad-1 (%)", "bad2": "bad-2 (%)", "bad3": "bad-3 (%)", "d1": "D1 (%)"}

#: StereoSGBM parameters at full resolution (``numDisparities`` is scaled with ``--scale``; P1/P2 follow
#: from ``blockSize``: ``P1 = 8*3*bs^2``, ``P2 = 32*3*bs^2``; ``MODE_SGBM_3WAY``).
#:
#: TUNED ON THE TEST PAIR ITSELF (so SGBM's numbers here are optimistic): a grid over blockSize {3, 5, 7} x
#: uniquenessRatio {5, 10, 15} x speckleWindowSize {0 (off), 50, 100} x speckleRange {1, 2} (45 settings;
#: numDisparities 64, minDisparity 0, disp12MaxDiff 1, holes filled with :func:`fill_invalid`, full
#: resolution), ranked by EPE over the pixels with ground truth. The surface is flat: EPE 1.457..1.620 px,
#: bad-3 7.9..9.0 %. Best per blockSize (EPE px / bad-3 %): bs 3 (ur 10, sw 50, sr 2): 1.457 / 7.91;
#: bs 5 (ur 15, sw 50, sr 1): 1.471 / 8.16; bs 7 (ur 15, sw 50, sr 1): 1.568 / 8.64; worst: bs 7, ur 5, no
#: speckle filter: 1.620 / 9.00. Checked afterwards at the best setting: numDisparities 80 is worse
#: (1.600 / 8.06: more wrong far matches), disp12MaxDiff 2 gives 1.435 / 7.93, -1 (off) the same as 1.
#: (D1 equals bad-3 on this pair: every ground truth is < 60 px, so 5 % of it is < 3 px.)
SGBM_PARAMS = {
    "minDisparity": 0,
    "numDisparities": 64,
    "blockSize": 3,
    "uniquenessRatio": 10,
    "speckleWindowSize": 50,
    "speckleRange": 2,
    "disp12MaxDiff": 1,
}

#: ``sgbm-untuned``: one setting for any pair, fixed without looking at this one: the 192 px range of the
#: official networks, a 5x5 block and the usual uniqueness / speckle / left-right values (what a user who
#: does not tune per pair runs). Its ``numDisparities`` does not scale with ``--scale``.
SGBM_UNTUNED_PARAMS = {
    "minDisparity": 0,
    "numDisparities": 192,
    "blockSize": 5,
    "uniquenessRatio": 10,
    "speckleWindowSize": 100,
    "speckleRange": 2,
    "disp12MaxDiff": 1,
}


# ============================================================================================
# Data
# ============================================================================================
def load_motorcycle(scale: float = 1.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(left, right, gt)``: uint8 RGB ``[H, W, 3]`` x2 and float32 ``[H, W]`` (non-finite: no ground truth),
    resized by ``scale`` (disparities multiplied by it)."""
    try:
        from skimage.data import stereo_motorcycle
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise FileNotFoundError("the Motorcycle pair needs scikit-image (pip install scikit-image)") from e
    left, right, gt = stereo_motorcycle()
    gt = np.asarray(gt, dtype=np.float32)
    gt = np.where(np.isfinite(gt), gt, np.float32(np.nan))
    if scale != 1.0:
        h, w = gt.shape
        size = (max(1, round(w * scale)), max(1, round(h * scale)))
        left = cv2.resize(left, size, interpolation=cv2.INTER_AREA)
        right = cv2.resize(right, size, interpolation=cv2.INTER_AREA)
        gt = cv2.resize(gt, size, interpolation=cv2.INTER_NEAREST) * np.float32(scale)
    return np.ascontiguousarray(left), np.ascontiguousarray(right), gt.astype(np.float32)


# ============================================================================================
# SGBM and hole filling
# ============================================================================================
def fill_invalid(disp: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Fill the invalid pixels of a disparity map from their row neighbours.

    Each invalid pixel takes the smaller (background) of the nearest valid disparities to its left and
    right in its row, or the one that exists when only one side has a valid pixel; a row without any
    valid pixel takes the median of all valid pixels (0 when there is none). Returns float32 ``[H, W]``.
    """
    disp = np.asarray(disp, dtype=np.float32)
    valid = np.asarray(valid, dtype=bool) & np.isfinite(disp)
    if disp.ndim != 2 or valid.shape != disp.shape:
        raise ValueError(f"fill_invalid expects [H, W] maps of one shape, got {disp.shape} and {valid.shape}")
    h, w = disp.shape
    cols = np.broadcast_to(np.arange(w), (h, w))
    # index of the nearest valid pixel at or left of each pixel (-1: none), and at or right of it (w: none)
    left_idx = np.maximum.accumulate(np.where(valid, cols, -1), axis=1)
    right_idx = np.minimum.accumulate(np.where(valid, cols, w)[:, ::-1], axis=1)[:, ::-1]
    rows = np.arange(h)[:, None]
    padded = np.concatenate([disp, np.full((h, 1), np.inf, np.float32)], axis=1)  # index -1 / w -> inf
    left_val = np.where(left_idx >= 0, padded[rows, np.where(left_idx >= 0, left_idx, w)], np.inf)
    right_val = np.where(right_idx < w, padded[rows, np.minimum(right_idx, w)], np.inf)
    filled = np.minimum(left_val, right_val)
    empty_rows = ~valid.any(axis=1)
    if empty_rows.any():
        filled[empty_rows] = float(np.median(disp[valid])) if valid.any() else 0.0
    return np.where(valid, disp, filled).astype(np.float32)


def sgbm_params(scale: float = 1.0, **overrides) -> dict:
    """:data:`SGBM_PARAMS` (with ``overrides``), ``numDisparities`` scaled by ``scale`` (a multiple of 16,
    at least 16), plus ``P1``/``P2`` and the mode."""
    p = dict(SGBM_PARAMS, **overrides)
    p["numDisparities"] = max(16, int(np.ceil(p["numDisparities"] * scale / 16.0)) * 16)
    bs = p["blockSize"]
    p["P1"], p["P2"] = 8 * 3 * bs * bs, 32 * 3 * bs * bs
    p["mode"] = cv2.STEREO_SGBM_MODE_SGBM_3WAY
    return p


def run_sgbm(left: np.ndarray, right: np.ndarray, params: dict) -> np.ndarray:
    """Dense float32 disparities of StereoSGBM (``params`` as from :func:`sgbm_params`) on RGB uint8 images,
    invalid pixels filled with :func:`fill_invalid`."""
    matcher = cv2.StereoSGBM_create(**params)
    raw = matcher.compute(cv2.cvtColor(left, cv2.COLOR_RGB2BGR), cv2.cvtColor(right, cv2.COLOR_RGB2BGR))
    valid = raw >= params["minDisparity"] * 16  # invalid: (minDisparity - 1) * 16
    return fill_invalid(raw.astype(np.float32) / 16.0, valid)


def metrics(pred: np.ndarray, gt: np.ndarray) -> dict[str, float]:
    """EPE, bad-1/2/3, D1 over the pixels with finite ground truth (:func:`sg_stereo.metrics.image_metrics`)."""
    m = image_metrics(pred, gt)
    return {k: float(m[k]) for k in METRICS}


def edge_split(pred: np.ndarray, gt: np.ndarray) -> dict[str, dict[str, float]]:
    """EPE and bad-1/2/3 within 4 px of a ground-truth depth edge (a jump > 2 px between neighbours, or an
    occlusion: the pair's holes) and away from it (:func:`sg_stereo.metrics.edge_breakdown`), with each
    region's share of the pixels and of the method's bad-2 pixels."""
    split = edge_breakdown(pred, gt)
    bad2_total = sum(r["bad2"] * r["pixels"] for r in split.values())
    out = {}
    for name, r in split.items():
        out[name] = {k: float(r[k]) for k in ("share", *METRICS)}
        out[name]["pixels"] = int(r["pixels"])
        out[name]["share_of_bad2"] = 100.0 * r["bad2"] * r["pixels"] / bad2_total if bad2_total else 0.0
    return out


def edge_table(results: dict[str, dict]) -> str:
    """One row per method: EPE / bad-1 / bad-2 near edges and away from them, and the edges' share of bad-2."""
    first = next(iter(results.values()))["by_edge"]
    lines = [f"by distance to a ground-truth depth edge: near = within {EDGE_RADIUS} px ({first['edge']['share']:.1f} % "
             f"of the pixels), interior = the rest",
             "| method | near EPE | near bad-1 | near bad-2 | interior EPE | interior bad-1 | interior bad-2 | "
             "bad-2 pixels near edges (%) |",
             "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for name, r in results.items():
        e, i = r["by_edge"]["edge"], r["by_edge"]["interior"]
        lines.append(f"| {name} | {e['epe']:.2f} | {e['bad1']:.2f} | {e['bad2']:.2f} | {i['epe']:.2f} | {i['bad1']:.2f} | "
                     f"{i['bad2']:.2f} | {e['share_of_bad2']:.1f} |")
    return "\n".join(lines)


def timed(fn, repeats: int):
    """``(result, median seconds)`` of ``repeats`` calls of ``fn()`` after one warm-up call."""
    out = fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return out, statistics.median(times)


# ============================================================================================
# Figure
# ============================================================================================
TITLE_H = 26  #: height of the title strip above each panel (px)
GAP = 4  #: white gap between panels (px)
N_PANELS = 5
ERROR_VMAX = 8.0  #: the error map's colour scale (viridis, so that 0 px is not black) is 0..ERROR_VMAX px
FIGURE_MAX_BYTES = 600_000  #: the PNG's panels shrink (by 15 % steps) until it is at most this large


def encode_figure(left, gt, preds, results, panel_scale: float, max_bytes: int = FIGURE_MAX_BYTES) -> tuple[bytes, float]:
    """``(PNG bytes, panel scale used)``: :func:`make_figure` at ``panel_scale``, shrunk in 15 % steps while
    the PNG is larger than ``max_bytes`` (a noisy prediction compresses badly), down to 1/4 of it at most."""
    scale = panel_scale
    while True:
        fig = make_figure(left, gt, preds, results, panel_scale=scale)
        ok, buf = cv2.imencode(".png", cv2.cvtColor(fig, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 9])
        if not ok:
            raise RuntimeError("OpenCV could not encode the figure as PNG")
        if buf.size <= max_bytes or scale * 0.85 < panel_scale / 4:
            return buf.tobytes(), scale
        scale *= 0.85


def _titled(panel_rgb: np.ndarray, title: str) -> np.ndarray:
    w = panel_rgb.shape[1]
    strip = np.full((TITLE_H, w, 3), 255, np.uint8)
    font_scale = 0.45
    while font_scale > 0.25 and cv2.getTextSize(title, cv2.FONT_HERSHEY_SIMPLEX, font_scale, 1)[0][0] > w - 6:
        font_scale -= 0.05
    cv2.putText(strip, title, (3, TITLE_H - 9), cv2.FONT_HERSHEY_SIMPLEX, font_scale, (0, 0, 0), 1, cv2.LINE_AA)
    return np.concatenate([strip, panel_rgb], axis=0)


def make_figure(left: np.ndarray, gt: np.ndarray, preds: dict[str, np.ndarray], results: dict[str, dict],
                panel_scale: float = 0.5) -> np.ndarray:
    """The comparison figure as uint8 RGB: panels left / ground truth / ours / SGBM / our error map, each
    resized by ``panel_scale`` under a title strip, side by side with :data:`GAP` px gaps.

    The maps are resized before they are coloured (nearest neighbour for the ground truth and the error
    map, so that pixels without ground truth stay black and unblended), all disparities on one scale.
    """
    from sg_stereo.inference.visualize import colorize

    h, w = gt.shape
    size = (max(1, round(w * panel_scale)), max(1, round(h * panel_scale)))
    smooth = cv2.INTER_AREA if panel_scale <= 1.0 else cv2.INTER_LINEAR

    def fit(x: np.ndarray, interp: int) -> np.ndarray:
        return x if (x.shape[1], x.shape[0]) == size else cv2.resize(x, size, interpolation=interp)

    finite = np.isfinite(gt)
    vmin, vmax = float(np.floor(gt[finite].min())), float(np.ceil(gt[finite].max()))
    err = np.where(finite, np.abs(preds["ours"] - gt), np.nan).astype(np.float32)
    ours, sgbm = results["ours"], results["sgbm"]
    panels = [
        (fit(left, smooth), "left image"),
        (colorize(fit(gt, cv2.INTER_NEAREST), vmin, vmax), f"ground truth ({vmin:.0f}..{vmax:.0f} px)"),
        (colorize(fit(preds["ours"], smooth), vmin, vmax), f"ours: EPE {ours['epe']:.2f}, bad-3 {ours['bad3']:.1f}%"),
        (colorize(fit(preds["sgbm"], smooth), vmin, vmax), f"SGBM: EPE {sgbm['epe']:.2f}, bad-3 {sgbm['bad3']:.1f}%"),
        (colorize(fit(err, cv2.INTER_NEAREST), 0.0, ERROR_VMAX, colormap="viridis"), f"|ours - gt| (0..{ERROR_VMAX:.0f} px)"),
    ]
    tiles = [_titled(img, title) for img, title in panels]
    gap = np.full((tiles[0].shape[0], GAP, 3), 255, np.uint8)
    row = [tiles[0]]
    for t in tiles[1:]:
        row += [gap, t]
    return np.concatenate(row, axis=1)


# ============================================================================================
# Report
# ============================================================================================
def mask_report(pred: np.ndarray, uncertainty: np.ndarray, valid: np.ndarray, gt: np.ndarray,
                fractions: int = 20) -> dict:
    """How good the left-right mask ``valid`` is, over the pixels with ground truth.

    ``kept``/``rejected``: EPE and bad-3 (%) of the pixels the mask keeps and rejects, and the share kept;
    ``by_uncertainty``: bad-3 when the same share is kept by lowest uncertainty instead; ``oracle``: by
    lowest error; ``auroc``: how well the uncertainty ranks the rejected pixels above the kept ones (0.5
    chance, 1 perfect); ``curve``: bad-3 of the pixels left after removing the ``f`` most uncertain (and,
    for the oracle, the ``f`` worst), ``f`` in ``fractions`` even steps: :func:`sg_stereo.metrics.sparsification`
    of the bad-3 indicator."""
    from sg_stereo.metrics import sparsification

    m = np.isfinite(gt)
    err, unc, ok = np.abs(pred - gt)[m], uncertainty[m], valid[m]
    bad = (err > 3).astype(np.float64)
    share = float(ok.mean())
    n_pos, n_neg = int((~ok).sum()), int(ok.sum())
    order = np.argsort(np.argsort(unc, kind="stable"))  # ranks
    auroc = float((order[~ok].sum() - n_pos * (n_pos - 1) / 2) / (n_pos * n_neg)) if n_pos and n_neg else float("nan")
    # bad-3 of the pixels left after removing the most uncertain (and, for the oracle, the worst) ones
    steps = np.arange(fractions) / fractions
    curve = sparsification(bad, unc, steps)
    at_share = sparsification(bad, unc, [0.0, 1.0 - share]) if share < 1 else None
    return {"share_kept": share,
            "kept": {"epe": float(err[ok].mean()), "bad3": float(bad[ok].mean() * 100)},
            "rejected": {"epe": float(err[~ok].mean()) if n_pos else float("nan"),
                         "bad3": float(bad[~ok].mean() * 100) if n_pos else float("nan")},
            "all": {"epe": float(err.mean()), "bad3": float(bad.mean() * 100)},
            "by_uncertainty": {"bad3": float(at_share["curve"][1] * 100) if at_share else float(bad.mean() * 100)},
            "oracle": {"bad3": float(at_share["oracle"][1] * 100) if at_share else float(bad.mean() * 100)},
            "auroc": auroc,
            "curve": [{"removed": float(f), "uncertainty": float(c * 100), "oracle": float(o * 100)}
                      for f, c, o in zip(steps, curve["curve"], curve["oracle"])]}


def mask_figure(report: dict, path: Path) -> None:
    """The sparsification curves (uncertainty, oracle) with the left-right mask as one point."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.2, 3.6), dpi=110)
    removed = [c["removed"] * 100 for c in report["curve"]]
    ax.plot(removed, [c["uncertainty"] for c in report["curve"]], label="remove the most uncertain first")
    ax.plot(removed, [c["oracle"] for c in report["curve"]], "--", label="oracle (remove the worst first)")
    ax.plot([100 * (1 - report["share_kept"])], [report["kept"]["bad3"]], "o", color="C3",
            label=f"left-right check (AUROC of uncertainty {report['auroc']:.2f})")
    ax.set_xlabel("pixels removed (%)")
    ax.set_ylabel("bad-3 of the rest (%)")
    ax.set_title("Motorcycle: validity mask against uncertainty", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def markdown_table(results: dict[str, dict]) -> str:
    head = ["method"] + [METRIC_HEADERS[k] for k in METRICS] + ["time (s)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] + ["---:"] * (len(head) - 1)) + "|"]
    for name, r in results.items():
        cells = [name] + [f"{r[k]:.2f}" for k in METRICS] + [f"{r['time_s']:.3f}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def parse_args(argv):
    paragraphs = __doc__.split("\n\n")
    p = argparse.ArgumentParser(description=paragraphs[0], epilog="examples:\n" + paragraphs[1],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", default=None, help="save_pretrained directory or Hub id (default: the shipped default model)")
    p.add_argument("--device", default=None, help="device for our model (default: cuda if available, else cpu)")
    p.add_argument("--threads", type=int, default=2, help="PyTorch and OpenCV threads (default 2)")
    p.add_argument("--repeats", type=int, default=1, help="timed calls per method after one warm-up (median; default 1)")
    p.add_argument("--scale", type=float, default=1.0, help="resize the pair (and its disparities) by this factor (default 1)")
    p.add_argument("--input-scale", default="1",
                   help="run our model with StereoPredictor(input_scale=S): the pair resized by S before the network, "
                        "the disparities brought back, or 'auto' (default 1: as they are); SGBM is not affected")
    p.add_argument("--bf16", action="store_true",
                   help="also run our model in bfloat16 (row 'ours-bf16', its disparities compared with float32's)")
    p.add_argument("--lr-check", action="store_true",
                   help="also score the left-right validity mask (predict(lr_check=True)): share kept, bad-3 of the kept "
                        "pixels, against keeping the same share by uncertainty")
    p.add_argument("--lr-figure", type=Path, default=None, help="with --lr-check: write the sparsification plot here")
    p.add_argument("--untuned-sgbm", action="store_true",
                   help="also run SGBM with one setting fixed without this pair (SGBM_UNTUNED_PARAMS: 192 px, 5x5 block)")
    p.add_argument("--json", type=Path, default=None, help="write the numbers to this JSON file")
    p.add_argument("--figure", type=Path, default=None, help="write the comparison PNG here")
    args = p.parse_args(argv)
    if args.threads < 1 or args.repeats < 1:
        p.error("--threads and --repeats must be >= 1")
    if not 0.05 <= args.scale <= 4.0:
        p.error("--scale must be between 0.05 and 4")
    from sg_stereo.inference.predictor import parse_input_scale

    try:
        args.input_scale = parse_input_scale(args.input_scale)
    except ValueError as e:
        p.error(f"--input-scale: {e}")
    return args


def main(argv=None) -> int:
    try:
        args = parse_args(argv)
    except SystemExit as e:  # argparse: 0 for --help, 2 for a usage error
        return int(e.code or 0)

    from sg_stereo.pretrained import default_model_path
    from sg_stereo.threads import torch_threads

    try:
        model = args.model if args.model is not None else default_model_path()
        if args.model is not None and not Path(model).exists() and (Path(model).is_absolute() or model.count("/") != 1):
            raise FileNotFoundError(f"model directory {model!r} does not exist")
        left, right, gt = load_motorcycle(args.scale)
    except FileNotFoundError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2

    cv2_threads = cv2.getNumThreads()
    cv2.setNumThreads(args.threads)
    try:  # main() may be called in-process (the tests): leave the thread counts as they were
        with torch_threads(args.threads):
            return _run(args, model, left, right, gt)
    finally:
        cv2.setNumThreads(cv2_threads)


def _run(args, model: str, left: np.ndarray, right: np.ndarray, gt: np.ndarray) -> int:
    import torch

    from sg_stereo import StereoPredictor

    try:
        predictor = StereoPredictor(model, device=args.device, input_scale=args.input_scale)
    except (OSError, ValueError) as e:
        print(f"error: could not load the model {model!r}: {e}", file=sys.stderr)
        return 2

    preds, results = {}, {}
    result, t = timed(lambda: predictor.predict(left, right), args.repeats)
    preds["ours"] = np.asarray(result.disparity, dtype=np.float32)
    results["ours"] = dict(metrics(preds["ours"], gt), time_s=t, by_edge=edge_split(preds["ours"], gt))

    if args.bf16:  # the accuracy cost of bfloat16 on a real pair (fast only where the CPU has native bf16)
        from sg_stereo.optimization import cpu_has_native_bf16

        bf16 = StereoPredictor(model, device=args.device, dtype="bfloat16", input_scale=args.input_scale)
        result, t = timed(lambda: bf16.predict(left, right), args.repeats)
        preds_bf16 = np.asarray(result.disparity, dtype=np.float32)
        results["ours-bf16"] = dict(metrics(preds_bf16, gt), time_s=t, by_edge=edge_split(preds_bf16, gt),
                                    max_abs_diff_to_fp32=float(np.abs(preds_bf16 - preds["ours"]).max()),
                                    mean_abs_diff_to_fp32=float(np.abs(preds_bf16 - preds["ours"]).mean()),
                                    native_bf16=bool(bf16.device.type == "cuda" or cpu_has_native_bf16()))

    params = sgbm_params(args.scale)
    preds["sgbm"], t = timed(lambda: run_sgbm(left, right, params), args.repeats)
    results["sgbm"] = dict(metrics(preds["sgbm"], gt), time_s=t, by_edge=edge_split(preds["sgbm"], gt))
    if args.untuned_sgbm:
        untuned = sgbm_params(1.0, **SGBM_UNTUNED_PARAMS)
        pred, t = timed(lambda: run_sgbm(left, right, untuned), args.repeats)
        results["sgbm-untuned"] = dict(metrics(pred, gt), time_s=t, by_edge=edge_split(pred, gt))

    h, w = gt.shape
    print(f"Middlebury Motorcycle {w}x{h} (scale {args.scale:g}), {int(np.isfinite(gt).sum())} pixels with ground truth; "
          f"model {model} on {predictor.device}"
          + (f" at input scale {format_input_scale(args.input_scale)}" if args.input_scale != 1 else "")
          + f"; {torch.get_num_threads()} threads; median of {args.repeats} after a warm-up")
    print()
    print(markdown_table(results))
    print()
    print(edge_table(results))
    lr = None
    if args.lr_check:
        checked = predictor.predict(left, right, lr_check=True)
        lr = mask_report(checked.disparity, checked.uncertainty, checked.valid, gt)
        print(f"\nleft-right check (threshold 1 px): keeps {lr['share_kept'] * 100:.1f} % of the pixels with ground truth; "
              f"kept EPE {lr['kept']['epe']:.2f} px, bad-3 {lr['kept']['bad3']:.2f} % (all: {lr['all']['bad3']:.2f} %, "
              f"rejected: {lr['rejected']['bad3']:.2f} %); the same share kept by lowest uncertainty: bad-3 "
              f"{lr['by_uncertainty']['bad3']:.2f} %, by lowest error (oracle): {lr['oracle']['bad3']:.2f} %; AUROC of the "
              f"uncertainty for the rejected pixels {lr['auroc']:.3f}")
        if args.lr_figure is not None:
            mask_figure(lr, args.lr_figure)
            print(f"wrote {args.lr_figure}")

    if args.json is not None:
        report = {
            "image": "middlebury-2014 motorcycle (skimage.data.stereo_motorcycle)",
            "size": [h, w],
            "scale": args.scale,
            "input_scale": args.input_scale,
            "valid_pixels": int(np.isfinite(gt).sum()),
            "model": str(model),
            "device": str(predictor.device),
            "threads": torch.get_num_threads(),
            "repeats": args.repeats,
            "methods": results,
            "lr_check": lr,
            "sgbm_params": {k: (v if k != "mode" else "MODE_SGBM_3WAY") for k, v in params.items()},
        }
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=2) + "\n")
    if args.figure is not None:
        png, used = encode_figure(left, gt, preds, results, panel_scale=0.5 / args.scale)  # half the full-size pair
        args.figure.parent.mkdir(parents=True, exist_ok=True)
        args.figure.write_bytes(png)
        note = "" if used == 0.5 / args.scale else f" (panels shrunk to {used * args.scale:.2f} of the full pair to stay under {FIGURE_MAX_BYTES // 1000} KB)"
        print(f"\nwrote {args.figure} ({len(png) // 1000} KB){note}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
