#!/usr/bin/env python
"""Average the weights of models fine-tuned from one start (a "model soup"): every floating-point parameter and
buffer is the weighted mean of the models', integer buffers (BatchNorm's step counts) are the first model's.

    python scripts/average_models.py outputs/soup outputs/run15_s13 outputs/run15_s14 outputs/run16_s13
    python scripts/average_models.py outputs/mid pretrained/sg-stereo-synthetic outputs/soup --weights 1 1

The output folder is a ``save_pretrained`` model directory (the first model's ``config.json``, the averaged
``model.safetensors``) plus ``average.json``, which names the models and their normalised weights. The models must
share the first model's network: the same backbone, range, extension and upsampling, and every one of its weights
with the same shape. Weights the first model lacks (a guided refinement of another model) are left out, and named.
Exit status: 0 written; 2 a usage error (one ``error:`` line).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing

import torch  # noqa: E402
from safetensors.torch import load_file, save_file  # noqa: E402

#: Config fields that decide the network's weights: models that differ in one cannot be averaged.
NETWORK_FIELDS = ("backbone", "max_disp", "d_ext", "interpolation")


def average_state_dicts(states: list[dict[str, torch.Tensor]], weights: list[float]) -> tuple[dict[str, torch.Tensor], list[str]]:
    """The weighted mean of ``states`` over the first one's keys (``weights`` normalised to sum 1), in float64
    then cast back; returns it and the keys of the others that the first lacks. ``ValueError`` on a missing key
    or a shape that differs."""
    if len(states) != len(weights) or not states:
        raise ValueError(f"{len(states)} models and {len(weights)} weights")
    if any(not w >= 0 for w in weights) or sum(weights) <= 0:
        raise ValueError(f"weights must be >= 0 with a positive sum, got {weights}")
    total = float(sum(weights))
    share = [w / total for w in weights]
    first = states[0]
    dropped = sorted({k for s in states[1:] for k in s if k not in first})
    out = {}
    for key, value in first.items():
        for i, s in enumerate(states[1:], start=2):
            if key not in s:
                raise ValueError(f"model {i} has no weight {key!r}")
            if s[key].shape != value.shape:
                raise ValueError(f"weight {key!r}: shape {tuple(s[key].shape)} in model {i}, {tuple(value.shape)} in model 1")
        if value.is_floating_point():
            out[key] = sum(w * s[key].double() for w, s in zip(share, states)).to(value.dtype)
        else:
            out[key] = value.clone()
    return out, dropped


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("output", type=Path, help="the model directory to write (must not exist or be empty)")
    p.add_argument("models", type=Path, nargs="+", help="save_pretrained model directories (the first gives the config)")
    p.add_argument("--weights", type=float, nargs="+", default=None,
                   help="one weight per model (normalised to sum 1; default: equal weights)")
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    weights = args.weights if args.weights is not None else [1.0] * len(args.models)
    try:
        if len(weights) != len(args.models):
            raise ValueError(f"--weights has {len(weights)} values for {len(args.models)} models")
        configs = []
        for model in args.models:
            for name in ("config.json", "model.safetensors"):
                if not (model / name).is_file():
                    raise ValueError(f"{model} has no {name} (not a save_pretrained model directory)")
            configs.append(json.loads((model / "config.json").read_text()))
        for model, config in zip(args.models[1:], configs[1:]):
            for field in NETWORK_FIELDS:
                if config.get(field) != configs[0].get(field):
                    raise ValueError(f"{model}: {field} {config.get(field)!r}, the first model's is {configs[0].get(field)!r}")
        if args.output.exists() and any(args.output.iterdir()):
            raise ValueError(f"{args.output} is not empty")
        states = []
        for model in args.models:
            try:
                states.append(load_file(str(model / "model.safetensors")))
            except Exception as e:  # a truncated or foreign file
                raise ValueError(f"{model / 'model.safetensors'} does not read as safetensors: {e}") from e
        averaged, dropped = average_state_dicts(states, weights)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    args.output.mkdir(parents=True, exist_ok=True)
    save_file(averaged, str(args.output / "model.safetensors"), metadata={"format": "pt"})
    (args.output / "config.json").write_text((args.models[0] / "config.json").read_text())
    total = sum(weights)
    record = {"models": [str(m) for m in args.models], "weights": [w / total for w in weights],
              "left_out": sorted({k.split(".")[0] for k in dropped})}
    (args.output / "average.json").write_text(json.dumps(record, indent=2) + "\n")
    if dropped:
        print(f"left out {len(dropped)} weights the first model lacks (prefixes {record['left_out']})")
    print(f"wrote {args.output}: the weighted mean of {len(args.models)} models")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
