#!/usr/bin/env python
"""Write a synthetic SceneFlow-layout stereo dataset: the same command as ``sg-stereo make-synthetic``.

    python scripts/make_synthetic.py data/synthetic --num 200 --height 256 --width 512 --max-disp 192

The logic lives in :func:`sg_stereo.commands.make_synthetic.main`.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing

from sg_stereo.commands.make_synthetic import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
