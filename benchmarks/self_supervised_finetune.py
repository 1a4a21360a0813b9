"""Fine-tuning without ground truth, measured on a domain gap we can score.

    python benchmarks/self_supervised_finetune.py --out outputs/ssl_finetune            # resumable
    python benchmarks/self_supervised_finetune.py --out outputs/ssl_finetune --milestones 0 25 50 100

The starting model is the shipped one (``--model``), trained on generator-version-2 synthetic scenes. The
new domain is generator version 3 (``sg_stereo.data.synthetic.structures``): thin structures, curved
surfaces, textureless and periodic regions, and camera effects the shipped model never saw (JPEG, noise,
vignetting, defocus, sub-pixel vertical shifts). Three folders are written in the real on-disk format:

* ``unlabeled/``: ``--train-pairs`` version-3 pairs, ``left/`` and ``right/`` only (no ``disparity/``): the
  fine-tuning data, as a user with a new camera has it;
* ``heldout_v3/``: ``--test-pairs`` other version-3 pairs with ``disparity/``: the new domain's score;
* ``heldout_v2/``: ``--test-pairs`` version-2 pairs with ``disparity/``: the old domain, to see that the
  fine-tuning does not wreck what the model knew.

Then ``sg-stereo train --dataset folder --data-root unlabeled`` runs (the self-supervised objective of
:mod:`sg_stereo.self_supervised`, its defaults, ``--lr``), stopped at each of ``--milestones`` (steps; the
run resumes from its checkpoint, with a constant learning rate so the stops change nothing), and the model
is scored on both held-out folders there (:func:`sg_stereo.evaluate`: EPE, bad-2, bad-3 over all pixels
with ground truth). The table and ``curve.json`` go to ``--out``; every step is resumable.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path


sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def write_folder(root: Path, n: int, seed: int, version: str, height: int, width: int, max_disp: int,
                 labelled: bool) -> Path:
    import cv2

    from sg_stereo.data.formats import write_pfm
    from sg_stereo.data.synthetic.render import render_pair

    done = root / ".done"
    if done.is_file():
        return root
    for sub in ("left", "right") + (("disparity",) if labelled else ()):
        (root / sub).mkdir(parents=True, exist_ok=True)
    for i in range(n):
        pair = render_pair(height, width, max_disp, seed=[seed, i], textures="mixed", generator_version=version)
        cv2.imwrite(str(root / "left" / f"{i:04d}.png"), pair.left[..., ::-1])
        cv2.imwrite(str(root / "right" / f"{i:04d}.png"), pair.right[..., ::-1])
        if labelled:
            write_pfm(root / "disparity" / f"{i:04d}.pfm", pair.disparity)
    done.write_text("ok\n")
    return root


def score(model_dir: str, folder: Path) -> dict:
    from sg_stereo import StereoPredictor, evaluate
    from sg_stereo.data import build_dataset

    dataset = build_dataset("folder", str(folder), "all")
    result = evaluate(StereoPredictor(model_dir), dataset, dataset_name="folder")
    m = result["summary"]["all"]
    return {"epe": float(m["epe"]), "bad2": float(m.get("bad2", float("nan"))), "bad3": float(m["bad3"])}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--model", default=None, help="the starting model (default: the shipped one)")
    p.add_argument("--train-pairs", type=int, default=200)
    p.add_argument("--test-pairs", type=int, default=24)
    p.add_argument("--size", type=int, nargs=2, default=(160, 320))
    p.add_argument("--max-disp", type=int, default=80, help="largest disparity of the generated scenes")
    p.add_argument("--crop-size", type=int, nargs=2, default=(128, 256))
    p.add_argument("--batch-size", type=int, default=2)
    p.add_argument("--lr", type=float, default=1e-4)
    p.add_argument("--milestones", type=int, nargs="+", default=[0, 25, 50, 100])
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--smoothness-weight", type=float, default=None, help="default: the training default")
    p.add_argument("--pseudo-label-weight", type=float, default=None, help="default: the training default")
    p.add_argument("--pseudo-label-max-std", type=float, default=None, help="default: the training default")
    p.add_argument("--lr-consistency-weight", type=float, default=None, help="default: the training default")
    args = p.parse_args(argv)
    objective = {k: getattr(args, k) for k in ("smoothness_weight", "pseudo_label_weight", "pseudo_label_max_std",
                                                    "lr_consistency_weight")
                 if getattr(args, k) is not None}

    from sg_stereo.pretrained import default_model_path
    from sg_stereo.training import TrainingConfig, train

    start_model = args.model or default_model_path()
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    h, w = args.size
    t0 = time.perf_counter()
    unlabeled = write_folder(out / "unlabeled", args.train_pairs, 31, "3", h, w, args.max_disp, labelled=False)
    held = {"v3": write_folder(out / "heldout_v3", args.test_pairs, 32, "3", h, w, args.max_disp, labelled=True),
            "v2": write_folder(out / "heldout_v2", args.test_pairs, 33, "2", h, w, args.max_disp, labelled=True)}
    print(f"data ready in {time.perf_counter() - t0:.0f} s", flush=True)
    curve_path = out / "curve.json"
    curve = json.loads(curve_path.read_text()) if curve_path.is_file() else {}
    run_dir = out / "run"
    for step in sorted(set(args.milestones)):
        if str(step) in curve:
            continue
        if step == 0:
            model_dir = str(start_model)
        else:
            cfg = TrainingConfig(dataset="folder", data_root=str(unlabeled), init_from=str(start_model),
                                 crop_size=tuple(args.crop_size), batch_size=args.batch_size, lr=args.lr,
                                 lr_schedule="constant", max_steps=step, output_dir=str(run_dir), resume="latest",
                                 checkpoint_every=str(min(25, step)), checkpoints_total_limit=1, threads=args.threads,
                                 progress_bar=False, seed=args.seed, logging_every=5, **objective)
            t = time.perf_counter()
            train(cfg)
            print(f"trained to step {step} ({time.perf_counter() - t:.0f} s)", flush=True)
            model_dir = str(run_dir)
        curve[str(step)] = {name: score(model_dir, folder) for name, folder in held.items()}
        curve_path.write_text(json.dumps(curve, indent=2) + "\n")
        print(f"step {step}: " + ", ".join(f"{k} EPE {v['epe']:.3f} bad-3 {v['bad3']:.2f}" for k, v in curve[str(step)].items()),
              flush=True)
    print(f"\nself-supervised fine-tuning of {start_model} on {args.train_pairs} unlabeled version-3 pairs "
          f"({h}x{w}, crops {args.crop_size[0]}x{args.crop_size[1]}, batch {args.batch_size}, lr {args.lr:g}"
          f"{''.join(f', {k} {v:g}' for k, v in objective.items())}); "
          f"{time.perf_counter() - t0:.0f} s this call\n")
    print("| steps | v3 held-out EPE (px) | v3 bad-2 (%) | v3 bad-3 (%) | v2 held-out EPE (px) | v2 bad-3 (%) |")
    print("|---|---|---|---|---|---|")
    for step in sorted(curve, key=int):
        v3, v2 = curve[step]["v3"], curve[step]["v2"]
        print(f"| {step} | {v3['epe']:.3f} | {v3['bad2']:.2f} | {v3['bad3']:.2f} | {v2['epe']:.3f} | {v2['bad3']:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
