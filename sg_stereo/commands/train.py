"""``sg-stereo train`` / ``[accelerate launch] scripts/train.py [--config FILE.yaml] [--flag value ...]``: parse
the command line into a :class:`~sg_stereo.training.TrainingConfig` (:func:`config_from_args`), train, print the
result. A bad flag value, preset or dataset folder is one line ``error: ...`` on stderr and exit status 2."""

from __future__ import annotations

import argparse
import dataclasses
import sys
import typing
from typing import TYPE_CHECKING, Any, Optional, Sequence

from .base import UsageError, command, one_line_errors, prog

if TYPE_CHECKING:  # pragma: no cover
    from ..training.arguments import TrainingConfig


def _none_or(convert):
    def parse(text: str) -> Any:
        return None if text.lower() in ("none", "null") else convert(text)
    parse.__name__ = getattr(convert, "__name__", "value")  # argparse names the type in its error messages
    return parse


def build_arg_parser() -> argparse.ArgumentParser:
    """``transformers.HfArgumentParser((ModelArguments, DataArguments, TrainingArguments))`` plus
    ``--config FILE.yaml``; ``--help`` lists the three groups.

    Every flag defaults to "not given" (``argparse.SUPPRESS``) so that only the flags on the command line
    override the YAML; ``Optional`` fields accept ``none``, and every boolean has its ``--no-`` form."""
    from transformers import HfArgumentParser

    from ..training.arguments import GROUPS, MAIN_JOB_PRESET

    classes = [cls for _, cls in GROUPS]
    parser = HfArgumentParser(
        classes, prog=prog("train"), formatter_class=argparse.HelpFormatter,
        description="Train an SG stereo model (sg_stereo). With no arguments: SG-MSNet2D on a generated synthetic "
        f"SceneFlow-format set (the package defaults); the main job, `make train`, is --config {MAIN_JOB_PRESET}. "
        "Run it under `accelerate launch` for several processes/GPUs.")
    parser.add_argument("--config", default=argparse.SUPPRESS, help="YAML preset (keys = option names); flags override it")
    # older command lines: SGConfig fields as one JSON mapping (each is its own flag now)
    parser.add_argument("--model-kwargs", "--model_kwargs", dest="model_kwargs", default=argparse.SUPPRESS,
                        help=argparse.SUPPRESS)
    hints = {name: kind for cls in classes for name, kind in typing.get_type_hints(cls).items()}
    fields = {f.name: f for cls in classes for f in dataclasses.fields(cls)}
    groups = {g.title: g for g in parser._action_groups}
    for cls in classes:
        for f in dataclasses.fields(cls):
            if hints[f.name] is bool and f.default is False:  # HfArgumentParser only adds --no-X for True defaults
                groups[cls._argument_group_name].add_argument(
                    f"--no-{f.name.replace('_', '-')}", f"--no_{f.name}", dest=f.name, action="store_false",
                    help=f"the opposite of --{f.name.replace('_', '-')}")
    for action in parser._actions:
        f = fields.get(action.dest)
        if f is None:
            continue
        if typing.get_origin(hints[f.name]) is typing.Union and action.type is not None and action.nargs is None:
            action.type = _none_or(action.type)
        if not action.option_strings[0].startswith("--no"):
            default = f.default_factory() if f.default is dataclasses.MISSING else f.default
            action.help = f"{action.help} (default: {default})"
        action.default = argparse.SUPPRESS
    return one_line_errors(parser)


def config_from_args(argv: Optional[Sequence[str]] = None) -> "TrainingConfig":
    """Parse ``argv``: the ``--config`` YAML (if any), then the flags on top. No flags: the package defaults
    (SG-MSNet2D on generated synthetic data; the main job is ``--config`` :data:`sg_stereo.training.arguments.MAIN_JOB_PRESET`)."""
    from ..training.arguments import TrainingConfig

    args = vars(build_arg_parser().parse_args(argv))
    config_path = args.pop("config", None)
    if config_path:
        return TrainingConfig.from_yaml(config_path, **args)
    return TrainingConfig.from_dict(args, source="command line")


@command
def main(argv: Optional[Sequence[str]] = None) -> int:
    """``sg-stereo train`` / ``scripts/train.py`` (every process runs it under ``accelerate launch``)."""
    try:
        cfg = config_from_args(argv)
        cfg.validate()
    except (ValueError, OSError) as error:  # a bad value, an unknown option, an unreadable preset
        raise UsageError(error) from None
    from ..data.formats import StereoDataError
    from ..training import CorruptCheckpointError, train

    try:
        result = train(cfg)
    except (StereoDataError, FileNotFoundError, FileExistsError, CorruptCheckpointError) as error:
        # a dataset or init_from path, or no checkpoint to resume from that verifies
        raise UsageError(error) from None
    if result["is_main_process"]:
        def epe(m: Optional[dict]) -> str:
            return "n/a" if not m else f"{m['epe']:.3f} px (D1 {m['d1']:.2f} %, bad-3 {m['bad3']:.2f} %)"

        print(f"\nmodel written to {result['output_dir']} after {result['step']} steps "
              f"({result['wall_seconds']:.0f} s in all, {result['train_seconds']:.0f} s training"
              + (f", {result['stopped_seconds']:.0f} s stopped" if result.get("stopped_seconds", 0) >= 1 else "")
              + ")")
        print(f"held-out EPE before training: {epe(result['initial_metrics'])}")
        print(f"held-out EPE after training:  {epe(result['metrics'])}")
        constant = (result.get("constant_prediction") or {}).get("all")
        if constant:
            print(f"a constant prediction ({constant['value']:.2f} px, the training median): {epe(constant)}")
        sys.stdout.flush()
    return 0
