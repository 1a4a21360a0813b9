"""Why SG starts slowly: the untrained distributions and the gradient each distribution head receives.

    python benchmarks/sg_gradients.py --ablation-out outputs/sg_ablation          # after benchmarks/sg_ablation.py
    python benchmarks/sg_gradients.py --ablation-out outputs/sg_ablation --json outputs/sg_gradients.json
    python benchmarks/sg_gradients.py --quick --ablation-out /tmp/sg_ablation      # tiny (the test suite)

For every backbone and core variant of the ablation (``baseline``, ``sg``, ``sg+head-init``: the same
training flags, the same seed, hence the same initial weights as the ablation's run) this builds the model
exactly as ``scripts/train.py`` builds it, takes the first training batch of the ablation's synthetic set
(the same crops), runs one forward and backward pass in train mode and prints:

* ``entropy``: the mean entropy (nats) of the final head's distribution over the valid pixels, beside
  ``log(bins)`` (the uniform distribution's);
* ``mass@gt``: the mean probability mass within +-1 bin width of the ground truth (how much the predicted
  and the target distributions overlap; a sampled Gaussian at sigma 0.5 holds 0.98 or more there);
* ``mean pred`` / ``mean gt``: the mean soft-argmax disparity and ground truth (px), and the batch EPE;
* ``|grad|`` per head: the L2 norm of the loss's gradient on each classifier convolution's weight (the layers
  ``--head-init-scale`` rescales), and on all parameters.

With ``--final`` it does the same for the ablation's final models (seed 1), which shows whether the
gradient each loss passes grows once the distributions overlap the targets.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Optional, Sequence

import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))

import sg_ablation  # noqa: E402
from sg_stereo.data import collate  # noqa: E402
from sg_stereo.modeling_sg import SGStereoModel  # noqa: E402
from sg_stereo.threads import torch_threads  # noqa: E402
from sg_stereo.commands.train import config_from_args  # noqa: E402
from sg_stereo.training.loop import step_loss_settings  # noqa: E402
from sg_stereo.training.data import synthetic_root, training_set  # noqa: E402
from sg_stereo.training.models import build_model, logit_layers  # noqa: E402


def training_config(run: sg_ablation.Run, root: Path):
    """The run's :class:`TrainingConfig`, parsed from the very flags the ablation passes to ``scripts/train.py``."""
    return config_from_args(sg_ablation.command(run, root)[2:])


def first_batch(cfg, normalization: str, batch_size: int) -> dict:
    dataset = training_set(cfg, normalization)
    return collate([dataset[k] for k in range(batch_size)])


def diagnose(model: SGStereoModel, batch: dict, loss_settings: dict | None = None) -> dict:
    """One train-mode forward and backward pass of ``model`` on ``batch`` (with a training step's own loss
    settings, e.g. a warm-up loss); the measures of the module docstring."""
    model.train()
    model.zero_grad(set_to_none=True)
    gt, valid = batch["disparity"], batch.get("valid")
    out = model(batch["left"], batch["right"], disparity=gt, valid=valid, loss_settings=loss_settings)
    out.loss.backward()
    with torch.no_grad():
        cfg = model.config
        mask = gt < cfg.max_disp
        mask &= gt >= 0
        if valid is not None:
            mask &= valid.bool()
        p = out.probability.float()
        bins = out.bin_values.float()
        step = float(bins[1] - bins[0])
        entropy = -(p * p.clamp_min(1e-12).log()).sum(1)
        near = ((bins.view(1, -1, 1, 1) - gt.unsqueeze(1)).abs() <= step).float()
        mass = (p * near).sum(1)
        record = {
            "loss": float(out.loss), "bins": int(p.shape[1]), "uniform_entropy": math.log(p.shape[1]),
            "entropy": float(entropy[mask].mean()), "mass_at_gt": float(mass[mask].mean()),
            "mean_pred": float(out.disparity[mask].mean()), "mean_gt": float(gt[mask].mean()),
            "epe": float((out.disparity - gt).abs()[mask].mean()),
        }
        grads = {name: float(m.weight.grad.norm()) if m.weight.grad is not None else 0.0
                 for name, m in logit_layers(model).items()}
        record["head_grad"] = grads
        record["total_grad"] = float(torch.sqrt(sum((q.grad.float() ** 2).sum() for q in model.parameters()
                                                    if q.grad is not None)))
    model.zero_grad(set_to_none=True)
    return record


def short(name: str) -> str:
    """A head's layer name without the module path noise (``backbone.classif1.3`` -> ``classif1``)."""
    parts = [p for p in name.split(".") if p not in ("backbone",) and not p.isdigit()]
    return ".".join(parts) or name


def table(rows: list[dict]) -> str:
    heads = []
    for r in rows:
        for h in r["head_grad"]:
            if short(h) not in heads:
                heads.append(short(h))
    header = ["backbone", "variant", "weights", "loss", "entropy (nats) / log(bins)", "mass@gt", "mean pred / gt (px)",
              "EPE (px)", *[f"|grad| {h}" for h in heads], "|grad| all"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for r in rows:
        by_head = {short(k): v for k, v in r["head_grad"].items()}
        cells = [r["backbone"], r["variant"], r["weights"], f"{r['loss']:.4g}",
                 f"{r['entropy']:.2f} / {r['uniform_entropy']:.2f}", f"{r['mass_at_gt']:.3f}",
                 f"{r['mean_pred']:.1f} / {r['mean_gt']:.1f}", f"{r['epe']:.2f}",
                 *[f"{by_head[h]:.2e}" if h in by_head else "" for h in heads], f"{r['total_grad']:.2e}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv: Optional[Sequence[str]] = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], epilog=__doc__.split("\n\n", 1)[1],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--ablation-out", type=Path, required=True, help="the --out folder of benchmarks/sg_ablation.py")
    p.add_argument("--quick", action="store_true", help="the ablation's --quick budget (one backbone)")
    p.add_argument("--steps", type=int, default=None, help="the ablation's --steps (to find its final models)")
    p.add_argument("--backbones", nargs="+", default=["gwcnet-g", "msnet2d"])
    p.add_argument("--variants", nargs="+", default=["baseline", "sg", "sg+head-init"])
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--final", action="store_true", help="also the ablation's final models of --seed")
    p.add_argument("--json", type=Path, default=None, help="write the rows here")
    sg_ablation.add_budget_arguments(p)  # the ablation's own --size/--crop/--batch, if it was given any
    args = p.parse_args(argv)

    budget = sg_ablation.QUICK if args.quick else sg_ablation.Budget()
    if args.steps:
        budget.steps = args.steps
    sg_ablation.apply_budget_arguments(args, budget, p)
    if args.quick:
        args.backbones = args.backbones[:1]
    with torch_threads(budget.threads):  # main() is called in-process by the tests too
        return _diagnose_runs(args, budget)


def _diagnose_runs(args, budget) -> int:
    root = args.ablation_out
    try:
        runs = sg_ablation.plan(args.backbones, [args.seed], [], args.variants, [], "sg+head-init", budget)
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    rows = []
    for run in runs:
        cfg = training_config(run, root)
        if not (synthetic_root(cfg) / "synthetic_sceneflow.json").is_file():
            print(f"error: no synthetic set under {root / 'data'}; run benchmarks/sg_ablation.py --out {root} first",
                  file=sys.stderr)
            return 2
        torch.manual_seed(cfg.seed)
        from accelerate.utils import set_seed

        set_seed(cfg.seed)  # what scripts/train.py does before it builds the model: the run's initial weights
        model = build_model(cfg)
        batch = first_batch(cfg, model.config.normalization, cfg.batch_size)
        # the first training step's loss (a warm-up loss, the schedule's first sigma)
        rows.append({"backbone": run.backbone, "variant": run.variant, "weights": "initial",
                     **diagnose(model, batch, step_loss_settings(cfg, 0))})
        final = run.out_dir(root)
        if args.final:
            if sg_ablation.finished(run, root, budget.steps) is None:
                print(f"note: {final} has not finished; no final row", file=sys.stderr)
            else:
                trained = SGStereoModel.from_pretrained(final)
                rows.append({"backbone": run.backbone, "variant": run.variant, "weights": f"step {budget.steps}",
                             **diagnose(trained, batch)})
        print(f"{run.backbone} | {run.variant}: done", file=sys.stderr, flush=True)
    text = table(rows)
    print(text)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(rows, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
