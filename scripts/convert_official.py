#!/usr/bin/env python
"""Convert an official checkpoint into a save_pretrained directory: the same command as ``sg-stereo convert``.

    python scripts/convert_official.py CKPT OUT_DIR --backbone NAME [--d-ext 0 --interpolation trilinear ...]

The logic lives in :func:`sg_stereo.commands.convert.main`.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing

from sg_stereo.commands.convert import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
