"""Rectification measured on pairs unrectified on purpose: vertical offsets and disparity errors.

    python benchmarks/rectification.py                        # the shipped model, 4 pairs
    python benchmarks/rectification.py --pairs 8 --model outputs/run --json rect.json

Each pair is a synthetic rectified pair (natural textures, 256x512, disparities up to 60 px) whose right
view is then turned by a random small rotation (each angle uniform in +-1.5 degrees about x, y and z),
``H = K R K^-1`` with a focal length of 400 px: what a stereo rig whose right camera is slightly off
gives. Its calibration (``R``, ``T = R @ (-B, 0, 0)``, ``K`` both sides, no distortion) is written as an
OpenCV YAML file, the way a user's calibration comes. Four inputs are then compared:

* ``original``: the rectified pair as rendered (the best case);
* ``unrectified``: the rotated pair as it is;
* ``calibration``: the rotated pair rectified with ``rectify=calib.yaml``;
* ``auto``: the rotated pair rectified with ``rectify="auto"`` (features only).

Columns: the median vertical offset of matched SIFT features (:func:`sg_stereo.rectify.vertical_offset`),
the median row difference of the ground-truth correspondences (exact, no features:
:func:`sg_stereo.rectify.map_disparity`), and the EPE / bad-3 of the prediction against the ground truth
carried into that input's frame (non-occluded pixels, the ground truth mapped through the same
homographies), and ``|Δ| to original``: the mean difference between the prediction on the rectified input
and the prediction on the original pair carried into the same frame.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

FOCAL, BASELINE, MAX_ANGLE_DEG = 400.0, 0.1, 1.5


def unrectified_case(seed: int, height: int = 256, width: int = 512):
    """A rendered pair, the rotation of its right view and that view, and the rig as an OpenCV YAML."""
    from sg_stereo.data.synthetic.render import render_pair
    from sg_stereo.rectify import StereoRig

    pair = render_pair(height, width, 64, seed=seed, textures="natural", generator_version="2")
    rng = np.random.default_rng(1000 + seed)
    rotation = cv2.Rodrigues(np.deg2rad(rng.uniform(-MAX_ANGLE_DEG, MAX_ANGLE_DEG, 3)))[0]
    k = np.array([[FOCAL, 0, width / 2], [0, FOCAL, height / 2], [0, 0, 1.0]])
    h_right = k @ rotation @ np.linalg.inv(k)
    right = cv2.warpPerspective(pair.right, h_right, (width, height), flags=cv2.INTER_LINEAR)
    rig = StereoRig(k, np.zeros(5), k, np.zeros(5), rotation, rotation @ np.array([-BASELINE, 0, 0]), (width, height))
    return pair, right, h_right, rig


def score(pred: np.ndarray, gt: np.ndarray) -> tuple[float, float]:
    m = np.isfinite(gt)
    err = np.abs(pred - gt)[m]
    return float(err.mean()), float((err > 3).mean() * 100)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--model", default=None, help="save_pretrained directory (default: the shipped model)")
    p.add_argument("--pairs", type=int, default=4)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)
    import torch

    from sg_stereo import StereoPredictor
    from sg_stereo.rectify import map_disparity, rectify, vertical_offset, write_opencv_calibration

    torch.set_num_threads(args.threads)
    predictor = StereoPredictor(args.model)
    rows: dict[str, list] = {k: [] for k in ("original", "unrectified", "calibration", "auto")}
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        for seed in range(args.pairs):
            pair, right, h_right, rig = unrectified_case(seed)
            calib = write_opencv_calibration(Path(tmp) / f"calib{seed}.yaml", rig)
            eye = np.eye(3)
            gt_valid = ~pair.occlusion
            original = predictor.predict(pair.left, pair.right).disparity
            cases = {"original": (pair.left, pair.right, eye, eye, eye)}
            cases["unrectified"] = (pair.left, right, eye, h_right, None)
            for name, how in (("calibration", str(calib)), ("auto", "auto")):
                r = rectify(pair.left, right, how)
                cases[name] = (r.left, r.right, r.H1, r.H2 @ h_right, r.H1)
            for name, (lv, rv, h1, h2_total, h1_pred) in cases.items():
                gt, rows_gt = map_disparity(pair.disparity, h1, h2_total, gt_valid)
                if name == "unrectified":  # the GT correspondences' row offset is that of the rotation
                    gt, rows_gt = map_disparity(pair.disparity, eye, h_right, gt_valid)
                pred = original if name == "original" else predictor.predict(lv, rv).disparity
                epe, bad3 = score(pred, gt)
                offset, matches = vertical_offset(lv, rv)
                delta = float("nan")
                if h1_pred is not None and name != "original":
                    carried, _ = map_disparity(original, h1_pred, h2_total)
                    both = np.isfinite(carried) & np.isfinite(gt)
                    delta = float(np.abs(pred - carried)[both].mean())
                rows[name].append({"seed": seed, "feature_offset": offset, "matches": matches,
                                   "gt_row_offset": float(np.nanmedian(np.abs(rows_gt))), "epe": epe, "bad3": bad3,
                                   "delta_to_original": delta})
            print(f"pair {seed}: " + ", ".join(f"{k} EPE {rows[k][-1]['epe']:.2f}" for k in rows), flush=True)
    def mean(name: str, key: str) -> float:
        values = [r[key] for r in rows[name] if np.isfinite(r[key])]
        return float(np.mean(values)) if values else float("nan")

    print(f"\n{args.pairs} pairs, 256x512, right view turned by up to {MAX_ANGLE_DEG} deg per axis; "
          f"{time.perf_counter() - t0:.0f} s\n")
    print("| input | feature vertical offset (px, median) | GT row offset (px, median) | EPE (px) | bad-3 (%) | mean |Δ| to original (px) |")
    print("|---|---|---|---|---|---|")
    for name in rows:
        delta = mean(name, "delta_to_original")
        print(f"| {name} | {mean(name, 'feature_offset'):.3f} | {mean(name, 'gt_row_offset'):.3f} | {mean(name, 'epe'):.2f} | "
              f"{mean(name, 'bad3'):.1f} | {'' if np.isnan(delta) else f'{delta:.2f}'} |")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
