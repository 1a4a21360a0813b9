#!/usr/bin/env python
"""Score models on a recipe's synthetic held-out set, split by ground-truth range, on one common mask.

    python benchmarks/held_out_by_range.py --recipe configs/cpu_recipe-192_gwcnet-g.yaml \\
        --models pretrained/sg-stereo-synthetic outputs/sg-stereo-synthetic-192 --json held_out.json

The held-out split is the recipe's (``synthetic_test_pairs`` pairs, generated into the recipe's cache folder
if it is not there yet). Every model is scored on the same pixels: ground truth in ``(0, --mask-max)``
(192 by default, whatever the model's own range, so a 96 px model is charged for what it cannot reach),
and the pixels are split into ``low`` (gt < 10 px), ``high`` (the top ``--top-fraction`` of the set's
range ``[0, synthetic_max_disp]``, e.g. gt >= 171 px for 190 px and 10 %) and ``mid`` (the rest).
Checkpoints and settings are chosen on this set, never on a real pair.

``--test-pairs N`` scores N held-out pairs instead of the recipe's (held-out pair ``i`` is seeded by its index
alone, so the recipe's own pairs come first): with 16 pairs a mean EPE can rest on two of them. With several
models, the benchmark also prints on how many pairs each scores a lower EPE than the first model, and the
JSON holds every model's per-pair EPE. A second table splits the same pixels into those within 4 px of a
ground-truth depth edge and the rest (:class:`sg_stereo.scorers.EdgeScorer`): where a model's errors sit.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))


def score(model_dir: str, dataset, mask_max: float, range_max: float, top_fraction: float, threads: int,
          input_scale: float | str = 1.0) -> dict:
    import torch

    from sg_stereo import SGStereoModel, StereoPredictor
    from sg_stereo.evaluation import evaluate
    from sg_stereo.scorers import EdgeScorer, RangeScorer

    torch.set_num_threads(threads)
    model = SGStereoModel.from_pretrained(model_dir)
    ranges = RangeScorer(range_max, low=10.0, high_margin=top_fraction * range_max)
    result = evaluate(StereoPredictor(model, dtype=torch.float32, input_scale=input_scale), dataset, dataset_name="synthetic",
                      max_disp=mask_max, scorers=[ranges, EdgeScorer()], progress=True)
    return {"model": model_dir, "max_disp": model.config.max_disp, "input_scale": input_scale, "all": result["summary"]["all"],
            "by_range": result["by_range"]["all"], "by_edge": result["by_edge"]["all"],
            "by_edge_settings": result["by_edge_settings"], "seconds": result["seconds"],
            "per_pair_epe": [(image.get("all") or {}).get("epe") for image in result["per_image"]]}


def format_rows(rows: list[dict]) -> str:
    header = ("| model | range (px) | EPE | bad-2 % | bad-3 % | low EPE / bad-2 | mid EPE / bad-2 | high EPE / bad-2 |\n"
              "|---|---|---|---|---|---|---|---|")
    lines = [header]
    for r in rows:
        a, b = r["all"], r["by_range"]
        cells = [f"{b[k]['epe']:.2f} / {b[k]['bad2']:.1f}" if b[k]["pixels"] else "-" for k in ("low", "mid", "high")]
        lines.append(f"| {r['model']} | {r['max_disp']} | {a['epe']:.3f} | {a['bad2']:.2f} | {a['bad3']:.2f} | "
                     + " | ".join(cells) + " |")
    return "\n".join(lines)


def format_edge_rows(rows: list[dict]) -> str:
    """The same pixels split by their distance to a ground-truth depth edge (:class:`sg_stereo.scorers.EdgeScorer`)."""
    settings = rows[0]["by_edge_settings"]
    lines = [f"near a depth edge (within {settings['radius']} px of a jump > {settings['jump']:g} px or an occlusion) "
             "and away from it:",
             "| model | edge share % | edge EPE / bad-2 / bad-3 | interior EPE / bad-2 / bad-3 |", "|---|---|---|---|"]

    def cell(x: dict) -> str:
        return f"{x['epe']:.2f} / {x['bad2']:.1f} / {x['bad3']:.1f}" if x["pixels"] else "-"

    for r in rows:
        e, i = r["by_edge"]["edge"], r["by_edge"]["interior"]
        share = "-" if e["share"] is None else f"{e['share']:.1f}"
        lines.append(f"| {r['model']} | {share} | {cell(e)} | {cell(i)} |")
    return "\n".join(lines)


def format_pair_wins(rows: list[dict]) -> str:
    """Against the first model, how many pairs each other model scores a lower EPE on, and the largest per-pair
    EPE change either way: a set's mean EPE can rest on one or two pairs."""
    first = rows[0]["per_pair_epe"]
    lines = [f"per pair, against {rows[0]['model']} (EPE, px):"]
    for r in rows[1:]:
        diff = [b - a for a, b in zip(first, r["per_pair_epe"]) if a is not None and b is not None]
        if not diff:
            lines.append(f"  {r['model']}: no pair with ground truth in both")
            continue
        lines.append(f"  {r['model']}: lower on {sum(d < 0 for d in diff)} of {len(diff)} pairs; "
                     f"largest gain {-min(diff):.2f}, largest loss {max(diff):.2f}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--recipe", required=True, type=Path, help="training recipe (YAML) whose held-out split is scored")
    p.add_argument("--models", required=True, nargs="+", help="save_pretrained directories")
    p.add_argument("--mask-max", type=float, default=192.0, help="score pixels with 0 < gt < MASK_MAX (default 192)")
    p.add_argument("--top-fraction", type=float, default=0.1, help="the 'high' bin: the top share of the set's range")
    p.add_argument("--train-pairs", type=int, default=None,
                   help="generate the set with this many training pairs instead of the recipe's (the held-out pairs do "
                        "not depend on it: a quick way to the held-out split of a recipe whose set is not on disk)")
    p.add_argument("--test-pairs", type=int, default=None,
                   help="score this many held-out pairs instead of the recipe's synthetic_test_pairs (generated once "
                        "into their own cache folder; pair i is the same in every size, so the recipe's pairs come first; "
                        "without --train-pairs, the set is generated with 1 training pair, which this benchmark never reads)")
    p.add_argument("--input-scale", default="1",
                   help="run every model with StereoPredictor(input_scale=S): a number, or 'auto' (default 1: the images "
                        "as they are)")
    p.add_argument("--max-pairs", type=int, default=None, help="only the first N held-out pairs (a quick check)")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--json", type=Path, default=None, help="write the rows here")
    args = p.parse_args(argv)
    if not args.recipe.is_file():
        p.error(f"no recipe {args.recipe}")
    for m in args.models:
        if not (Path(m) / "config.json").is_file():
            p.error(f"{m} is not a save_pretrained directory (no config.json)")
    if not 0 < args.top_fraction < 1:
        p.error(f"--top-fraction must lie in (0, 1), got {args.top_fraction}")
    from sg_stereo.inference.predictor import format_input_scale, parse_input_scale

    try:
        args.input_scale = parse_input_scale(args.input_scale)
    except ValueError as e:
        p.error(f"--input-scale: {e}")

    from sg_stereo.training.held_out import recipe_held_out_set

    if args.test_pairs is not None and args.train_pairs is None:
        args.train_pairs = 1  # the training split is never read here: do not generate the recipe's thousand pairs

    try:
        cfg, root, dataset = recipe_held_out_set(args.recipe, args.train_pairs, max_disp=args.mask_max,
                                                 test_pairs=args.test_pairs)
    except ValueError as error:
        p.error(str(error))
    if args.max_pairs is not None:
        dataset = [dataset[i] for i in range(min(args.max_pairs, len(dataset)))]
    range_max = float(cfg.synthetic_max_disp)
    rows = [score(m, dataset, args.mask_max, range_max, args.top_fraction, args.threads, args.input_scale)
            for m in args.models]
    high = range_max * (1 - args.top_fraction)
    print(f"{len(dataset)} held-out pairs of {args.recipe} ({root}), pixels 0 < gt < {args.mask_max:g}; "
          f"low: gt < 10 px, high: gt >= {high:g} px (top {args.top_fraction:.0%} of 0-{range_max:g}), float32, "
          f"{args.threads} threads" + (f", input scale {format_input_scale(args.input_scale)}" if args.input_scale != 1 else ""))
    print(format_rows(rows))
    print(format_edge_rows(rows))
    if len(rows) > 1:
        print(format_pair_wins(rows))
    if args.json:
        args.json.write_text(json.dumps({"recipe": str(args.recipe), "train_pairs": args.train_pairs,
                                         "test_pairs": args.test_pairs, "pairs": len(dataset),
                                         "mask_max": args.mask_max, "high_from": high, "rows": rows}, indent=2))


if __name__ == "__main__":
    main()
