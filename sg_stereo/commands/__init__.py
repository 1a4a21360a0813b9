"""``sg-stereo COMMAND [ARGS ...]``: the package's one command layer.

Every sub-command is one module of this package holding its parser and its ``main(argv) -> int``:

=====================  ====================================================
``train``              :mod:`sg_stereo.commands.train` (also ``accelerate launch scripts/train.py``)
``predict``            :mod:`sg_stereo.commands.predict`
``evaluate``           :mod:`sg_stereo.commands.evaluate`
``export``             :mod:`sg_stereo.commands.export`
``export-checkpoint``  :mod:`sg_stereo.commands.export_checkpoint`
``convert``            :mod:`sg_stereo.commands.convert`
``make-synthetic``     :mod:`sg_stereo.commands.make_synthetic`
``env``                :mod:`sg_stereo.commands.env`
=====================  ====================================================

The dispatcher below imports a sub-command's module only when it runs, so ``sg-stereo --help`` starts at
once; ``scripts/*.py`` call the same functions, so ``python scripts/X.py ...`` and ``sg-stereo X ...`` behave
identically. They share :mod:`sg_stereo.commands.base`: one parser class, one error convention (a usage
error is one line ``error: ...`` on stderr and exit status 2). The library modules hold no argument parsing.
"""

from __future__ import annotations

import importlib
import sys
from typing import NamedTuple, Optional, Sequence

from .base import EXIT_USAGE, fail
from .env import SUMMARY as ENV_SUMMARY
from .env import version

__all__ = ["COMMANDS", "EXIT_USAGE", "Command", "command_main", "main"]


class Command(NamedTuple):
    target: str  # "module:function" of its main(argv) -> int
    summary: str  # the line of `sg-stereo --help`


COMMANDS: dict[str, Command] = {name: Command(f"sg_stereo.commands.{module}:main", summary) for name, module, summary in (
    ("train", "train", "train a model (SG loss, any backbone; also under `accelerate launch`)"),
    ("predict", "predict", "predict disparity maps of one pair or two folders of pairs"),
    ("evaluate", "evaluate", "score a model on SceneFlow, KITTI, Middlebury, synthetic or your folders"),
    ("export", "export", "export a model to ONNX"),
    ("export-checkpoint", "export_checkpoint", "write one checkpoint of a training run as a model directory"),
    ("convert", "convert", "convert an official checkpoint into a save_pretrained directory"),
    ("make-synthetic", "make_synthetic", "write a synthetic SceneFlow-layout dataset"),
    ("env", "env", ENV_SUMMARY),
)}


def command_main(command: str):
    """The ``main(argv) -> int`` function of a sub-command (imported now)."""
    module, _, function = COMMANDS[command].target.partition(":")
    return getattr(importlib.import_module(module), function)


def _help() -> str:
    width = max(map(len, COMMANDS))
    rows = "\n".join(f"  {name:<{width}}  {description}" for name, (_, description) in COMMANDS.items())
    return (f"usage: sg-stereo COMMAND [ARGS ...]\n\nDeep stereo matching with Sampling-Gaussian supervision "
            f"(sg_stereo {version('sg-stereo') or ''}).\n\ncommands:\n{rows}\n\n"
            "`sg-stereo COMMAND --help` lists the options of a command; `sg-stereo --version` prints the version.")


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point of the ``sg-stereo`` console script."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv:
        return fail("missing COMMAND, one of " + ", ".join(COMMANDS) + " (see sg-stereo --help)")
    command, rest = argv[0], argv[1:]
    if command in ("-h", "--help", "help"):
        print(_help())
        return 0
    if command in ("-V", "--version"):
        print(f"sg-stereo {version('sg-stereo')}")
        return 0
    if command not in COMMANDS:
        return fail(f"unknown command {command!r}, expected one of " + ", ".join(COMMANDS) + " (see sg-stereo --help)")
    module = COMMANDS[command].target.partition(":")[0]
    try:
        function = command_main(command)
    except ModuleNotFoundError as error:  # a sub-command whose module this installation lacks
        if error.name is None or not module.startswith(error.name):
            raise
        return fail(f"sg-stereo {command} is not available in this installation (no module {error.name})")
    return int(function(rest) or 0)


