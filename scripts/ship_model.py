"""Make a trained run the shipped default model: copy its model directory into ``pretrained/<name>/`` and
add the Middlebury Motorcycle comparison to its model card.

    python benchmarks/middlebury_motorcycle.py --model outputs/sg-stereo-synthetic --bf16 --json motorcycle.json
    python scripts/ship_model.py outputs/sg-stereo-synthetic --motorcycle-json motorcycle.json

Copied: ``config.json``, ``model.safetensors``, ``README.md`` (the card ``scripts/train.py`` wrote),
``training_config.json`` and ``eval_results.json`` -- no checkpoints or logs. The card gains a section with
the benchmark's table (ours, bf16 if measured, and OpenCV SGBM on the same pair) and the held-out curve
of the run. The directory must stay under 30 MB (checked).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from sg_stereo.pretrained import DEFAULT_MODEL_NAME  # noqa: E402

FILES = ("config.json", "model.safetensors", "README.md", "training_config.json", "eval_results.json")
LIMIT_BYTES = 30 * 2**20


def training_section(run: Path, command: str) -> str:
    results = json.loads((run / "eval_results.json").read_text())
    records = [json.loads(line) for line in (run / "logs" / "train_log.jsonl").read_text().splitlines() if line.strip()]
    ends = [r for r in records if r.get("event") == "end"]
    wall = ends[-1]["wall_seconds"] if ends else None
    m, m0 = results["metrics"], results.get("initial_metrics") or {}
    constant = ((results.get("constant_prediction") or {}).get("all")) or {}
    lines = ["## How this model was made", "", f"    {command}", "",
             f"{results['step']} optimiser steps, {results.get('train_seconds', 0) / 60:.1f} min of training"
             + (f", {wall / 60:.1f} min wall time in all (set generation and evaluations included)" if wall else "")
             + " on 2 CPU cores.", "",
             "| held-out synthetic pairs | EPE (px) | D1 (%) | bad-3 (%) |", "|---|---|---|---|"]
    if m0:
        lines.append(f"| before training | {m0['epe']:.3f} | {m0['d1']:.2f} | {m0['bad3']:.2f} |")
    lines.append(f"| this model | {m['epe']:.3f} | {m['d1']:.2f} | {m['bad3']:.2f} |")
    if constant:
        lines.append(f"| a constant prediction ({constant['value']:.2f} px, the training median) | {constant['epe']:.3f} | "
                     f"{constant['d1']:.2f} | {constant['bad3']:.2f} |")
    return "\n".join(lines + [""])


def motorcycle_section(report: dict) -> str:
    rows = ["| method | EPE (px) | bad-1 (%) | bad-2 (%) | bad-3 (%) | D1 (%) | time (s) |", "|---|---|---|---|---|---|---|"]
    for name, r in report["methods"].items():
        label = {"ours": "this model (float32)", "ours-bf16": "this model (bfloat16)", "sgbm": "OpenCV SGBM (3-way)"}.get(name, name)
        rows.append(f"| {label} | {r['epe']:.2f} | {r['bad1']:.2f} | {r['bad2']:.2f} | {r['bad3']:.2f} | {r['d1']:.2f} | {r['time_s']:.2f} |")
    h, w = report["size"]
    text = [
        "## Middlebury Motorcycle against SGBM",
        "",
        f"`python benchmarks/middlebury_motorcycle.py --bf16` on scikit-image's copy of the Middlebury 2014 Motorcycle pair "
        f"({w}x{h}, all {report['valid_pixels']} pixels with ground truth, {report['threads']} CPU threads, "
        f"{report['device']}). The model never saw a real image; SGBM's parameters were tuned on this pair.",
        "",
        *rows,
        "",
    ]
    bf16 = report["methods"].get("ours-bf16")
    if bf16:
        text += [f"bfloat16 moves the disparities by {bf16['mean_abs_diff_to_fp32']:.3f} px on average "
                 f"(max {bf16['max_abs_diff_to_fp32']:.2f} px) against float32; native bf16 on this CPU: {bf16['native_bf16']}.", ""]
    return "\n".join(text)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run", type=Path, help="the output_dir of a scripts/train.py run")
    p.add_argument("--motorcycle-json", type=Path, required=True, help="benchmarks/middlebury_motorcycle.py --json output")
    p.add_argument("--command", default="python scripts/train.py --config configs/cpu_recipe_gwcnet-g.yaml",
                   help="the training command quoted in the card")
    p.add_argument("--name", default=DEFAULT_MODEL_NAME, help=f"directory name under pretrained/ (default {DEFAULT_MODEL_NAME})")
    p.add_argument("--dest", type=Path, default=REPO / "pretrained")
    args = p.parse_args(argv)
    missing = [f for f in FILES + ("logs/train_log.jsonl",) if not (args.run / f).is_file()]
    if missing:
        print(f"error: {args.run} lacks {', '.join(missing)} (not a finished scripts/train.py run)", file=sys.stderr)
        return 2
    report = json.loads(args.motorcycle_json.read_text())
    out = args.dest / args.name
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    for f in FILES:
        shutil.copy2(args.run / f, out / f)
    card = (out / "README.md").read_text()
    (out / "README.md").write_text(card.rstrip() + "\n\n" + training_section(args.run, args.command) + "\n"
                                   + motorcycle_section(report))
    (out / "motorcycle.json").write_text(json.dumps(report, indent=2) + "\n")
    size = sum(f.stat().st_size for f in out.iterdir())
    if size > LIMIT_BYTES:
        print(f"error: {out} holds {size / 2**20:.1f} MB, over the 30 MB limit", file=sys.stderr)
        return 1
    print(f"wrote {out} ({size / 2**20:.1f} MB)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
