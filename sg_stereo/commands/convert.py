"""``sg-stereo convert`` / ``scripts/convert_official.py``: an official checkpoint into a ``save_pretrained``
directory (:func:`sg_stereo.convert.from_official`)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Sequence

from ..backbone_specs import known_backbone_names
from .base import ArgumentParser, UsageError, command, prog

CLI_DOC = """Convert an official checkpoint (PSMNet .tar, GwcNet/MSNet .ckpt, IGEV .pth) into a save_pretrained directory.

    sg-stereo convert CKPT OUT_DIR --backbone NAME [--d-ext 0 --interpolation trilinear ...]

The file is read with ``torch.load(weights_only=True)``; ``module.`` / ``model.`` prefixes and
``state_dict`` / ``model`` wrappers are handled. The output holds ``model.safetensors``, ``config.json``
and a model card (``README.md``).
"""


@command
def main(argv: Sequence[str] | None = None) -> int:
    """``sg-stereo convert`` / ``scripts/convert_official.py``: 0 on success, 2 (one ``error:`` line) on a bad
    argument or a checkpoint that cannot be read or does not fit the network."""
    summary, epilog = CLI_DOC.split("\n\n", 1)
    parser = ArgumentParser(prog=prog("convert"), description=summary, epilog=epilog,
                            formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("checkpoint", help="official checkpoint file")
    parser.add_argument("output_dir", help="directory to write (save_pretrained layout)")
    parser.add_argument("--backbone", required=True, choices=known_backbone_names())
    parser.add_argument("--max-disp", type=int, default=192)
    parser.add_argument("--d-ext", type=int, default=0, help="range extension (0 = the official network)")
    parser.add_argument("--interpolation", default="trilinear", choices=("bilinear", "trilinear"))
    parser.add_argument("--loss", default="smooth_l1")
    parser.add_argument("--valid-iters", type=int, default=32, help="IGEV GRU iterations at inference")
    args = parser.parse_args(argv)
    out = Path(args.output_dir)
    if out.exists() and not out.is_dir():
        parser.error(f"OUT_DIR {out} exists and is not a folder")

    from ..convert import from_official
    from ..model_card import render_model_card
    from ..modeling_sg import count_parameters

    extra = {"valid_iters": args.valid_iters} if args.backbone == "igev" else {}
    try:
        model = from_official(args.backbone, args.checkpoint, max_disp=args.max_disp, d_ext=args.d_ext,
                              interpolation=args.interpolation, loss=args.loss, **extra)
    except (OSError, ValueError) as error:  # a missing or unreadable file, a checkpoint of another network
        raise UsageError(error) from None
    model.save_pretrained(out)
    render_model_card(
        model.config,
        model_name=out.name,
        num_parameters=count_parameters(model),
        inference_parameters=count_parameters(model, inference_only=True),
        summary=f"The official {args.backbone} network, converted from `{Path(args.checkpoint).name}` with "
        "`sg-stereo convert` (weights unchanged; no metrics measured here).",
    ).save(out / "README.md")
    print(f"wrote {out} ({args.backbone}, {count_parameters(model):,} parameters)")
    return 0
