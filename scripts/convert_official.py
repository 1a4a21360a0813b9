#!/usr/bin/env python
"""Convert an official checkpoint (PSMNet .tar, GwcNet/MSNet .ckpt, IGEV .pth) into a save_pretrained directory.

    python scripts/convert_official.py CKPT OUT_DIR --backbone NAME [--d-ext 0 --interpolation trilinear ...]

The file is read with ``torch.load(weights_only=True)``; ``module.`` / ``model.`` prefixes and
``state_dict`` / ``model`` wrappers are handled. The output holds ``model.safetensors``, ``config.json``
and a model card (``README.md``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sg_stereo.backbones import backbone_names  # noqa: E402
from sg_stereo.convert import from_official  # noqa: E402
from sg_stereo.model_card import render_model_card  # noqa: E402
from sg_stereo.modeling_sg import count_parameters  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("checkpoint", help="official checkpoint file")
    parser.add_argument("output_dir", help="directory to write (save_pretrained layout)")
    parser.add_argument("--backbone", required=True, choices=backbone_names())
    parser.add_argument("--max-disp", type=int, default=192)
    parser.add_argument("--d-ext", type=int, default=0, help="range extension (0 = the official network)")
    parser.add_argument("--interpolation", default="trilinear", choices=("bilinear", "trilinear"))
    parser.add_argument("--loss", default="smooth_l1")
    parser.add_argument("--valid-iters", type=int, default=32, help="IGEV GRU iterations at inference")
    args = parser.parse_args(argv)

    extra = {"valid_iters": args.valid_iters} if args.backbone == "igev" else {}
    model = from_official(args.backbone, args.checkpoint, max_disp=args.max_disp, d_ext=args.d_ext,
                          interpolation=args.interpolation, loss=args.loss, **extra)
    out = Path(args.output_dir)
    model.save_pretrained(out)
    render_model_card(
        model.config,
        model_name=out.name,
        num_parameters=count_parameters(model),
        inference_parameters=count_parameters(model, inference_only=True),
        summary=f"The official {args.backbone} network, converted from `{Path(args.checkpoint).name}` with "
        "`scripts/convert_official.py` (weights unchanged; no metrics measured here).",
    ).save(out / "README.md")
    n = count_parameters(model)
    print(f"wrote {out} ({args.backbone}, {n:,} parameters)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
