#!/usr/bin/env python
"""Does a model lose accuracy at depth edges when the views are anti-aliased, as a camera's pixels are?

    python benchmarks/antialiased_views.py --model pretrained/sg-stereo-synthetic --pairs 12 --json antialiased.json

The synthetic generator renders by point sampling: each pixel shows the one surface at its centre, so an object
edge is a hard step. A camera integrates light over the pixel's area, so real edges have mixed pixels. This
benchmark renders each held-out scene (generator version 3, the clean render) at ``--factor`` times the size and
makes three versions of the same pair at the scored size:

* ``point``: the middle sample of each ``factor x factor`` block, what the generator itself gives;
* ``area``: the block mean (``cv2.INTER_AREA``), the pixel-area integral, so edges get mixed pixels;
* ``point+blur``: ``point`` under a Gaussian blur of sigma 0.7 px, the generator's own defocus effect, for scale.

All three share one ground truth (the middle sample's disparity divided by the factor) and one mask (not occluded,
inside the model's range), and the errors are split into the pixels within 4 px of a depth edge and the rest
(:func:`sg_stereo.metrics.edge_breakdown`, pooled over the pairs). A large gap between ``point`` and ``area`` near
edges would say that the generator's hard edges are a domain gap to real pairs; no gap says they are not.
Held-out seeds ``[424242, i]`` are used by no training set.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

VIEWS = ("point", "area", "point+blur")


def views_of(pair, factor: int, size: tuple[int, int]) -> dict:
    """The three versions of one ``factor``-times rendered pair at ``size`` (H, W): ``{name: (left, right)}``."""
    import cv2
    import numpy as np

    h, w = size
    mid = factor // 2
    point = tuple(np.ascontiguousarray(v[mid::factor, mid::factor]) for v in (pair.left, pair.right))
    area = tuple(cv2.resize(v, (w, h), interpolation=cv2.INTER_AREA) for v in (pair.left, pair.right))
    blur = tuple(cv2.GaussianBlur(v, (0, 0), 0.7) for v in point)
    return dict(zip(VIEWS, (point, area, blur)))


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--model", default="pretrained/sg-stereo-synthetic", help="a model directory (default: the shipped one)")
    p.add_argument("--pairs", type=int, default=12, help="held-out scenes (default 12)")
    p.add_argument("--height", type=int, default=128, help="scored height (a multiple of 16; default 128)")
    p.add_argument("--width", type=int, default=320, help="scored width (a multiple of 16; default 320)")
    p.add_argument("--max-disp", type=float, default=64.0, help="the scenes' largest disparity at the scored size (default 64)")
    p.add_argument("--factor", type=int, default=3, help="render at this many times the size; odd, so a block has a middle sample (default 3)")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)
    if args.factor < 3 or args.factor % 2 == 0:
        p.error(f"--factor must be odd and >= 3, got {args.factor}")
    if args.pairs < 1:
        p.error(f"--pairs must be >= 1, got {args.pairs}")
    if args.height % 16 or args.width % 16:
        p.error(f"--height and --width must be multiples of 16, got {args.height}x{args.width}")
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    import numpy as np
    import torch
    from tqdm.auto import tqdm

    from sg_stereo import SGStereoModel, StereoPredictor
    from sg_stereo.data.synthetic import render_pair
    from sg_stereo.metrics import EdgeAccumulator

    torch.set_num_threads(args.threads)
    model = SGStereoModel.from_pretrained(args.model)
    predictor = StereoPredictor(model)
    f, size = args.factor, (args.height, args.width)
    pooled = {name: EdgeAccumulator() for name in VIEWS}
    for i in tqdm(range(args.pairs), desc="antialiased views", unit="pair"):
        pair = render_pair(args.height * f, args.width * f, max_disp=args.max_disp * f, seed=[424242, i],
                           photometric=False, generator_version="3")
        gt = (pair.disparity[f // 2::f, f // 2::f] / f).astype(np.float32)
        valid = ~pair.occlusion[f // 2::f, f // 2::f] & (gt > 0) & (gt < model.config.max_disp)
        for name, (left, right) in views_of(pair, f, size).items():
            disparity = predictor.predict(left, right).disparity
            pooled[name].update(torch.from_numpy(np.asarray(disparity, dtype=np.float32)), torch.from_numpy(gt),
                                torch.from_numpy(valid))
    results = {name: acc.summary() for name, acc in pooled.items()}
    print(f"{args.pairs} held-out scenes rendered at {f}x, scored at {args.width}x{args.height} (disparities up to "
          f"{args.max_disp:g} px); model {args.model}; {args.threads} threads")
    print("| views | near-edge EPE | near-edge bad-1 / bad-2 (%) | interior EPE | interior bad-1 / bad-2 (%) | near-edge share (%) |")
    print("|---|---:|---:|---:|---:|---:|")
    for name, r in results.items():
        e, i = r["edge"], r["interior"]
        print(f"| {name} | {e['epe']:.3f} | {e['bad1']:.2f} / {e['bad2']:.2f} | {i['epe']:.3f} | "
              f"{i['bad1']:.2f} / {i['bad2']:.2f} | {e['share']:.1f} |")
    if args.json is not None:
        record = {"model": args.model, "pairs": args.pairs, "size": list(size), "factor": f, "max_disp": args.max_disp,
                  "threads": args.threads, "results": results}
        args.json.write_text(json.dumps(record, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
