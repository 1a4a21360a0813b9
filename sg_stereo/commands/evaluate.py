"""``sg-stereo evaluate`` / ``scripts/evaluate.py``: score a model on a dataset (:func:`sg_stereo.evaluation.evaluate`)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any, Sequence

from .base import ArgumentParser, UsageError, command, prog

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
    from ..evaluation import DEFAULT_SPLITS, EVAL_DATASETS

    summary, epilog = CLI_DOC.split("\n\n", 1)
    p = ArgumentParser(prog=prog("evaluate"), description=summary, epilog=epilog,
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


@command
def main(argv: Sequence[str] | None = None) -> int:
    """``sg-stereo evaluate`` / ``scripts/evaluate.py``: 0 on success, 2 (one ``error:`` line) on a bad
    argument, model or dataset folder."""
    args = parse_args(argv)
    from ..configuration_sg import SGConfig
    from ..data.formats import StereoDataError
    from ..data.registry import get_dataset_spec
    from ..evaluation import (DEFAULT_SPLITS, evaluate, evaluation_max_disp, format_by_range, format_confidence,
                              format_summary, load_eval_dataset)
    from ..inference import StereoPredictor

    kwargs: dict[str, Any] = {}
    layout = get_dataset_spec(args.dataset).layout
    if layout == "sceneflow":
        kwargs = {"pass_": args.pass_, "list_file": args.list_file}
    elif layout == "middlebury":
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
        raise UsageError(error) from None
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
