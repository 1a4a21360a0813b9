"""``sg-stereo make-synthetic`` / ``scripts/make_synthetic.py``: write a synthetic SceneFlow-layout dataset
(:func:`sg_stereo.data.synthetic.generate_synthetic_sceneflow`)."""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Optional, Sequence

from .base import ArgumentParser, UsageError, command, prog

CLI_DOC = """Write a synthetic SceneFlow-layout stereo dataset.

    sg-stereo make-synthetic data/synthetic --num 200 --height 256 --width 512 --max-disp 192

The output is read by ``sg_stereo.data.load_sceneflow(OUT, "train" | "test")``, by
``build_dataset("synthetic", OUT, split)`` and by ``sg-stereo train --dataset synthetic --data-root OUT``.
Textures are crops of scikit-image's photographs mixed with procedural ones (``--textures``); each view
gets its own camera effects unless ``--no-photometric``; pairs are rendered in ``--workers`` processes.
"""


@command
def main(argv: Optional[Sequence[str]] = None) -> int:
    """``sg-stereo make-synthetic`` / ``scripts/make_synthetic.py``: 0 on success, 2 (one ``error:`` line) on a
    bad argument or an output folder that already holds pairs."""
    from ..data.synthetic import GENERATOR_VERSION, GENERATOR_VERSIONS, TEXTURE_MODES, generate_synthetic_sceneflow

    summary, epilog = CLI_DOC.split("\n\n", 1)
    p = ArgumentParser(prog=prog("make-synthetic"), description=summary, epilog=epilog,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("out", help="output folder (root of the SceneFlow-style tree)")
    p.add_argument("--num", type=int, required=True, help="total number of pairs (train + test)")
    p.add_argument("--height", type=int, default=256)
    p.add_argument("--width", type=int, default=512)
    p.add_argument("--max-disp", type=float, default=192)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--test-fraction", type=float, default=0.1, help="share of pairs written to TEST")
    p.add_argument("--num-test", type=int, default=None, help="explicit number of TEST pairs")
    p.add_argument("--textures", choices=TEXTURE_MODES, default="mixed",
                   help="surface textures: photographs and procedural (mixed), photographs only, procedural only")
    p.add_argument("--no-photometric", action="store_true", help="no per-view camera effects (clean renders)")
    p.add_argument("--num-objects", type=int, nargs=2, default=None, metavar=("LO", "HI"),
                   help="foreground shapes per scene (inclusive range; default 6 16)")
    p.add_argument("--generator-version", choices=GENERATOR_VERSIONS, default=GENERATOR_VERSION,
                   help="scene generator (1: the earlier layout, fewer objects near the top of the range; 3: version 2 "
                        "plus thin structures, curved, textureless and repeated-pattern surfaces and camera effects)")
    p.add_argument("--workers", type=int, default=None, help="rendering processes (default: the CPUs available)")
    p.add_argument("--right-disparity", action="store_true", help="also write right-view disparities")
    p.add_argument("--occlusion", action="store_true", help="also write occlusion masks (disparity_occlusions/)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing FlyingThings3D folder")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    for name in ("num", "height", "width"):
        if getattr(args, name) < 1:
            p.error(f"--{name} must be at least 1, got {getattr(args, name)}")
    if not (args.max_disp > 0 and math.isfinite(args.max_disp)):
        p.error(f"--max-disp must be a positive number, got {args.max_disp:g}")
    if not 0 <= args.test_fraction <= 1:
        p.error(f"--test-fraction must be in [0, 1], got {args.test_fraction:g}")
    if args.workers is not None and args.workers < 1:
        p.error(f"--workers must be at least 1, got {args.workers}")
    if args.num_objects is not None and not 0 <= args.num_objects[0] <= args.num_objects[1]:
        p.error(f"--num-objects needs 0 <= LO <= HI, got {args.num_objects[0]} {args.num_objects[1]}")
    if Path(args.out).exists() and not Path(args.out).is_dir():
        p.error(f"OUT {args.out} exists and is not a folder")
    try:
        meta = generate_synthetic_sceneflow(
            args.out, args.num, height=args.height, width=args.width, max_disp=args.max_disp,
            seed=args.seed, test_fraction=args.test_fraction, num_test=args.num_test,
            write_right_disparity=args.right_disparity, overwrite=args.overwrite,
            progress=False if args.no_progress else None, textures=args.textures,
            photometric=not args.no_photometric, num_objects=args.num_objects,
            generator_version=args.generator_version, write_occlusion=args.occlusion, workers=args.workers,
        )
    except (ValueError, FileExistsError, ImportError, FileNotFoundError) as error:
        raise UsageError(error) from None
    print(f"wrote {meta['train']} train + {meta['test']} test pairs ({args.height}x{args.width}) to {args.out}")
    return 0
