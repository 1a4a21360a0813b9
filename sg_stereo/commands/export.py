"""``sg-stereo export MODEL_DIR OUT.onnx --height H --width W [--dynamic]``: :func:`sg_stereo.export.to_onnx`
with its ONNX Runtime check. Exit status: 0 exported and within ``--tolerance``; 1 the export or its check
failed (one ``error:`` line naming the node and the size); 2 an argument error (one ``error:`` line)."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Sequence

from .base import ArgumentParser, UsageError, command, prog

#: The exit status of a failed export or a failed ONNX Runtime check.
EXIT_CHECK_FAILED = 1


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    from ..export import DEFAULT_OPSET

    p = ArgumentParser(prog=prog("export"), description="Export a save_pretrained model directory to ONNX and check "
                       "it against ONNX Runtime on the CPU (max |ORT - PyTorch| in px is printed).",
                       epilog="Exit status: 0 exported and within --tolerance; 1 the export failed or its check failed "
                              "or exceeded --tolerance; 2 an argument error. Every failure is one error: line.")
    p.add_argument("model", help="a save_pretrained directory (or Hub id) of an SGStereoModel")
    p.add_argument("output", help="the .onnx file to write")
    p.add_argument("--height", type=int, required=True, help="(padded) input height, a multiple of the input multiple")
    p.add_argument("--width", type=int, required=True, help="(padded) input width, a multiple of the input multiple")
    p.add_argument("--dynamic", action="store_true", help="dynamic height and width (the batch is always dynamic)")
    p.add_argument("--opset", type=int, default=DEFAULT_OPSET, help=f"ONNX opset (default {DEFAULT_OPSET}, at least 16)")
    p.add_argument("--no-check", action="store_true", help="skip the ONNX Runtime check")
    p.add_argument("--tolerance", type=float, default=1e-3, help="largest accepted max |ORT - PyTorch| in px (default 1e-3)")
    args = p.parse_args(argv)
    if args.opset < 16:
        p.error(f"--opset must be at least 16 (grid_sample), got {args.opset}")
    if not (math.isfinite(args.tolerance) and args.tolerance > 0):
        p.error(f"--tolerance must be a positive number, got {args.tolerance:g}")
    return args


def _check_paths(args: argparse.Namespace) -> None:
    from ..pretrained import looks_like_hub_id

    for module in ("onnx",) + (() if args.no_check else ("onnxruntime",)):
        try:
            __import__(module)
        except ImportError:
            raise UsageError(f"export needs the {module} package: pip install 'sg-stereo[onnx]'") from None
    model_path = Path(args.model)
    if model_path.is_dir() and not (model_path / "config.json").is_file():
        raise UsageError(f"{args.model}: not a save_pretrained directory (it has no config.json)")
    if not model_path.is_dir() and not looks_like_hub_id(args.model):
        raise UsageError(f"{args.model}: not a save_pretrained directory")
    if Path(args.output).is_dir():
        raise UsageError(f"{args.output}: is a folder, expected a .onnx file name")


def _load(args: argparse.Namespace, what: str, loader):
    try:
        return loader(args.model)
    except Exception as exc:  # noqa: BLE001  (one line for a broken or missing model)
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise UsageError(f"{args.model}: cannot load the {what}: {reason}") from None


def run(args: argparse.Namespace) -> int:
    from types import SimpleNamespace

    from ..configuration_sg import SGConfig
    from ..export import ExportError, _check_size, min_dynamic_width, to_onnx
    from ..modeling_sg import SGStereoModel

    _check_paths(args)
    facts = SimpleNamespace(config=_load(args, "config", SGConfig.from_pretrained))  # sizes before the weights load
    try:
        _check_size(facts, args.height, args.width)
        if args.dynamic and args.width < min_dynamic_width(facts):
            raise ValueError(f"a dynamic {facts.config.backbone} export needs --width >= {min_dynamic_width(facts)}, "
                             f"got {args.width}")
    except ValueError as exc:
        raise UsageError(f"--height/--width: {exc}") from None
    model = _load(args, "model", SGStereoModel.from_pretrained)
    out = Path(args.output)
    try:
        check = to_onnx(model, out, args.height, args.width, dynamic=args.dynamic, opset=args.opset,
                        check=not args.no_check)
    except ExportError as error:
        print(f"error: {error}", file=sys.stderr)
        return EXIT_CHECK_FAILED
    kind = "dynamic H x W" if args.dynamic else f"fixed {args.height}x{args.width}"
    print(f"wrote {out} ({model.config.backbone}, {kind}, dynamic batch, opset {args.opset})")
    if check is None:
        return 0
    print("ONNX Runtime (CPU) check:")
    for line in check.lines():
        print(line)
    worst = max(check.max_disparity_diff, check.max_uncertainty_diff)
    if not worst <= args.tolerance:
        print(f"error: max |ORT - PyTorch| {worst:.3g} px exceeds --tolerance {args.tolerance:g}", file=sys.stderr)
        return EXIT_CHECK_FAILED
    return 0


@command
def main(argv: Sequence[str] | None = None) -> int:
    """``sg-stereo export``: returns the exit status."""
    return run(parse_args(argv))
