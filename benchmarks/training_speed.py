"""Training-step speed: forward + backward + optimiser step, side by side in one run.

    python benchmarks/training_speed.py            # the main job's step and a 256x512 GwcNet-g step
    python benchmarks/training_speed.py --quick    # fewer steps
    python benchmarks/training_speed.py --cases "192 px recipe (gwcnet-g)" --variants default bf16-autocast

Cases: the main job's model (``configs/synthetic_sg_gwcnet-g.yaml``: SG-GwcNet-g, its crop and batch), the
MSNet2D preset (``configs/synthetic_sg_msnet2d.yaml``), the shipped model's recipe
(``configs/cpu_recipe-192_gwcnet-g.yaml``: range 192, its crop, batch and loss weights) and GwcNet-g with SG
at 256x512, batch 1. Variants: ``default`` (what ``scripts/train.py`` runs), ``channels-last``
(:func:`sg_stereo.optimization.use_channels_last` on the training model) and ``bf16-autocast`` (the forward
pass and the loss under ``torch.autocast("cpu", dtype=torch.bfloat16)``, what ``--mixed_precision bf16``
runs; float32 weights and optimiser). ``bf16-autocast`` is measured by default only where the CPU computes
bf16 natively (:func:`sg_stereo.cpu.cpu_has_native_bf16`; elsewhere it is emulated, about 20x slower);
``--variants`` names the variants to run. Printed: seconds per step (median over the timed steps, after
warm-up steps), pairs/s, the ratio to the case's first variant, and the per-stage split of one step
(forward / backward / optimiser).
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def cases():
    import yaml

    out = {}
    presets = (("main job (gwcnet-g)", "synthetic_sg_gwcnet-g.yaml"), ("msnet2d preset", "synthetic_sg_msnet2d.yaml"),
               ("192 px recipe (gwcnet-g)", "cpu_recipe-192_gwcnet-g.yaml"))
    for label, preset in presets:
        cfg = yaml.safe_load((REPO / "configs" / preset).read_text())
        model = {k: cfg[k] for k in ("d_ext", "disparity_weight", "edge_weight") if k in cfg}
        out[label] = {"backbone": cfg["backbone"], "max_disp": cfg.get("max_disp", 192),
                      "crop": tuple(cfg.get("crop_size", (64, 128))), "batch": int(cfg.get("batch_size", 4)),
                      "model": model}
    out["gwcnet-g 256x512"] = {"backbone": "gwcnet-g", "max_disp": 192, "crop": (256, 512), "batch": 1, "model": {}}
    return out


VARIANTS = ("default", "channels-last", "bf16-autocast")


def step_context(variant: str):
    """The context a training step of ``variant`` runs its forward pass and loss in: bf16 autocast on the CPU
    for ``bf16-autocast`` (what accelerate's ``mixed_precision="bf16"`` wraps the model's forward in), else none."""
    import torch

    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r}; the variants are {VARIANTS}")
    if variant == "bf16-autocast":
        return torch.autocast("cpu", dtype=torch.bfloat16)
    return contextlib.nullcontext()


def run_case(spec: dict, variant: str, steps: int, warmup: int, threads: int) -> dict:
    import torch

    from sg_stereo import SGConfig, SGStereoModel
    from sg_stereo.optimization import use_channels_last

    torch.set_num_threads(threads)
    torch.manual_seed(0)
    model = SGStereoModel(SGConfig(backbone=spec["backbone"], max_disp=spec["max_disp"], **spec["model"])).train()
    if variant == "channels-last":
        use_channels_last(model)
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-3)
    h, w = spec["crop"]
    b = spec["batch"]
    left, right = torch.randn(b, 3, h, w), torch.randn(b, 3, h, w)
    gt = torch.rand(b, h, w) * 0.5 * spec["max_disp"]
    stages = {"forward": [], "backward": [], "optimizer": []}
    for step in range(warmup + steps):
        t0 = time.perf_counter()
        with step_context(variant):
            loss = model(left, right, disparity=gt).loss
        t1 = time.perf_counter()
        loss.backward()
        t2 = time.perf_counter()
        optimizer.step()
        optimizer.zero_grad(set_to_none=True)
        t3 = time.perf_counter()
        if step >= warmup:
            stages["forward"].append(t1 - t0)
            stages["backward"].append(t2 - t1)
            stages["optimizer"].append(t3 - t2)
    per_step = [sum(parts) for parts in zip(*stages.values())]
    return {"step": statistics.median(per_step), "stages": {k: statistics.median(v) for k, v in stages.items()},
            "pairs": b, "loss": float(loss.detach())}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true")
    p.add_argument("--steps", type=int, default=5)
    p.add_argument("--warmup", type=int, default=2)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--cases", nargs="+", metavar="CASE", help="the cases to run, by label (default: all)")
    p.add_argument("--variants", nargs="+", choices=VARIANTS,
                   help="default: default and channels-last, and bf16-autocast where the CPU has native bf16")
    args = p.parse_args(argv)
    sys.path.insert(0, str(REPO))
    from sg_stereo.cpu import cpu_has_native_bf16, cpu_info

    if args.quick:
        args.steps, args.warmup = 2, 1
    all_cases = cases()
    unknown = sorted(set(args.cases or ()) - set(all_cases))
    if unknown:
        p.error(f"unknown case(s) {unknown}; the cases are {sorted(all_cases)}")
    native = cpu_has_native_bf16()
    variants = args.variants or [v for v in VARIANTS if v != "bf16-autocast" or native]
    print(f"# training step on {cpu_info()[0]} (native bf16: {'yes' if native else 'no'}): {args.threads} threads, "
          f"median of {args.steps} steps after {args.warmup} warm-up steps")
    print(f"| case | variant | s/step | pairs/s | x {variants[0]} | forward | backward | optimiser |")
    print("|---|---|---|---|---|---|---|---|")
    for name, spec in all_cases.items():
        if args.cases and name not in args.cases:
            continue
        base = None
        for variant in variants:
            r = run_case(spec, variant, args.steps, args.warmup, args.threads)
            base = base or r["step"]
            s = r["stages"]
            print(f"| {name} | {variant} | {r['step']:.3f} | {r['pairs'] / r['step']:.2f} | {r['step'] / base:.2f} | "
                  f"{s['forward']:.3f} | {s['backward']:.3f} | {s['optimizer']:.3f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
