#!/usr/bin/env python
"""Evaluate an sg_stereo model: the same command as ``sg-stereo evaluate`` (``--help`` lists the options).

    python scripts/evaluate.py --model outputs/msnet2d-sg --dataset kitti2015 --data-root data/kitti2015 --split val

The logic lives in :func:`sg_stereo.commands.evaluate.main`.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing

from sg_stereo.commands.evaluate import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
