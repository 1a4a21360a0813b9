"""``sg-stereo``: one command for the package, ``sg-stereo COMMAND [ARGS ...]``.

Each sub-command is a package function ``main(argv) -> int`` (imported only when it runs, so
``sg-stereo --help`` starts fast); ``scripts/*.py`` call the same functions, so ``python scripts/X.py ...``
and ``sg-stereo X ...`` behave identically. Argument errors of every sub-command are one line
``error: ...`` on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.metadata
import os
import platform
import sys
from typing import NamedTuple, NoReturn, Optional, Sequence

EXIT_USAGE = 2

class Command(NamedTuple):
    target: str  # "module:function" of its main(argv) -> int
    summary: str  # the line of `sg-stereo --help`


COMMANDS: dict[str, Command] = {name: Command(target, summary) for name, target, summary in (
    ("train", "sg_stereo.training.cli:main", "train a model (SG loss, any backbone; also under `accelerate launch`)"),
    ("predict", "sg_stereo.inference.cli:main", "predict disparity maps of one pair or two folders of pairs"),
    ("evaluate", "sg_stereo.evaluation:main", "score a model on SceneFlow, KITTI, Middlebury, synthetic or your folders"),
    ("export", "sg_stereo.export:main", "export a model to ONNX"),
    ("convert", "sg_stereo.convert:main", "convert an official checkpoint into a save_pretrained directory"),
    ("make-synthetic", "sg_stereo.data.synthetic:main", "write a synthetic SceneFlow-layout dataset"),
    ("env", "sg_stereo.cli:env_main", "print versions, threads, CPU (fast bf16?) and CUDA, for bug reports"),
)}


# ============================================================================================
# One-line argument errors
# ============================================================================================
def fail(error: object) -> int:
    """Print ``error: MESSAGE`` (one line) on stderr and return the exit status of a usage error."""
    print("error: " + " ".join(str(error).split()), file=sys.stderr)
    sys.stderr.flush()
    return EXIT_USAGE


def usage_error(message: object) -> NoReturn:
    """:func:`fail` and exit with status 2."""
    raise SystemExit(fail(message))


class ArgumentParser(argparse.ArgumentParser):
    """``argparse`` whose errors are one ``error: ...`` line (no usage block) and exit status 2."""

    def error(self, message: str) -> NoReturn:  # argparse would print the usage and the message
        usage_error(f"{message} (see --help)")


def one_line_errors(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Make an existing parser (e.g. an ``HfArgumentParser``) report errors as :class:`ArgumentParser` does."""
    parser.error = lambda message: usage_error(f"{message} (see --help)")  # type: ignore[method-assign]
    return parser


# ============================================================================================
# sg-stereo env
# ============================================================================================
def _version(dist: str) -> Optional[str]:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return None


def _cpu_info() -> tuple[str, set[str]]:
    """The CPU's model name and its feature flags (from ``/proc/cpuinfo`` where there is one)."""
    name, flags = "", set()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                key, _, value = line.partition(":")
                key = key.strip()
                if key == "model name" and not name:
                    name = value.strip()
                elif key in ("flags", "Features") and not flags:
                    flags = set(value.split())
    except OSError:
        pass
    return name or platform.processor() or platform.machine() or "unknown", flags


def environment() -> dict[str, object]:
    """What ``sg-stereo env`` prints, as a dict."""
    import torch

    versions = {label: _version(dist) for label, dist in (
        ("sg_stereo", "sg-stereo"), ("torch", "torch"), ("transformers", "transformers"), ("accelerate", "accelerate"),
        ("datasets", "datasets"), ("numpy", "numpy"), ("opencv", "opencv-python-headless"), ("onnx", "onnx"),
        ("onnxruntime", "onnxruntime"), ("gradio", "gradio"))}
    if versions["opencv"] is None:
        try:
            import cv2

            versions["opencv"] = cv2.__version__
        except ImportError:
            pass
    name, flags = _cpu_info()
    bf16_flags = sorted(flags & {"avx512_bf16", "amx_bf16"})
    try:
        capability = torch.backends.cpu.get_cpu_capability()
    except AttributeError:
        capability = "unknown"
    cuda = torch.cuda.is_available()
    return {
        "versions": {k: v for k, v in versions.items() if v is not None or k not in ("onnx", "onnxruntime", "gradio")},
        "python": platform.python_version(),
        "platform": platform.platform(),
        "cpu": name,
        "cpu_cores": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
        "cpu_capability": capability,
        "bf16_cpu_flags": bf16_flags,
        "fast_bf16_cpu": bool(bf16_flags) or "AMX" in str(capability).upper(),
        "mkldnn": torch.backends.mkldnn.is_available(),
        "cuda_available": cuda,
        "cuda_devices": [torch.cuda.get_device_name(i) for i in range(torch.cuda.device_count())] if cuda else [],
        "cuda_version": torch.version.cuda,
    }


def format_environment(env: dict) -> str:
    lines = [f"{k:<16}{v if v is not None else 'not installed'}" for k, v in env["versions"].items()]
    fast = env["fast_bf16_cpu"]
    lines += [
        f"{'python':<16}{env['python']} ({env['platform']})",
        f"{'cpu':<16}{env['cpu']} ({env['cpu_cores']} logical cores)",
        f"{'torch threads':<16}{env['torch_threads']}",
        f"{'cpu capability':<16}{env['cpu_capability']} (mkldnn {'on' if env['mkldnn'] else 'off'})",
        f"{'bf16 on cpu':<16}" + (f"fast (native: {', '.join(env['bf16_cpu_flags']) or env['cpu_capability']})" if fast else
                                  "slow (no avx512_bf16 / amx_bf16: emulated, about 20x slower than float32; use float32)"),
        f"{'cuda':<16}" + (f"available: {', '.join(env['cuda_devices'])} (CUDA {env['cuda_version']})"
                           if env["cuda_available"] else "not available"),
    ]
    return "\n".join(lines)


def env_main(argv: Optional[Sequence[str]] = None) -> int:
    """``sg-stereo env [--json]``."""
    parser = ArgumentParser(prog=_prog("env"), description=COMMANDS["env"].summary)
    parser.add_argument("--json", action="store_true", help="print a JSON object instead of a table")
    args = parser.parse_args(argv)
    env = environment()
    if args.json:
        import json

        print(json.dumps(env, indent=2))
    else:
        print(format_environment(env))
    return 0


# ============================================================================================
# The dispatcher
# ============================================================================================
def _prog(command: str) -> str:
    return f"sg-stereo {command}" if os.path.basename(sys.argv[0]).startswith("sg-stereo") else os.path.basename(sys.argv[0])


def command_main(command: str):
    """The ``main(argv) -> int`` function of a sub-command (imported now)."""
    module, _, function = COMMANDS[command].target.partition(":")
    return getattr(importlib.import_module(module), function)


def _help() -> str:
    width = max(map(len, COMMANDS))
    rows = "\n".join(f"  {name:<{width}}  {description}" for name, (_, description) in COMMANDS.items())
    return (f"usage: sg-stereo COMMAND [ARGS ...]\n\nDeep stereo matching with Sampling-Gaussian supervision "
            f"(sg_stereo {_version('sg-stereo') or ''}).\n\ncommands:\n{rows}\n\n"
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
        print(f"sg-stereo {_version('sg-stereo')}")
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


if __name__ == "__main__":
    raise SystemExit(main())
