"""``sg-stereo export-checkpoint RUN_DIR --step N OUT_DIR``: one checkpoint of a training run as a model
directory (:func:`sg_stereo.training.checkpoints.export_checkpoint`), scored on the run's held-out split.

    python scripts/export_checkpoint.py outputs/sg-stereo-synthetic-192 --step 600 outputs/step600
    python scripts/export_checkpoint.py outputs/sg-stereo-synthetic-192/checkpoints/checkpoint_5 outputs/step600

The folder written loads with ``SGStereoModel.from_pretrained`` and holds what a run's own model directory
holds (card, ``training_config.json``, ``eval_results.json`` with the step and the training seconds up to
it, the log up to it), so ``benchmarks/held_out_by_range.py`` scores it and ``scripts/ship_model.py`` ships
it. Exit status: 0 written; 2 a usage error (one ``error:`` line: no such run or step, a checkpoint that
does not verify, an output folder that is not empty).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Optional, Sequence

from .base import ArgumentParser, UsageError, command, prog


def parse_args(argv: Optional[Sequence[str]]) -> argparse.Namespace:
    p = ArgumentParser(prog=prog("export-checkpoint"),
                       description="Write one checkpoint of a training run as a save_pretrained model directory "
                                   "(weights, config, card, eval_results.json), scored on the run's held-out split.")
    p.add_argument("source", help="a run's output_dir (with --step) or one of its checkpoints/checkpoint_N folders")
    p.add_argument("output", help="the model directory to write (must not exist or be empty)")
    p.add_argument("--step", type=int, default=None, help="the optimiser step whose checkpoint to export (with a run folder)")
    p.add_argument("--no-eval", action="store_true", help="do not score the held-out split (eval_results.json has no metrics)")
    p.add_argument("--overwrite", action="store_true", help="write into an output folder that is not empty")
    p.add_argument("--no-progress", action="store_true", help="no progress bar while scoring")
    return p.parse_args(argv)


def resolve_checkpoint(source: Path, step: Optional[int]) -> Path:
    from ..training.checkpoints import CHECKPOINT_STATE_FILE, checkpoint_for_step

    if not source.is_dir():
        raise UsageError(f"{source}: no such folder")
    if (source / CHECKPOINT_STATE_FILE).is_file():
        if step is not None:
            saved = int(json.loads((source / CHECKPOINT_STATE_FILE).read_text())["step"])
            if saved != step:
                raise UsageError(f"{source} is the checkpoint of step {saved}, not of --step {step}")
        return source
    if step is None:
        raise UsageError(f"{source} is not a checkpoint folder: give --step N to pick one of the run's checkpoints")
    try:
        return checkpoint_for_step(source, step)
    except FileNotFoundError as error:
        raise UsageError(error) from None


@command
def main(argv: Optional[Sequence[str]] = None) -> int:
    args = parse_args(argv)
    out = Path(args.output)
    if out.is_file():
        raise UsageError(f"{out}: is a file, expected a folder")
    if out.is_dir() and any(out.iterdir()) and not args.overwrite:
        raise UsageError(f"{out}: exists and is not empty (pass --overwrite to write into it)")
    checkpoint = resolve_checkpoint(Path(args.source), args.step)
    from ..training.checkpoints import CorruptCheckpointError, export_checkpoint

    try:
        results = export_checkpoint(checkpoint, out, evaluate=not args.no_eval, progress=not args.no_progress)
    except (CorruptCheckpointError, FileNotFoundError, ValueError) as error:
        raise UsageError(error) from None
    m = results.get("metrics")
    scored = (f": held-out ({results['eval_split']}) EPE {m['epe']:.3f} px, D1 {m['d1']:.2f} %, bad-3 {m['bad3']:.2f} %"
              if m else "")
    print(f"{checkpoint} (step {results['step']}, {results['train_seconds'] / 60:.1f} min of training) "
          f"written to {out}{scored}")
    sys.stdout.flush()
    return 0
