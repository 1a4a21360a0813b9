"""What every sub-command shares: one argument parser class and one error convention.

A usage error (a bad flag value, a missing file or folder, a model that cannot be loaded) is one line
``error: MESSAGE`` on stderr and exit status 2, never a traceback. Command code raises :class:`UsageError`;
:class:`ArgumentParser` raises it for argparse's own errors; a command's ``main`` is wrapped in
:func:`command`, which turns it into the line and the status. ``--help`` still exits with status 0
(argparse's ``SystemExit``).
"""

from __future__ import annotations

import argparse
import functools
import os
import sys
from typing import Callable, NoReturn, Optional, Sequence

__all__ = ["EXIT_USAGE", "ArgumentParser", "UsageError", "command", "fail", "one_line_errors", "prog"]

#: The exit status of a usage error.
EXIT_USAGE = 2


class UsageError(Exception):
    """A problem with what the user asked for: reported as one ``error:`` line, exit status 2."""


def fail(error: object) -> int:
    """Print ``error: MESSAGE`` (one line) on stderr and return the exit status of a usage error."""
    print("error: " + " ".join(str(error).split()), file=sys.stderr)
    sys.stderr.flush()
    return EXIT_USAGE


def command(main: Callable[[Optional[Sequence[str]]], Optional[int]]) -> Callable[[Optional[Sequence[str]]], int]:
    """Decorator of a sub-command's ``main(argv) -> int``: a :class:`UsageError` becomes one ``error:`` line and
    exit status 2; ``None`` becomes 0."""

    @functools.wraps(main)
    def wrapped(argv: Optional[Sequence[str]] = None) -> int:
        try:
            return int(main(argv) or 0)
        except UsageError as error:
            return fail(error)

    return wrapped


class ArgumentParser(argparse.ArgumentParser):
    """``argparse`` whose errors raise :class:`UsageError` (one ``error: ...`` line under :func:`command`, no
    usage block)."""

    def error(self, message: str) -> NoReturn:  # argparse would print the usage and exit
        raise UsageError(f"{message} (see --help)")


def one_line_errors(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Make an existing parser (e.g. an ``HfArgumentParser``) report errors as :class:`ArgumentParser` does."""

    def error(message: str) -> NoReturn:
        raise UsageError(f"{message} (see --help)")

    parser.error = error  # type: ignore[method-assign]
    return parser


def prog(command: str) -> str:
    """The program name in usage lines: a script's own name under ``python scripts/X.py``, else
    ``sg-stereo COMMAND`` (the console script, ``python -m sg_stereo.cli``, a call from Python)."""
    name = os.path.basename(sys.argv[0]) if sys.argv and sys.argv[0] else ""
    script = name.endswith(".py") and name not in ("cli.py", "__main__.py") and os.path.basename(
        os.path.dirname(os.path.abspath(sys.argv[0]))) == "scripts"
    return name if script else f"sg-stereo {command}"
