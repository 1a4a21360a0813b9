#!/usr/bin/env python
"""Train an SG stereo model: ``[accelerate launch] scripts/train.py [--config FILE.yaml] [--flag value ...]``,
the same command as ``sg-stereo train``.

With no arguments it trains the package defaults: SG-MSNet2D on a synthetic SceneFlow-format set generated once
into ``.cache/synthetic``, evaluated before and after training on held-out pairs, written to
``outputs/sg-msnet2d-synthetic``. The main job (``make train``) is ``--config configs/synthetic_sg_gwcnet-g.yaml``
(``sg_stereo.training.arguments.MAIN_JOB_PRESET``). Flags override the YAML preset; ``--help`` lists them all.
The loop lives in :mod:`sg_stereo.training` (its command line: :func:`sg_stereo.commands.train.main`).
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing

from sg_stereo.commands.train import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
