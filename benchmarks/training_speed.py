"""Training-step speed: forward + backward + optimiser step, side by side in one run.

    python benchmarks/training_speed.py            # the main job's step and a 256x512 GwcNet-g step
    python benchmarks/training_speed.py --quick    # fewer steps

Cases: the main job's model (``configs/synthetic_sg_gwcnet-g.yaml``: SG-GwcNet-g, its crop and batch), the
MSNet2D preset (``configs/synthetic_sg_msnet2d.yaml``) and GwcNet-g with SG at 256x512, batch 1. Variants: ``default`` (what ``scripts/train.py`` runs) and
``channels-last`` (:func:`sg_stereo.optimization.use_channels_last` on the training model). Printed:
seconds per step (median over the timed steps, after warm-up steps), pairs/s, the ratio to
``default``, and the per-stage split of one step (forward / backward / optimiser).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def cases():
    import yaml

    out = {}
    for label, preset in (("main job (gwcnet-g)", "synthetic_sg_gwcnet-g.yaml"), ("msnet2d preset", "synthetic_sg_msnet2d.yaml")):
        cfg = yaml.safe_load((REPO / "configs" / preset).read_text())
        out[label] = {"backbone": cfg["backbone"], "max_disp": cfg.get("max_disp", 192),
                      "crop": tuple(cfg.get("crop_size", (64, 128))), "batch": int(cfg.get("batch_size", 4))}
    out["gwcnet-g 256x512"] = {"backbone": "gwcnet-g", "max_disp": 192, "crop": (256, 512), "batch": 1}
    return out


def run_case(spec: dict, variant: str, steps: int, warmup: int, threads: int) -> dict:
    import torch

    from sg_stereo import SGConfig, SGStereoModel
    from sg_stereo.optimization import use_channels_last

    torch.set_num_threads(threads)
    torch.manual_seed(0)
    model = SGStereoModel(SGConfig(backbone=spec["backbone"], max_disp=spec["max_disp"])).train()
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
            "pairs": b}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true")
    p.add_argument("--steps", type=int, default=5)
    p.add_argument("--warmup", type=int, default=2)
    p.add_argument("--threads", type=int, default=2)
    args = p.parse_args(argv)
    sys.path.insert(0, str(REPO))
    if args.quick:
        args.steps, args.warmup = 2, 1
    print(f"# training step: {args.threads} threads, median of {args.steps} steps after {args.warmup} warm-up steps")
    print("| case | variant | s/step | pairs/s | x default | forward | backward | optimiser |")
    print("|---|---|---|---|---|---|---|---|")
    for name, spec in cases().items():
        base = None
        for variant in ("default", "channels-last"):
            r = run_case(spec, variant, args.steps, args.warmup, args.threads)
            base = base or r["step"]
            s = r["stages"]
            print(f"| {name} | {variant} | {r['step']:.3f} | {r['pairs'] / r['step']:.2f} | {r['step'] / base:.2f} | "
                  f"{s['forward']:.3f} | {s['backward']:.3f} | {s['optimizer']:.3f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
