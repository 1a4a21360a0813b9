"""The paper's claims at an equal budget: SG against each backbone's own loss, and SG's ablations.

    python benchmarks/sg_ablation.py --out outputs/sg_ablation              # the full run (about 3 h, 2 cores)
    python benchmarks/sg_ablation.py --out outputs/sg_ablation --dry-run    # list the runs and their flags
    python benchmarks/sg_ablation.py --quick --out /tmp/sg_ablation         # tiny, for the test suite

Every run is ``scripts/train.py`` on the same generated synthetic set (the newest generator), with the
same steps, crops, batch, learning rate and seeds; only the loss settings differ. Variants:

* ``baseline``: the official soft-argmax smooth-L1 loss, trilinear upsampling, ``d_ext 0``;
* ``sg``: the paper's SG settings (L1 + cosine to the sampled Gaussian, sigma 0.5, lambda 0.5, bilinear,
  ``d_ext 16``) from the official initialisation;
* ``sg+head-init`` / ``baseline+head-init``: the same with the classifier weights scaled by 0.1 at
  initialisation (``--head-init-scale``, wide initial distributions instead of near one-hots);
* ``sg+warmup``: SG after a smooth-L1 warm-up of a third of the steps (``--warmup-loss``);
* the ablations, each one change to ``--ablation-base`` (default ``sg+head-init``): sigma 0.3 / 1.0,
  lambda 0 / 1.0, ``d_ext 0``, trilinear, the CE and Laplacian-CE losses, the unbiased target.

The SG-vs-baseline rows run on every ``--backbones`` entry with every ``--seeds`` seed; the ablations on
the first backbone with ``--ablation-seeds``. Runs are resumable: a finished run (its ``eval_results.json``
at the planned step) is never rerun, an interrupted one resumes from its newest checkpoint. Written to
``--out``: ``runs/<backbone>/<variant>/seed<k>/`` (the training output), ``results.json`` (every run's
final metrics and held-out curve), ``table.md`` (mean +- std over seeds of EPE, D1, bad-1 per backbone and
variant, and SG's EPE ratio to the baseline) and ``curves.png`` (held-out EPE against step, one line per
variant, the mean over seeds).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional, Sequence

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))

from learning_curves import read_curve  # noqa: E402

BASELINE = {"loss": "smooth_l1", "interpolation": "trilinear", "d_ext": 0}
SG = {"loss": "sg", "interpolation": "bilinear", "d_ext": 16, "sigma": 0.5, "sg_lambda": 0.5}
HEAD_INIT = {"head_init_scale": 0.1}

#: One change each, applied on top of the ablation base.
ABLATIONS = {
    "sigma 0.3": {"sigma": 0.3},
    "sigma 1.0": {"sigma": 1.0},
    "lambda 0": {"sg_lambda": 0.0},
    "lambda 1.0": {"sg_lambda": 1.0},
    "d_ext 0": {"d_ext": 0},
    "trilinear": {"interpolation": "trilinear"},
    "ce": {"loss": "ce"},
    "laplacian-ce": {"loss": "laplacian_ce"},
    "unbiased target": {"model_kwargs": {"sg_target": "unbiased"}},
}


@dataclass
class Budget:
    """What every run shares (the equal budget)."""

    steps: int = 300
    eval_every: int = 50
    pairs: int = 400
    test_pairs: int = 16
    size: tuple[int, int] = (96, 192)
    max_disp: int = 64
    crop: tuple[int, int] = (64, 128)
    batch: int = 4
    lr: float = 1e-3
    threads: Optional[int] = None
    extra: dict = field(default_factory=dict)

    def flags(self) -> dict:
        return {"dataset": "synthetic", "synthetic_pairs": self.pairs, "synthetic_test_pairs": self.test_pairs,
                "synthetic_size": list(self.size), "synthetic_max_disp": self.max_disp, "max_disp": self.max_disp,
                "crop_size": list(self.crop), "batch_size": self.batch, "lr": self.lr, "lr_schedule": "constant",
                "optimizer": "adamw", "weight_decay": 0.01, "max_steps": self.steps, "eval_every": self.eval_every,
                "checkpoint_every": self.eval_every, "checkpoints_total_limit": 1, "augment": "crop",
                **({"threads": self.threads} if self.threads else {}), **self.extra}


QUICK = Budget(steps=4, eval_every=2, pairs=6, test_pairs=2, size=(32, 64), max_disp=16, crop=(32, 64), batch=2,
               threads=1)


def variants(ablation_base: str, steps: int) -> tuple[dict[str, dict], dict[str, dict]]:
    """``(core, ablations)``: the flags of each named variant."""
    core = {
        "baseline": dict(BASELINE),
        "baseline+head-init": {**BASELINE, **HEAD_INIT},
        "sg": dict(SG),
        "sg+head-init": {**SG, **HEAD_INIT},
        "sg+warmup": {**SG, "warmup_loss": "smooth_l1", "warmup_loss_steps": max(1, steps // 3)},
    }
    if ablation_base not in core:
        raise ValueError(f"--ablation-base must be one of {list(core)}, got {ablation_base!r}")
    base = core[ablation_base]
    ablations = {}
    for name, change in ABLATIONS.items():
        flags = {**base, **change}
        if flags.get("loss") != "sg" and "sg_target" in json.dumps(change):
            continue
        ablations[f"{ablation_base}, {name}"] = flags
    return core, ablations


@dataclass
class Run:
    backbone: str
    variant: str
    seed: int
    flags: dict

    def out_dir(self, root: Path) -> Path:
        safe = self.variant.replace(", ", "__").replace(" ", "_").replace("+", "-")
        return root / "runs" / self.backbone / safe / f"seed{self.seed}"


def plan(backbones: Sequence[str], seeds: Sequence[int], ablation_seeds: Sequence[int], core_names: Sequence[str],
         ablation_names: Optional[Sequence[str]], ablation_base: str, budget: Budget) -> list[Run]:
    core, ablations = variants(ablation_base, budget.steps)
    unknown = [v for v in core_names if v not in core]
    if unknown:
        raise ValueError(f"unknown variant(s) {unknown}; choose from {list(core)}")
    runs = [Run(b, v, s, {**budget.flags(), **core[v], "backbone": b, "seed": s})
            for b in backbones for v in core_names for s in seeds]
    chosen = list(ablations) if ablation_names is None else [a for a in ablations if a.split(", ", 1)[1] in ablation_names]
    runs += [Run(backbones[0], a, s, {**budget.flags(), **ablations[a], "backbone": backbones[0], "seed": s})
             for a in chosen for s in ablation_seeds]
    return runs


def finished(run: Run, root: Path, steps: int) -> Optional[dict]:
    path = run.out_dir(root) / "eval_results.json"
    if not path.is_file():
        return None
    results = json.loads(path.read_text())
    return results if results.get("step") == steps and results.get("metrics") else None


def command(run: Run, root: Path) -> list[str]:
    cmd = [sys.executable, str(REPO / "scripts" / "train.py"), "--output-dir", str(run.out_dir(root)),
           "--resume", "latest", "--progress-bar", "false", "--synthetic-cache", str(root / "data")]
    for key, value in run.flags.items():
        flag = "--" + key.replace("_", "-")
        if isinstance(value, bool):
            cmd += [flag, "true" if value else "false"]
        elif isinstance(value, (list, tuple)):
            cmd += [flag, *map(str, value)]
        elif isinstance(value, dict):
            cmd += [flag, json.dumps(value)]
        else:
            cmd += [flag, str(value)]
    return cmd


def summarise(runs: list[Run], root: Path, steps: int) -> dict:
    groups: dict[tuple[str, str], list[dict]] = {}
    for run in runs:
        res = finished(run, root, steps)
        if res is None:
            continue
        curve = read_curve(run.out_dir(root))
        groups.setdefault((run.backbone, run.variant), []).append(
            {"seed": run.seed, "metrics": res["metrics"], "curve": curve, "train_seconds": res.get("train_seconds"),
             "constant_epe": ((res.get("constant_prediction") or {}).get("all") or {}).get("epe")})
    table = {}
    for (backbone, variant), items in groups.items():
        row = {"backbone": backbone, "variant": variant, "seeds": [i["seed"] for i in items]}
        for key in ("epe", "d1", "bad1"):
            values = [i["metrics"][key] for i in items]
            row[key] = {"mean": statistics.fmean(values), "std": statistics.stdev(values) if len(values) > 1 else 0.0,
                        "values": values}
        row["train_seconds"] = statistics.fmean([i["train_seconds"] or 0.0 for i in items])
        constants = [i["constant_epe"] for i in items if i["constant_epe"] is not None]
        row["constant_epe"] = constants[0] if constants else None
        table[f"{backbone} | {variant}"] = {**row, "runs": items}
    ratios = {}
    for backbone in {r.backbone for r in runs}:
        base = table.get(f"{backbone} | baseline")
        for variant in ("sg", "sg+head-init", "sg+warmup"):
            sg = table.get(f"{backbone} | {variant}")
            if base and sg:
                pairs = {i["seed"]: i["metrics"]["epe"] for i in base["runs"]}
                per_seed = [i["metrics"]["epe"] / pairs[i["seed"]] for i in sg["runs"] if i["seed"] in pairs]
                ratios[f"{backbone} | {variant} / baseline"] = {
                    "mean": statistics.fmean(per_seed) if per_seed else None,
                    "std": statistics.stdev(per_seed) if len(per_seed) > 1 else 0.0, "per_seed": per_seed}
    return {"table": table, "ratios": ratios}


def markdown(summary: dict, budget: Budget) -> str:
    lines = [f"Equal budget: {budget.steps} steps, crops {budget.crop[0]}x{budget.crop[1]}, batch {budget.batch}, "
             f"lr {budget.lr:g} (AdamW, constant), {budget.pairs} synthetic training pairs of {budget.size[0]}x{budget.size[1]} "
             f"(max disparity {budget.max_disp} px), {budget.test_pairs} held-out pairs.", "",
             "| backbone | variant | seeds | EPE (px) | D1 (%) | bad-1 (%) | train time (s) |", "|---|---|---|---|---|---|---|"]
    for row in summary["table"].values():
        cells = [row["backbone"], row["variant"], ",".join(map(str, row["seeds"]))]
        cells += [f"{row[k]['mean']:.3f} ± {row[k]['std']:.3f}" if k == "epe" else f"{row[k]['mean']:.2f} ± {row[k]['std']:.2f}"
                  for k in ("epe", "d1", "bad1")]
        cells.append(f"{row['train_seconds']:.0f}")
        lines.append("| " + " | ".join(cells) + " |")
    constants = {row["backbone"]: row["constant_epe"] for row in summary["table"].values() if row["constant_epe"]}
    if constants:
        lines += ["", "A constant prediction (the training median) scores " +
                  ", ".join(f"{b}: {e:.3f} px" for b, e in sorted(constants.items())) + " on the same held-out pairs."]
    if summary["ratios"]:
        lines += ["", "| EPE ratio (per seed, mean ± std) | value |", "|---|---|"]
        for name, r in summary["ratios"].items():
            if r["mean"] is not None:
                lines.append(f"| {name} | {r['mean']:.3f} ± {r['std']:.3f} |")
    return "\n".join(lines) + "\n"


def plot(summary: dict, png: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    backbones = sorted({row["backbone"] for row in summary["table"].values()})
    fig, axes = plt.subplots(1, len(backbones), figsize=(6.5 * len(backbones), 4.5), dpi=100, squeeze=False)
    for ax, backbone in zip(axes[0], backbones):
        for row in summary["table"].values():
            if row["backbone"] != backbone:
                continue
            curves = [i["curve"] for i in row["runs"]]
            steps = curves[0]["steps"]
            mean = [statistics.fmean(c["epe"][k] for c in curves if len(c["epe"]) > k) for k in range(len(steps))]
            ax.plot(steps, mean, marker="o", ms=2, lw=1.2, label=f"{row['variant']} ({len(curves)} seed{'s' * (len(curves) > 1)})")
        ax.set_title(backbone)
        ax.set_xlabel("optimiser steps")
        ax.set_ylabel("held-out EPE (px)")
        ax.set_yscale("log")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png)
    plt.close(fig)


def main(argv: Optional[Sequence[str]] = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], epilog=__doc__.split("\n\n", 1)[1],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, required=True, help="output folder (runs/, results.json, table.md, curves.png)")
    p.add_argument("--quick", action="store_true", help="tiny sizes and steps, one seed, three variants (the test suite)")
    p.add_argument("--backbones", nargs="+", default=["gwcnet-g", "msnet2d"])
    p.add_argument("--variants", nargs="+", default=["baseline", "sg", "sg+head-init"], help="SG-vs-baseline variants")
    p.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3])
    p.add_argument("--ablations", nargs="*", default=None, help=f"ablation names (default: all of {list(ABLATIONS)})")
    p.add_argument("--ablation-base", default="sg+head-init")
    p.add_argument("--ablation-seeds", nargs="+", type=int, default=[1])
    p.add_argument("--steps", type=int, default=None, help="optimiser steps per run (default 300)")
    p.add_argument("--threads", type=int, default=None, help="torch threads per run (default: torch's)")
    p.add_argument("--dry-run", action="store_true", help="print the runs and exit")
    args = p.parse_args(argv)

    budget = QUICK if args.quick else Budget()
    if args.steps:
        budget.steps, budget.eval_every = args.steps, max(1, args.steps // 6)
    if args.threads:
        budget.threads = args.threads
    if args.quick:
        args.backbones, args.seeds, args.ablation_seeds = args.backbones[:1], args.seeds[:1], args.ablation_seeds[:1]
        args.ablations = ["sigma 1.0"] if args.ablations is None else args.ablations
        args.variants = ["baseline", "sg"] if args.variants == p.get_default("variants") else args.variants
    try:
        runs = plan(args.backbones, args.seeds, args.ablation_seeds, args.variants, args.ablations, args.ablation_base, budget)
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    root = args.out
    root.mkdir(parents=True, exist_ok=True)
    if args.dry_run:
        for run in runs:
            print(run.backbone, "|", run.variant, "| seed", run.seed, "|", " ".join(command(run, root)[2:]))
        return 0

    start = time.perf_counter()
    for k, run in enumerate(runs, 1):
        label = f"[{k}/{len(runs)}] {run.backbone} | {run.variant} | seed {run.seed}"
        if finished(run, root, budget.steps):
            print(f"{label}: done before, kept", flush=True)
            continue
        t0 = time.perf_counter()
        log = run.out_dir(root).parent / f"seed{run.seed}.log"
        log.parent.mkdir(parents=True, exist_ok=True)
        with open(log, "a") as f:
            proc = subprocess.run(command(run, root), stdout=f, stderr=subprocess.STDOUT,
                                  env={**os.environ, "PYTHONWARNINGS": "ignore"})
        if proc.returncode:
            print(f"{label}: FAILED (exit {proc.returncode}), see {log}", file=sys.stderr, flush=True)
            return 1
        epe = finished(run, root, budget.steps)["metrics"]["epe"]
        print(f"{label}: EPE {epe:.3f} px in {time.perf_counter() - t0:.0f} s", flush=True)

    summary = summarise(runs, root, budget.steps)
    summary["budget"] = {**budget.flags(), "wall_seconds_this_call": round(time.perf_counter() - start, 1)}
    summary["command"] = "python benchmarks/sg_ablation.py " + " ".join(argv if argv is not None else sys.argv[1:])
    (root / "results.json").write_text(json.dumps(summary, indent=2) + "\n")
    table = markdown(summary, budget)
    (root / "table.md").write_text(table)
    plot(summary, root / "curves.png")
    print()
    print(table)
    print(f"wrote {root / 'results.json'}, {root / 'table.md'}, {root / 'curves.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
