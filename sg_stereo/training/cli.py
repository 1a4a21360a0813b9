"""``scripts/train.py``: parse the command line, train, print the result. A bad flag value, preset or
dataset folder ends the program with one line ``error: ...`` on stderr and exit status 2."""

from __future__ import annotations

import sys
from typing import Optional, Sequence

from ..data.formats import StereoDataError
from .arguments import config_from_args
from .checkpoints import CorruptCheckpointError
from .loop import train


def fail(error: BaseException) -> int:
    """Print ``error: MESSAGE`` (one line) on stderr; the exit status of a usage error."""
    print("error: " + " ".join(str(error).split()), file=sys.stderr)
    sys.stderr.flush()
    return 2


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point of ``scripts/train.py`` (every process runs it under ``accelerate launch``)."""
    try:
        cfg = config_from_args(argv)
        cfg.validate()
    except (ValueError, OSError) as error:  # a bad value, an unknown option, an unreadable preset
        return fail(error)
    try:
        result = train(cfg)
    except (StereoDataError, FileNotFoundError, FileExistsError, CorruptCheckpointError) as error:
        # a dataset or init_from path, or no checkpoint to resume from that verifies
        return fail(error)
    if result["is_main_process"]:
        def epe(m: Optional[dict]) -> str:
            return "n/a" if not m else f"{m['epe']:.3f} px (D1 {m['d1']:.2f} %, bad-3 {m['bad3']:.2f} %)"

        print(f"\nmodel written to {result['output_dir']} after {result['step']} steps "
              f"({result['wall_seconds']:.0f} s in all, {result['train_seconds']:.0f} s training)")
        print(f"held-out EPE before training: {epe(result['initial_metrics'])}")
        print(f"held-out EPE after training:  {epe(result['metrics'])}")
        constant = (result.get("constant_prediction") or {}).get("all")
        if constant:
            print(f"a constant prediction ({constant['value']:.2f} px, the training median): {epe(constant)}")
        sys.stdout.flush()
    return 0
