"""``sg-stereo``, the console script: the dispatcher of :mod:`sg_stereo.commands` (``python -m sg_stereo.cli``)."""

from __future__ import annotations

from .commands import COMMANDS, command_main, main

__all__ = ["COMMANDS", "command_main", "main"]

if __name__ == "__main__":
    raise SystemExit(main())
