#!/usr/bin/env python
"""Data-pipeline throughput: generated, and decoded + augmented, stereo pairs per second.

Generator section (``--section generator`` or ``all``): writes ``--gen-num`` synthetic pairs
(default 16, 256x512, max_disp 192, default scene options: mixed textures, photometric effects) with
``generate_synthetic_sceneflow(..., workers=N)`` for each ``--gen-workers`` value (default 1 and 2)
and prints pairs/s.

Loader section (``--section loader`` or ``all``):

Generates a small 960x540 synthetic SceneFlow set (default 16 pairs, in a temporary folder unless
``--dir`` is given), then iterates ``build_dataset("synthetic", ...)`` with a training
``StereoTransform`` (256x512 random crop, scale jitter, colour jitter) through a
``torch.utils.data.DataLoader``, single-process and with ``--workers`` worker processes, and prints
pairs/s for both.

Example::

    python benchmarks/data_throughput.py --num 16 --workers 2 --epochs 3
    python benchmarks/data_throughput.py --section generator --gen-num 16 --gen-workers 1 2
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import torch  # noqa: E402

from sg_stereo.data import (  # noqa: E402
    ColorJitter,
    StereoTransform,
    build_dataset,
    collate,
    generate_synthetic_sceneflow,
    worker_init_fn,
)


def measure(ds, workers: int, batch_size: int, epochs: int, seed: int = 0) -> float:
    """Pairs per second over ``epochs`` epochs, after one warm-up epoch (workers started)."""
    loader = torch.utils.data.DataLoader(
        ds, batch_size=batch_size, shuffle=True, num_workers=workers, collate_fn=collate,
        worker_init_fn=worker_init_fn if workers > 0 else None, persistent_workers=workers > 0,
        generator=torch.Generator().manual_seed(seed), drop_last=False,
    )
    for _ in loader:  # warm-up: starts the workers, fills the page cache
        pass
    n = 0
    t0 = time.perf_counter()
    for _ in range(epochs):
        for batch in loader:
            n += batch["left"].shape[0]
    return n / (time.perf_counter() - t0)


def measure_generator(num: int, height: int, width: int, max_disp: float, workers: int, **options) -> float:
    """Pairs per second of ``generate_synthetic_sceneflow`` (PNG + PFM writing included) with ``workers``
    processes, into a temporary folder (photographs already loaded: the first call warms them up)."""
    with tempfile.TemporaryDirectory(prefix="sg_stereo_gen_") as tmp:
        t0 = time.perf_counter()
        generate_synthetic_sceneflow(Path(tmp), num, height=height, width=width, max_disp=max_disp, num_test=0,
                                     passes=("finalpass",), progress=False, workers=workers, **options)
        return num / (time.perf_counter() - t0)


def generator_section(args) -> None:
    options = {"textures": args.gen_textures, "photometric": not args.gen_no_photometric}
    h, w = args.gen_size
    measure_generator(2, h, w, args.gen_max_disp, 1, **options)  # warm-up: imports, photographs, caches
    print(f"generator: {args.gen_num} pairs of {w}x{h}, max_disp {args.gen_max_disp:g}, textures {args.gen_textures}, "
          f"photometric {'off' if args.gen_no_photometric else 'on'}, CPU ({os.cpu_count()} cores visible)")
    for n in args.gen_workers:
        rate = measure_generator(args.gen_num, h, w, args.gen_max_disp, n, **options)
        print(f"{f'workers={n}':>16}: {rate:7.2f} pairs/s")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--dir", type=Path, default=None, help="reuse / write the synthetic set here")
    p.add_argument("--num", type=int, default=16, help="pairs to generate")
    p.add_argument("--height", type=int, default=540)
    p.add_argument("--width", type=int, default=960)
    p.add_argument("--crop", type=int, nargs=2, default=(256, 512), metavar=("H", "W"))
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--batch-size", type=int, default=4)
    p.add_argument("--epochs", type=int, default=3, help="timed epochs over the set")
    p.add_argument("--no-augment", action="store_true", help="crop + normalise only")
    p.add_argument("--section", choices=("all", "generator", "loader"), default="all")
    p.add_argument("--gen-num", type=int, default=16, help="generator section: pairs per measurement")
    p.add_argument("--gen-size", type=int, nargs=2, default=(256, 512), metavar=("H", "W"))
    p.add_argument("--gen-max-disp", type=float, default=192)
    p.add_argument("--gen-workers", type=int, nargs="+", default=(1, 2), help="worker counts to measure")
    p.add_argument("--gen-textures", choices=("mixed", "natural", "procedural"), default="mixed")
    p.add_argument("--gen-no-photometric", action="store_true")
    args = p.parse_args()

    if args.section in ("all", "generator"):
        generator_section(args)
    if args.section == "generator":
        return 0

    torch.set_num_threads(1)
    tmp = None
    root = args.dir
    if root is None:
        tmp = tempfile.TemporaryDirectory(prefix="sg_stereo_bench_")
        root = Path(tmp.name)
    if not (root / "FlyingThings3D").is_dir():
        t0 = time.perf_counter()
        generate_synthetic_sceneflow(root, args.num, height=args.height, width=args.width, num_test=0,
                                     passes=("finalpass",), progress=False)
        gen = time.perf_counter() - t0
        print(f"generated {args.num} pairs of {args.width}x{args.height} in {gen:.1f} s "
              f"({gen / args.num:.2f} s/pair)")
    if args.no_augment:
        transform = StereoTransform.crop_only(crop_size=tuple(args.crop))
    else:
        transform = StereoTransform(crop_size=tuple(args.crop), scale_range=(-0.2, 0.4), stretch_prob=0.8,
                                    color=ColorJitter(), asymmetric_prob=0.2, normalize="imagenet")
    ds = build_dataset("synthetic", root, "train", transform=transform)
    single = measure(ds, 0, args.batch_size, args.epochs)
    multi = measure(ds, args.workers, args.batch_size, args.epochs) if args.workers > 0 else float("nan")
    print(f"device: CPU ({os.cpu_count()} cores visible), {len(ds)} pairs of {args.width}x{args.height}, "
          f"crop {args.crop[0]}x{args.crop[1]}, batch {args.batch_size}, "
          f"{'crop only' if args.no_augment else 'scale + colour jitter'}")
    print(f"{'single process':>16}: {single:7.1f} pairs/s")
    print(f"{f'{args.workers} workers':>16}: {multi:7.1f} pairs/s")
    if tmp is not None:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
