"""Learning curves of training runs: held-out EPE against wall time (and against steps), one line per run.

    python benchmarks/learning_curves.py outputs/run-a:"GwcNet-g SG" outputs/run-b:"MSNet2D SG" \
        --png docs/learning_curves.png --json docs/learning_curves.json

Each run is an ``output_dir`` of ``scripts/train.py`` trained with ``--eval-every N``: its
``logs/train_log.jsonl`` holds an ``eval_*`` event per evaluation. The wall time of a point is the time
since the run's start event, evaluations included (what a user waits); a resumed run's time while it was
stopped (from its last record to the next start event) is left out. Printed: a Markdown table per run (step, wall minutes, EPE, D1, bad-3) and, when
given, the best constant prediction's EPE on the same held-out set (``--constant``) as a dashed line.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Optional, Sequence


def read_curve(run_dir: Path) -> dict:
    """The evaluations of one run: ``{"steps", "wall_s", "epe", "d1", "bad3"}`` lists, in order."""
    log = run_dir / "logs" / "train_log.jsonl"
    if not log.is_file():
        raise FileNotFoundError(f"{run_dir}: no logs/train_log.jsonl (not a scripts/train.py output folder)")
    records = [json.loads(line) for line in log.read_text().splitlines() if line.strip()]
    starts = [r for r in records if r.get("event") == "start"]
    if not starts:
        raise ValueError(f"{log}: no start event")
    t0 = starts[0]["time"]  # a resumed run counts from its first start, without the time it was stopped
    curve = {"steps": [], "wall_s": [], "epe": [], "d1": [], "bad3": []}
    stopped, previous = 0.0, t0
    for r in records:
        if r.get("event") == "start" and r is not starts[0]:
            stopped += float(r["time"]) - previous  # from the last record before the stop to the resumption
        previous = float(r.get("time", previous))
        if str(r.get("event", "")).startswith("eval_") and "eval/epe" in r:
            curve["steps"].append(int(r["step"]))
            curve["wall_s"].append(round(float(r["time"]) - t0 - stopped, 1))
            curve["epe"].append(float(r["eval/epe"]))
            curve["d1"].append(float(r.get("eval/d1", float("nan"))))
            curve["bad3"].append(float(r.get("eval/bad3", float("nan"))))
    constants = [r for r in records if r.get("event") == "constant_prediction" and "eval/epe" in r]
    curve["constant_epe"] = float(constants[-1]["eval/epe"]) if constants else None
    if not curve["steps"]:
        raise ValueError(f"{log}: no evaluation events (train with --eval-every N)")
    return curve


def plot(curves: dict[str, dict], png: Path, constant: Optional[float] = None, title: str = "",
         constant_label: str = "a constant prediction") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4), dpi=110)
    for label, c in curves.items():
        axes[0].plot([t / 60 for t in c["wall_s"]], c["epe"], marker="o", ms=3, label=label)
        axes[1].plot(c["steps"], c["epe"], marker="o", ms=3, label=label)
    for ax, xlabel in zip(axes, ("wall time on 2 CPU cores (min)", "optimiser steps")):
        if constant is not None:
            ax.axhline(constant, ls="--", c="gray", lw=1, label=f"{constant_label} ({constant:.2f} px)")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("held-out EPE (px)")
        ax.set_yscale("log")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png)
    plt.close(fig)


def markdown(curves: dict[str, dict]) -> str:
    lines = []
    for label, c in curves.items():
        lines += [f"**{label}**", "", "| step | wall (min) | EPE (px) | D1 (%) | bad-3 (%) |", "|---|---|---|---|---|"]
        for s, t, e, d, b in zip(c["steps"], c["wall_s"], c["epe"], c["d1"], c["bad3"]):
            lines.append(f"| {s} | {t / 60:.1f} | {e:.3f} | {d:.2f} | {b:.2f} |")
        lines.append("")
    return "\n".join(lines)


def main(argv: Optional[Sequence[str]] = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("runs", nargs="+", help="output_dir[:label] of scripts/train.py runs")
    p.add_argument("--png", type=Path, default=None, help="write the plot here")
    p.add_argument("--json", type=Path, default=None, help="write the curves here")
    p.add_argument("--constant", type=float, default=None, help="the best constant prediction's held-out EPE")
    p.add_argument("--title", default="")
    p.add_argument("--constant-label", default="a constant prediction", help="legend of the --constant line")
    args = p.parse_args(argv)
    curves = {}
    for spec in args.runs:
        path, _, label = spec.partition(":")
        try:
            curves[label or Path(path).name] = read_curve(Path(path))
        except (FileNotFoundError, ValueError) as error:
            print(f"error: {error}", file=sys.stderr)
            return 2
    if args.constant is None:  # the runs' own constant-prediction scores (written at the end of a run)
        logged = [c["constant_epe"] for c in curves.values() if c.get("constant_epe") is not None]
        args.constant = logged[0] if logged else None
    print(markdown(curves))
    if args.png:
        plot(curves, args.png, args.constant, args.title, args.constant_label)
        print(f"wrote {args.png}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"constant_epe": args.constant, "runs": curves}, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
