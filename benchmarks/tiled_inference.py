"""Big images in bounded memory: peak RSS and time of tiled inference (``StereoPredictor(max_megapixels=...)``)
against one pass, and how far the tiled disparities are from the one-pass ones.

    python benchmarks/tiled_inference.py                               # the shipped model, 8.4 MP, 0.5 MP tiles
    python benchmarks/tiled_inference.py --backbones gwcnet-g msnet2d  # random-init models of other backbones
    python benchmarks/tiled_inference.py --big 3000x4000 --tile-mp 0.3

Every measurement runs in its own process (its peak RSS is its own), float32, the default (optimised)
predictor, ``--threads`` threads. Two sections:

* **accuracy**: one synthetic pair (``--small``, default 384x1248, generator version 2, range ``--max-disp``)
  predicted in one pass and in tiles: EPE of each on the visible pixels, mean / 99th percentile / max
  |tiled - one pass|. The shipped model is used (``default``); other backbones are random-init and only
  measured for memory;
* **memory**: a ``--big`` synthetic pair (default 2048x4096 = 8.4 MP) predicted in tiles: peak RSS, tiles,
  seconds; and one pass at the small size, whose peak RSS per megapixel gives the largest image one pass fits
  in ``--memory-gb`` (linear in the pixels, as ``benchmarks/inference_speed.py`` measures).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def parse_size(text: str) -> tuple[int, int]:
    h, w = text.lower().split("x")
    return int(h), int(w)


def worker(args: argparse.Namespace) -> None:
    import numpy as np
    import torch

    from sg_stereo import SGConfig, SGStereoModel, StereoPredictor
    from sg_stereo.data.synthetic import render_pair

    torch.set_num_threads(args.threads)
    h, w = args.size
    pair = render_pair(h, w, args.max_disp, seed=11, generator_version="2")
    if args.backbone == "default":
        model = None
    else:
        torch.manual_seed(0)
        model = SGStereoModel(SGConfig(backbone=args.backbone)).eval()
    predictor = StereoPredictor(model, max_megapixels=args.tile_mp or None)
    tiles = len(predictor.tiles(h, w))
    start = time.perf_counter()
    result = predictor.predict(pair.left, pair.right)
    seconds = time.perf_counter() - start
    if args.save:
        np.save(args.save, result.disparity)
        np.save(args.save.replace(".npy", "_gt.npy"), np.where(pair.occlusion, np.nan, pair.disparity))
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 ** 2
    print(json.dumps({"seconds": seconds, "peak_gb": peak, "tiles": tiles}))


def measure(args: argparse.Namespace, backbone: str, size: tuple[int, int], tile_mp: float, save: str = "") -> dict:
    cmd = [sys.executable, __file__, "--worker", "--backbone", backbone, "--size", f"{size[0]}x{size[1]}",
           "--threads", str(args.threads), "--tile-mp", str(tile_mp), "--max-disp", str(args.max_disp), "--save", save]
    proc = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "PYTHONWARNINGS": "ignore"})
    if proc.returncode:
        return {"error": (proc.stderr.strip().splitlines() or [f"exit {proc.returncode}"])[-1]}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], epilog=__doc__.split("\n\n", 1)[1],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--backbones", nargs="+", default=["default"],
                   help="'default' (the shipped model) and/or backbone names (random-init, memory only)")
    p.add_argument("--small", type=parse_size, default=(384, 1248), help="the pair both paths run (HxW)")
    p.add_argument("--big", type=parse_size, default=(2048, 4096), help="the pair only tiles run (HxW)")
    p.add_argument("--tile-mp", type=float, default=0.5, help="max_megapixels of the tiled path")
    p.add_argument("--small-tile-mp", type=float, default=0.15, help="max_megapixels for the accuracy pair")
    p.add_argument("--max-disp", type=float, default=90, help="largest disparity of the synthetic pairs")
    p.add_argument("--memory-gb", type=float, default=8.0, help="the memory for 'largest image in one pass'")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--skip-big", action="store_true", help="accuracy and one-pass memory only")
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--backbone", help=argparse.SUPPRESS)
    p.add_argument("--size", type=parse_size, help=argparse.SUPPRESS)
    p.add_argument("--save", default="", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.worker:
        worker(args)
        return 0

    import numpy as np

    from sg_stereo.cpu import cpu_flags, cpu_info

    flags = cpu_flags()
    isa = "AVX-512" if "avx512f" in flags else ("AVX2" if "avx2" in flags else "no AVX2")
    print(f"# tiled inference: {cpu_info()[0]} ({isa}, {os.cpu_count()} CPUs), {args.threads} threads, float32, "
          "the default predictor")
    print("| model | size | path | tiles | time (s) | peak RSS (GB) | EPE (px) | mean / p99 / max abs(tiled - one pass) (px) |")
    print("|---|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for backbone in args.backbones:
            size = args.small
            one = measure(args, backbone, size, 0, str(Path(tmp) / f"{backbone}_one.npy"))
            tiled = measure(args, backbone, size, args.small_tile_mp, str(Path(tmp) / f"{backbone}_tiled.npy"))
            rows = [("one pass", one), (f"tiles of {args.small_tile_mp:g} MP", tiled)]
            diff = ""
            if "error" not in one and "error" not in tiled:
                a, b = np.load(Path(tmp) / f"{backbone}_one.npy"), np.load(Path(tmp) / f"{backbone}_tiled.npy")
                gt = np.load(Path(tmp) / f"{backbone}_one_gt.npy")
                visible = np.isfinite(gt)
                one["epe"], tiled["epe"] = (float(np.abs(x - gt)[visible].mean()) for x in (a, b))
                d = np.abs(b - a)
                diff = f"{d.mean():.3f} / {np.percentile(d, 99):.3f} / {d.max():.3f}"
            for label, r in rows:
                if "error" in r:
                    print(f"| {backbone} | {size[0]}x{size[1]} | {label} | failed: {r['error']} | | | | |")
                    continue
                epe = f"{r['epe']:.3f}" if backbone == "default" and "epe" in r else "-"
                print(f"| {backbone} | {size[0]}x{size[1]} | {label} | {r['tiles']} | {r['seconds']:.1f} | {r['peak_gb']:.2f} | "
                      f"{epe} | {diff if label != 'one pass' else ''} |", flush=True)
            half = (size[0] // 2 // 32 * 32, size[1] // 2 // 32 * 32)
            smaller = measure(args, backbone, half, 0)
            if "error" not in one and "error" not in smaller:
                (p0, m0), (p1, m1) = (half[0] * half[1] / 1e6, smaller["peak_gb"]), (size[0] * size[1] / 1e6, one["peak_gb"])
                slope = (m1 - m0) / (p1 - p0)
                fits = p1 + (args.memory_gb - m1) / slope if slope > 0 else float("inf")
                print(f"| {backbone} | {half[0]}x{half[1]} | one pass | 1 | {smaller['seconds']:.1f} | {smaller['peak_gb']:.2f} | - | |")
                print(f"|  | one pass in {args.memory_gb:g} GB: up to about {fits:.1f} MP ({slope:.2f} GB per MP, fitted on "
                      f"the two one-pass rows) | | | | | | |")
            if not args.skip_big:
                big = measure(args, backbone, args.big, args.tile_mp)
                if "error" in big:
                    print(f"| {backbone} | {args.big[0]}x{args.big[1]} | tiles of {args.tile_mp:g} MP | failed: {big['error']} | | | | |")
                else:
                    print(f"| {backbone} | {args.big[0]}x{args.big[1]} ({args.big[0] * args.big[1] / 1e6:.1f} MP) | "
                          f"tiles of {args.tile_mp:g} MP | {big['tiles']} | {big['seconds']:.1f} | {big['peak_gb']:.2f} | - | |",
                          flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
