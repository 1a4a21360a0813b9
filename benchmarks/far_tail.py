#!/usr/bin/env python
"""The soft-argmax's far tail at small disparities: how much probability a model puts far beyond the truth,
and how far that mass drags the expectation.

    python benchmarks/far_tail.py --recipe configs/cpu_recipe_gwcnet-g.yaml --train-pairs 1000 \\
        --models pretrained/sg-stereo-synthetic outputs/sg-stereo-synthetic-192 --pairs 0 4 8 12

For every held-out pixel with ``0 < gt < --low-max`` (10 px) it reads the final distribution over bins and
reports, per model: the mass on bins at ``>= --far-from`` px (48 by default: far beyond any of these pixels'
truths, well inside a 96 px or 192 px range), its mean and median over the pixels, the share of pixels
with more than 1 % there, the pull ``|E[d] - E[d | bins < far_from]|`` that mass exerts on the soft-argmax
(mean and median, px), and the EPE of the same pixels. A model whose low band is worse for its far tail shows
a large pull beside a low band EPE of about the same size; one whose distributions sit in the right place
and are only too wide shows a small pull.

The distribution read is the final head's (``StereoOutput.probability``), the one the predictor's
expectation and uncertainty come from, at the input size, float32, the same padding as the predictor.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))


def tail_statistics(probability, bin_values, disparity, gt, mask, far_from: float):
    """Per masked pixel: ``(far mass, pull, |disparity - gt|)``, three ``[P]`` tensors.

    ``probability`` ``[bins, H, W]`` (sums to 1 over bins), ``bin_values`` ``[bins]`` px, ``disparity`` and
    ``gt`` ``[H, W]``, ``mask`` ``bool [H, W]``. The far mass is the probability on bins ``>= far_from``; the
    pull is ``|E[d] - E[d | bins < far_from]|``, how far that mass moves the soft-argmax."""
    bins = bin_values.view(-1, 1, 1)
    far = bins >= far_from
    far_mass = (probability * far).sum(0)
    near = probability * ~far
    near_mean = (near * bins).sum(0) / near.sum(0).clamp_min(1e-12)
    mean = (probability * bins).sum(0)
    return far_mass[mask], (mean - near_mean).abs()[mask], (disparity - gt).abs()[mask]


def far_tail(model_dir: str, samples: list, low_max: float, far_from: float, threads: int) -> dict:
    """The far-tail statistics of one model over the low-band pixels of ``samples``."""
    import numpy as np
    import torch

    from sg_stereo import SGStereoModel, StereoPredictor
    from sg_stereo.evaluation import sample_masks

    torch.set_num_threads(threads)
    model = SGStereoModel.from_pretrained(model_dir).eval()
    predictor = StereoPredictor(model, dtype=torch.float32, optimize=False)
    parts = []
    for sample in samples:
        left, right = predictor.prepare_pair(sample["left"], sample["right"])
        x_left, x_right, padding = predictor.processor.preprocess(left[None], right[None], dtype=torch.float32)
        with torch.inference_mode():
            out = model(x_left, x_right)
        gt = torch.as_tensor(np.asarray(sample["disparity"], dtype=np.float32))
        mask = torch.as_tensor(sample_masks(sample)["all"]) & (gt < low_max)
        if mask.any():
            parts.append(tail_statistics(predictor.processor.postprocess(out.probability, padding).float()[0],
                                         out.bin_values.float(),
                                         predictor.processor.postprocess(out.disparity, padding).float()[0],
                                         gt, mask, far_from))
    if not parts:
        raise ValueError(f"no held-out pixel with 0 < gt < {low_max:g} px in the pairs read")
    mass, pull, err = (torch.cat(p) for p in zip(*parts))
    return {"model": model_dir, "max_disp": model.config.max_disp, "pixels": int(mass.numel()),
            "far_mass_mean": float(mass.mean()), "far_mass_median": float(mass.median()),
            "share_over_1pct": float((mass > 0.01).float().mean()), "pull_mean": float(pull.mean()),
            "pull_median": float(pull.median()), "epe": float(err.mean())}


def format_rows(rows: list[dict]) -> str:
    lines = ["| model | range (px) | pixels | far mass mean / median (%) | pixels > 1 % far (%) | "
             "pull mean / median (px) | EPE (px) |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['model']} | {r['max_disp']} | {r['pixels']} | {100 * r['far_mass_mean']:.2f} / "
                     f"{100 * r['far_mass_median']:.2f} | {100 * r['share_over_1pct']:.1f} | {r['pull_mean']:.2f} / "
                     f"{r['pull_median']:.2f} | {r['epe']:.2f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--recipe", required=True, type=Path, help="training recipe (YAML) whose held-out split is read")
    p.add_argument("--models", required=True, nargs="+", help="save_pretrained directories")
    p.add_argument("--train-pairs", type=int, default=None,
                   help="generate the set with this many training pairs instead of the recipe's (the held-out pairs "
                        "do not depend on it)")
    p.add_argument("--pairs", type=int, nargs="+", default=None, help="held-out pair indices (default: all)")
    p.add_argument("--low-max", type=float, default=10.0, help="the low band: 0 < gt < LOW_MAX px (default 10)")
    p.add_argument("--far-from", type=float, default=48.0, help="the far tail: bins at >= FAR_FROM px (default 48)")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--json", type=Path, default=None, help="write the rows here")
    args = p.parse_args(argv)
    if not args.recipe.is_file():
        p.error(f"no recipe {args.recipe}")
    for m in args.models:
        if not (Path(m) / "config.json").is_file():
            p.error(f"{m} is not a save_pretrained directory (no config.json)")
    if not 0 < args.low_max < args.far_from:
        p.error(f"need 0 < --low-max < --far-from, got {args.low_max:g} and {args.far_from:g}")

    from sg_stereo.training.held_out import recipe_held_out_set

    try:
        cfg, root, dataset = recipe_held_out_set(args.recipe, args.train_pairs)
    except ValueError as error:
        p.error(str(error))
    indices = args.pairs if args.pairs is not None else list(range(len(dataset)))
    bad = [i for i in indices if not 0 <= i < len(dataset)]
    if bad:
        p.error(f"--pairs {bad}: the held-out split has {len(dataset)} pairs")
    samples = [dataset[i] for i in indices]
    rows = [far_tail(m, samples, args.low_max, args.far_from, args.threads) for m in args.models]
    print(f"held-out pairs {indices} of {args.recipe} ({root}); pixels 0 < gt < {args.low_max:g} px, far tail: bins "
          f">= {args.far_from:g} px; float32, {args.threads} threads")
    print(format_rows(rows))
    if args.json:
        args.json.write_text(json.dumps({"recipe": str(args.recipe), "pairs": indices, "low_max": args.low_max,
                                         "far_from": args.far_from, "rows": rows}, indent=2))


if __name__ == "__main__":
    main()
