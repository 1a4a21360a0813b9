"""The paper's claims at an equal budget: SG against each backbone's own loss, and SG's ablations.

    python benchmarks/sg_ablation.py --out outputs/sg_ablation              # the full run (about 2 h, 2 cores)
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
* ``sg+sigma-schedule``: SG with a target width decayed geometrically from 4 bins to 0.5 over the first
  two thirds of the steps (``--sigma-start``, ``--sigma-schedule-steps``);
* the ablations, each one change to ``--ablation-base`` (default ``sg+head-init``): sigma 0.3 / 1.0,
  lambda 0 / 1.0, ``d_ext 0``, trilinear, the CE and Laplacian-CE losses, the unbiased target.

The SG-vs-baseline rows run on every ``--backbones`` entry with every ``--seeds`` seed; the ablations on
the first backbone with ``--ablation-seeds``. Runs are resumable: a finished run (its ``eval_results.json``
at the planned step) is never rerun, an interrupted one resumes from its newest checkpoint. Written to
``--out``: ``runs/<backbone>/<variant>/seed<k>/`` (the training output), ``results.json`` (every run's
final metrics and held-out curve), ``table.md`` (mean +- std over seeds of EPE, D1, bad-1 per backbone and
variant, and SG's EPE ratio to the baseline) and ``curves.png`` (held-out EPE against step, one line per
variant, the mean over seeds). After training, every final model is scored once more on the held-out pairs
with the predicted uncertainty's sparsification (AUSE), the multimodality of its distributions and the
errors by ground-truth range (``runs/.../diagnostics.json``, a second table in ``table.md``;
``--no-diagnostics`` skips it). ``benchmarks/sg_gradients.py`` adds the initial distributions and the
gradient each head receives.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional, Sequence

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))

from learning_curves import read_curve  # noqa: E402

BASELINE = {"loss": "smooth_l1", "interpolation": "trilinear", "d_ext": 0}
SG = {"loss": "sg", "interpolation": "bilinear", "d_ext": 16, "sigma": 0.5, "sg_lambda": 0.5}
HEAD_INIT = {"head_init_scale": 0.1}
#: ``sg+sigma-schedule``: the target width at step 0 (bins), decayed to 0.5 over the first two thirds of the steps.
SIGMA_START = 4.0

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
    "unbiased target": {"sg_target": "unbiased"},
}


@dataclass
class Budget:
    """What every run shares (the equal budget)."""

    steps: int = 240
    eval_every: int = 40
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


def add_budget_arguments(p: argparse.ArgumentParser) -> None:
    """``--size``, ``--crop``, ``--batch``: a budget other than the default, e.g. PSMNet's (its inputs must be
    at least 256x256); every run of one call shares it."""
    p.add_argument("--size", type=int, nargs=2, metavar=("H", "W"), default=None,
                   help=f"synthetic image size (default {Budget.size[0]} {Budget.size[1]})")
    p.add_argument("--crop", type=int, nargs=2, metavar=("H", "W"), default=None,
                   help=f"training crop (default {Budget.crop[0]} {Budget.crop[1]}; PSMNet needs at least 256 256)")
    p.add_argument("--batch", type=int, default=None, help=f"batch size (default {Budget.batch})")


def apply_budget_arguments(args: argparse.Namespace, budget: Budget, p: argparse.ArgumentParser) -> None:
    """Set ``budget`` from :func:`add_budget_arguments`'s flags (a crop larger than the images is a usage error)."""
    if args.size:
        budget.size = tuple(args.size)
    if args.crop:
        budget.crop = tuple(args.crop)
    if args.batch:
        budget.batch = args.batch
    if budget.crop[0] > budget.size[0] or budget.crop[1] > budget.size[1]:
        p.error(f"the crop {budget.crop[0]}x{budget.crop[1]} does not fit in the {budget.size[0]}x{budget.size[1]} images")


def variants(ablation_base: str, steps: int) -> tuple[dict[str, dict], dict[str, dict]]:
    """``(core, ablations)``: the flags of each named variant."""
    core = {
        "baseline": dict(BASELINE),
        "baseline+head-init": {**BASELINE, **HEAD_INIT},
        "sg": dict(SG),
        "sg+head-init": {**SG, **HEAD_INIT},
        "sg+warmup": {**SG, "warmup_loss": "smooth_l1", "warmup_loss_steps": max(1, steps // 3)},
        "sg+sigma-schedule": {**SG, "sigma_start": SIGMA_START, "sigma_schedule_steps": max(1, 2 * steps // 3)},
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
         ablation_names: Optional[Sequence[str]], ablation_base: str, budget: Budget,
         remedies: Sequence[str] = ()) -> list[Run]:
    """The runs: ``core_names`` on every backbone and seed, then ``remedies`` (further core variants) and the
    ablations on the first backbone with ``ablation_seeds``."""
    core, ablations = variants(ablation_base, budget.steps)
    unknown = [v for v in [*core_names, *remedies] if v not in core]
    if unknown:
        raise ValueError(f"unknown variant(s) {unknown}; choose from {list(core)}")
    runs = [Run(b, v, s, {**budget.flags(), **core[v], "backbone": b, "seed": s})
            for b in backbones for v in core_names for s in seeds]
    runs += [Run(backbones[0], v, s, {**budget.flags(), **core[v], "backbone": backbones[0], "seed": s})
             for v in remedies if v not in core_names for s in ablation_seeds]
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


def execute(run: Run, root: Path) -> tuple[int, float]:
    """Train one run (``scripts/train.py`` in a subprocess, its output appended to ``<variant>/seed<k>.log``):
    ``(exit status, seconds)``."""
    t0 = time.perf_counter()
    log = run.out_dir(root).parent / f"seed{run.seed}.log"
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "a") as f:
        proc = subprocess.run(command(run, root), stdout=f, stderr=subprocess.STDOUT,
                              env={**os.environ, "PYTHONWARNINGS": "ignore"})
    return proc.returncode, time.perf_counter() - t0


#: The multimodality window (px each side of the mode): one bilinear bin (4 px) for every variant, so the
#: trilinear variants (1 px bins) are measured with the same window as the bilinear ones.
MULTIMODALITY_RADIUS = 4.0


def diagnose(run: Run, root: Path, steps: int) -> Optional[dict]:
    """Confidence, multimodality and errors by range of a finished run's final model on its held-out pairs.

    Scored by :func:`sg_stereo.evaluation.evaluate` (``confidence``, ``multimodality``, ``by_range``) on the
    held-out set ``scripts/train.py`` scored; cached in the run's ``diagnostics.json``. ``None`` for an
    unfinished run."""
    cache = run.out_dir(root) / "diagnostics.json"
    if cache.is_file():
        return json.loads(cache.read_text())
    if finished(run, root, steps) is None:
        return None
    from sg_stereo.evaluation import evaluate
    from sg_stereo.threads import torch_threads
    from sg_stereo.commands.train import config_from_args
    from sg_stereo.training.held_out import held_out_set, held_out_split

    cfg = config_from_args(command(run, root)[2:])
    dataset = held_out_set(cfg, held_out_split(cfg), float(cfg.resolved_max_disp))
    with torch_threads(run.flags.get("threads")):  # called in-process by the tests too
        result = evaluate(str(run.out_dir(root)), dataset, dataset_name=cfg.dataset, by_range=True, confidence=True,
                          multimodality=True, multimodality_radius=MULTIMODALITY_RADIUS)
    conf, by_range = result["confidence"] or {}, result["by_range"]["all"]
    record = {"epe": result["summary"]["all"]["epe"], "ause": conf.get("ause"), "ause_normalized": conf.get("ause_normalized"),
              "multimodality": result["multimodality"]["mean"],
              "by_range": {name: {"range": r["range"], "pixels": r["pixels"], "epe": r["epe"], "bad3": r["bad3"]}
                           for name, r in by_range.items()}}
    cache.write_text(json.dumps(record, indent=2) + "\n")
    return record


#: The EPE ratios reported, each over the seeds both variants ran: (numerator, denominator, what differs).
#: The first two compare the losses from equal starts; the third is the unequal pair an earlier doc headlined.
COMPARISONS = (
    ("sg", "baseline", "the loss; both from the official initialisation"),
    ("sg+head-init", "baseline+head-init", "the loss; both with the head initialisation"),
    ("sg+head-init", "baseline", "the loss and the initialisation (unequal starts)"),
    ("baseline+head-init", "baseline", "the initialisation; baseline loss"),
    ("sg+head-init", "sg", "the initialisation; SG loss"),
    ("sg+warmup", "baseline", "the loss (SG after a smooth-L1 warm-up); official initialisation"),
    ("sg+sigma-schedule", "baseline", "the loss (SG with a sigma schedule); official initialisation"),
)
#: Two-sided 95 % quantiles of Student's t by degrees of freedom (seeds - 1).
T_975 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365, 8: 2.306, 9: 2.262, 10: 2.228}


def paired_ratio(top: dict[int, float], bottom: dict[int, float]) -> Optional[dict]:
    """``top[seed] / bottom[seed]`` over the seeds both have: the per-seed ratios, their mean and std, and the
    95 % t-interval of the mean (``None`` with one seed). ``None`` when no seed is shared."""
    seeds = sorted(set(top) & set(bottom))
    if not seeds:
        return None
    per_seed = [top[s] / bottom[s] for s in seeds]
    mean = statistics.fmean(per_seed)
    std = statistics.stdev(per_seed) if len(per_seed) > 1 else 0.0
    half = T_975[len(per_seed) - 1] * std / len(per_seed) ** 0.5 if len(per_seed) > 1 else None
    return {"seeds": seeds, "per_seed": per_seed, "mean": mean, "std": std,
            "ci95": None if half is None else [mean - half, mean + half]}


def _mean(values: list) -> Optional[float]:
    values = [v for v in values if v is not None]
    return statistics.fmean(values) if values else None


def summarise(runs: list[Run], root: Path, steps: int, diagnostics: bool = False) -> dict:
    groups: dict[tuple[str, str], list[dict]] = {}
    for run in runs:
        res = finished(run, root, steps)
        if res is None:
            continue
        curve = read_curve(run.out_dir(root))
        groups.setdefault((run.backbone, run.variant), []).append(
            {"seed": run.seed, "metrics": res["metrics"], "curve": curve, "train_seconds": res.get("train_seconds"),
             "constant_epe": ((res.get("constant_prediction") or {}).get("all") or {}).get("epe"),
             **({"diagnostics": diagnose(run, root, steps)} if diagnostics else {})})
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
        diags = [i["diagnostics"] for i in items if i.get("diagnostics")]
        if diags:
            row["diagnostics"] = {key: _mean([d[key] for d in diags]) for key in ("ause", "ause_normalized", "multimodality")}
            row["diagnostics"]["by_range_epe"] = {name: _mean([d["by_range"][name]["epe"] for d in diags])
                                                  for name in diags[0]["by_range"]}
            row["diagnostics"]["by_range_edges"] = {name: r["range"] for name, r in diags[0]["by_range"].items()}
        table[f"{backbone} | {variant}"] = {**row, "runs": items}
    ratios = {}
    for backbone in sorted({r.backbone for r in runs}):
        for num, den, differs in COMPARISONS:
            top, bottom = table.get(f"{backbone} | {num}"), table.get(f"{backbone} | {den}")
            if top and bottom:
                ratio = paired_ratio({i["seed"]: i["metrics"]["epe"] for i in top["runs"]},
                                     {i["seed"]: i["metrics"]["epe"] for i in bottom["runs"]})
                if ratio:
                    ratios[f"{backbone} | {num} / {den}"] = {**ratio, "differs": differs}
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
    diag_rows = [row for row in summary["table"].values() if row.get("diagnostics")]
    if diag_rows:
        edges = diag_rows[0]["diagnostics"]["by_range_edges"]

        def span(lo, hi):
            return f"gt < {hi:g}" if lo is None else (f"gt >= {lo:g}" if hi is None else f"{lo:g} <= gt < {hi:g}")

        def num(v, digits):
            return "-" if v is None else f"{v:.{digits}f}"

        lines += ["", "Final models on the held-out pairs (mean over seeds): AUSE of the predicted std (px; and divided by "
                  "the EPE), the distribution's mass farther than 4 px (one bilinear bin) from its mode, and EPE by ground-truth range.", "",
                  "| backbone | variant | AUSE (px) | AUSE / EPE | mass off the mode | " +
                  " | ".join(f"EPE {span(*edges[n])}" for n in edges) + " |", "|---|---|---|---|---|" + "---|" * len(edges)]
        for row in diag_rows:
            d = row["diagnostics"]
            lines.append(f"| {row['backbone']} | {row['variant']} | {num(d['ause'], 3)} | {num(d['ause_normalized'], 3)} | "
                         f"{num(d['multimodality'], 3)} | " + " | ".join(num(d["by_range_epe"][n], 3) for n in edges) + " |")
    if summary["ratios"]:
        lines += ["", "Held-out EPE ratios, seed by seed (a seed fixes the data order, the crops and the initial weights, but for "
                  "the rescaled classifiers), with the 95 % t-interval of the mean over seeds:", "",
                  "| backbone | EPE ratio | what differs | mean ± std | 95 % interval | per seed |",
                  "|---|---|---|---|---|---|"]
        for name, r in summary["ratios"].items():
            backbone, ratio = name.split(" | ", 1)
            ci = "-" if r["ci95"] is None else f"{r['ci95'][0]:.3f} – {r['ci95'][1]:.3f}"
            lines.append(f"| {backbone} | {ratio} | {r['differs']} | {r['mean']:.3f} ± {r['std']:.3f} | {ci} | "
                         + ", ".join(f"{v:.3f} (seed {s})" for s, v in zip(r["seeds"], r["per_seed"])) + " |")
    return "\n".join(lines) + "\n"


def plot(summary: dict, png: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    backbones = sorted({row["backbone"] for row in summary["table"].values()})
    colours = plt.get_cmap("tab10").colors  # ten distinct colours; the ablations are also dashed
    fig, axes = plt.subplots(1, len(backbones), figsize=(6.5 * len(backbones), 4.5), dpi=100, squeeze=False)
    for ax, backbone in zip(axes[0], backbones):
        for row in summary["table"].values():
            if row["backbone"] != backbone:
                continue
            curves = [i["curve"] for i in row["runs"]]
            steps = curves[0]["steps"]
            mean = [statistics.fmean(c["epe"][k] for c in curves if len(c["epe"]) > k) for k in range(len(steps))]
            k = len(ax.get_lines())
            style = "--" if ", " in row["variant"] else "-"  # the ablations dashed, the core variants solid
            ax.plot(steps, mean, style, marker="o", ms=2, lw=2.0 if style == "-" else 1.1, color=colours[k % len(colours)],
                    label=f"{row['variant']} ({len(curves)} seed{'s' * (len(curves) > 1)})")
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
    p.add_argument("--remedies", nargs="*", default=["sg+warmup", "sg+sigma-schedule"],
                   help="further variants run like the ablations (first backbone, --ablation-seeds)")
    p.add_argument("--ablations", nargs="*", default=None, help=f"ablation names (default: all of {list(ABLATIONS)})")
    p.add_argument("--ablation-base", default="sg+head-init")
    p.add_argument("--ablation-seeds", nargs="+", type=int, default=[1])
    p.add_argument("--steps", type=int, default=None, help="optimiser steps per run (default 240)")
    p.add_argument("--eval-every", type=int, default=None,
                   help="held-out evaluation (and checkpoint) interval in steps (default: 40, or a sixth of --steps)")
    add_budget_arguments(p)
    p.add_argument("--threads", type=int, default=None, help="torch threads per run (default: torch's)")
    p.add_argument("--jobs", type=int, default=1,
                   help="runs trained at once (each with --threads, default: the CPU count divided by --jobs); two "
                        "one-thread runs on two cores train ~10 %% more steps per second than one two-thread run")
    p.add_argument("--dry-run", action="store_true", help="print the runs and exit")
    p.add_argument("--summary-only", action="store_true",
                   help="train nothing: write the table, results and curves of the runs that have finished")
    p.add_argument("--no-diagnostics", action="store_true",
                   help="skip scoring the final models' AUSE, multimodality and errors by range")
    args = p.parse_args(argv)

    budget = QUICK if args.quick else Budget()
    if args.steps:
        budget.steps, budget.eval_every = args.steps, max(1, args.steps // 6)
    if args.eval_every:
        if args.eval_every < 1:
            p.error(f"--eval-every must be at least 1, got {args.eval_every}")
        budget.eval_every = args.eval_every
    apply_budget_arguments(args, budget, p)
    if args.jobs < 1:
        p.error(f"--jobs must be at least 1, got {args.jobs}")
    if args.threads:
        budget.threads = args.threads
    elif args.jobs > 1:
        budget.threads = max(1, (os.cpu_count() or 1) // args.jobs)
    if args.quick:
        args.backbones, args.seeds, args.ablation_seeds = args.backbones[:1], args.seeds[:1], args.ablation_seeds[:1]
        args.ablations = ["sigma 1.0"] if args.ablations is None else args.ablations
        args.variants = ["baseline", "sg"] if args.variants == p.get_default("variants") else args.variants
        args.remedies = [] if args.remedies == p.get_default("remedies") else args.remedies
    try:
        runs = plan(args.backbones, args.seeds, args.ablation_seeds, args.variants, args.ablations, args.ablation_base, budget,
                    args.remedies)
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    root = args.out
    from sg_stereo.commands.train import config_from_args

    for run in runs:  # a bad budget for some backbone (e.g. PSMNet's minimum crop) stops here, before any training
        try:
            config_from_args(command(run, root)[2:]).validate()
        except ValueError as error:
            print(f"error: {run.backbone} | {run.variant}: {error}", file=sys.stderr)
            return 2
    root.mkdir(parents=True, exist_ok=True)
    if args.dry_run:
        for run in runs:
            print(run.backbone, "|", run.variant, "| seed", run.seed, "|", " ".join(command(run, root)[2:]))
        return 0

    start = time.perf_counter()
    todo = []
    for k, run in enumerate(runs, 1):
        label = f"[{k}/{len(runs)}] {run.backbone} | {run.variant} | seed {run.seed}"
        if finished(run, root, budget.steps):
            print(f"{label}: done before, kept", flush=True)
        elif args.summary_only:
            print(f"{label}: not finished, left out (--summary-only)", flush=True)
        else:
            todo.append((label, run))
    if args.jobs > 1 and todo:
        # the runs share one synthetic set: generate it here once, before runs race to write it
        from sg_stereo.training.data import ensure_synthetic

        ensure_synthetic(config_from_args(command(todo[0][1], root)[2:]))
    failed = []
    with ThreadPoolExecutor(max_workers=args.jobs) as pool:
        for label, run, code, seconds in pool.map(lambda item: (*item, *execute(item[1], root)), todo):
            if code:
                failed.append(label)
                print(f"{label}: FAILED (exit {code}), see {run.out_dir(root).parent / f'seed{run.seed}.log'}",
                      file=sys.stderr, flush=True)
            else:
                epe = finished(run, root, budget.steps)["metrics"]["epe"]
                print(f"{label}: EPE {epe:.3f} px in {seconds:.0f} s", flush=True)
    if failed:
        return 1

    summary = summarise(runs, root, budget.steps, diagnostics=not args.no_diagnostics)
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
