#!/usr/bin/env python
"""Export one checkpoint of a training run as a model directory: the same command as
``sg-stereo export-checkpoint`` (``--help`` lists the options).

    python scripts/export_checkpoint.py outputs/sg-stereo-synthetic-192 --step 600 outputs/step600

The logic lives in :func:`sg_stereo.commands.export_checkpoint.main`.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing

from sg_stereo.commands.export_checkpoint import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
