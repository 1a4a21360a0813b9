#!/usr/bin/env python
"""Predict disparity maps with a trained sg_stereo model: ``sg-stereo predict`` as a script.

The command line lives in :mod:`sg_stereo.commands.predict` (``python scripts/predict.py --help``).
"""

from __future__ import annotations

import sys

from sg_stereo.commands.predict import main

if __name__ == "__main__":
    sys.exit(main())
