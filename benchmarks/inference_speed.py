"""Inference speed and memory of every backbone: the eager forward (the official network) against the
optimised path, and the SG configuration against the official one, side by side in one run.

    python benchmarks/inference_speed.py                 # 256x512 and 384x1248, every backbone
    python benchmarks/inference_speed.py --quick         # 128x256 (PSMNet 256x256), one repeat
    python benchmarks/inference_speed.py --profile       # plus a per-stage breakdown of the eager path

Every measurement runs in its own process (so that its peak RSS is its own), batch 1, float32, after
one warm-up pass; the time is the median of ``--repeats`` passes. Variants:

* ``eager``: ``model(left, right)`` of the official configuration (``d_ext=0``, trilinear, 192 px) with
  the deterministic reference weights of ``tests/reference`` -- the network the fidelity tests prove
  equal to the official code, i.e. the stand-in for the official implementation;
* ``eager-heap``: the same forward inside :func:`sg_stereo.cpu.retained_heap` (freed memory kept in the
  heap for the pass, then returned), to show how much of the optimised path's gain is that setting alone;
* ``optimized``: what ``StereoPredictor`` runs by default on the CPU:
  :func:`sg_stereo.optimization.optimize_for_inference` (BatchNorm folded, channels-last, every 3D
  convolution on oneDNN) and :meth:`SGStereoModel.disparity_and_uncertainty` (banded regression; it also
  returns the uncertainty, which ``eager`` does not compute), inside ``retained_heap``;
* ``sg-eager`` / ``sg-optimized``: the same with the SG configuration (bilinear, ``d_ext=16``: 56 bins
  instead of 48, regressed at 56 bins instead of 192);
* ``optimized-bf16`` (only where the CPU has native bf16): the optimised path in bfloat16;
* ``onnxruntime`` (when it is installed): the eager network exported with :func:`sg_stereo.export.to_onnx`
  at that size and run by ONNX Runtime on the CPU (export time not counted).

Printed per backbone and size: time, ratio to ``eager``, the forward's GFLOP (``benchmarks/flops.py``:
convolutions, matrix products and correlation volumes; the optimised variants compute the same network, so
they share their eager variant's count), the GFLOP/s reached and its fraction of the machine's practical
fp32 peak (the better of a 4096x4096 GEMM and a channels-last 32->32 3x3x3 Conv3d through torch, with the same
threads, measured again right before every timed pass; each pass's rate is divided by its own peak and the
median taken, since a shared machine's speed drifts within a run), peak RSS (of the warm-up pass, the same
forward, read before any peak measurement), and the max |disparity - eager| in px. With two or more sizes it
also prints the largest image that fits ``--memory-gb`` in one pass (peak RSS fitted linearly in the pixels).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))  # a checkout that was not pip-installed

from sg_stereo.cpu import cpu_has_native_bf16  # noqa: E402

BACKBONES = ("msnet2d", "gwcnet-g", "psmnet", "igev", "msnet3d")
VARIANTS = ("eager", "eager-heap", "optimized", "sg-eager", "sg-optimized")


def parse_size(text: str) -> tuple[int, int]:
    h, w = text.lower().split("x")
    return int(h), int(w)


# ------------------------------------------------------------------------------ worker (one process)


def build(backbone: str, variant: str, iters: int):
    import torch

    from sg_stereo import SGConfig, SGStereoModel
    from sg_stereo.convert import from_official

    sys.path.insert(0, str(REPO / "tests"))
    from helpers import reference_state_dict

    kwargs = {"valid_iters": iters} if backbone == "igev" else {}
    if variant.startswith("sg-"):
        torch.manual_seed(0)  # MSNet2D's SG weights have other shapes (its channels are the bins): random init
        model = SGStereoModel(SGConfig(backbone=backbone, **kwargs))
    else:
        model = from_official(backbone, reference_state_dict(backbone), **kwargs)
    return model.eval()


def count_worker(args: argparse.Namespace) -> None:
    """Print the FLOPs of one forward of ``args.variant``'s network (``eager`` or ``sg-eager``) at ``args.size``."""
    import torch

    from flops import count_flops

    model = build(args.backbone, args.variant, args.iters)
    h, w = args.size
    scale = 255.0 if model.config.normalization == "0-255" else 1.0
    x = torch.rand(1, 3, h, w) * scale
    print(json.dumps(count_flops(model, x, x)))


def worker(args: argparse.Namespace) -> None:
    import numpy as np
    import torch

    sys.path.insert(0, str(REPO / "benchmarks"))

    from sg_stereo.optimization import optimize_for_inference

    torch.set_num_threads(args.threads)
    model = build(args.backbone, args.variant, args.iters)
    if args.variant == "onnxruntime":
        from sg_stereo.export import to_onnx
        from sg_stereo.inference.onnx_backend import OnnxStereoModel

        onnx_path = Path(args.save).with_suffix(".onnx")
        to_onnx(model, onnx_path, *args.size, check=False)
        session = OnnxStereoModel(onnx_path, threads=args.threads)
    optimized = "optimized" in args.variant
    dtype = torch.bfloat16 if args.variant.endswith("bf16") else torch.float32
    if optimized:
        model = optimize_for_inference(model).to(dtype)
    h, w = args.size
    torch.manual_seed(1)
    scale = 255.0 if model.config.normalization == "0-255" else 1.0
    left, right = (torch.rand(1, 3, h, w) * scale).to(dtype), (torch.rand(1, 3, h, w) * scale).to(dtype)

    from sg_stereo.cpu import retained_heap

    def run():
        if args.variant == "onnxruntime":
            return torch.from_numpy(session(left.numpy(), right.numpy())[0])
        with retained_heap(optimized or args.variant == "eager-heap"):
            if optimized:
                return model.disparity_and_uncertainty(left, right)[0]
            return model(left, right).disparity

    from flops import machine_peak

    times, peaks = [], []
    with torch.inference_mode():
        disparity = run()  # warm-up: the same forward as the timed passes, and its peak RSS is the one reported
    peak_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # before the GEMMs below, whose buffers stay
    for _ in range(args.repeats):
        peaks.append(machine_peak(args.threads, repeats=2)["peak"])  # right before each pass: the machine drifts
        with torch.inference_mode():
            start = time.perf_counter()
            disparity = run()
            times.append(time.perf_counter() - start)
    np.save(args.save, disparity.float().numpy())
    print(json.dumps({"times": times, "machine_peaks": peaks, "peak_gb": peak_kb / 1024**2}))


def profile(backbone: str, size: tuple[int, int], threads: int, iters: int) -> list[tuple[str, float]]:
    """Seconds per top-level stage of the eager forward (forward hooks on the network's children; the
    rest -- cost volume, regression, glue -- is what the hooks do not cover)."""
    import torch

    torch.set_num_threads(threads)
    model = build(backbone, "eager", iters)
    h, w = size
    scale = 255.0 if model.config.normalization == "0-255" else 1.0
    left, right = torch.rand(1, 3, h, w) * scale, torch.rand(1, 3, h, w) * scale
    spent: dict[str, float] = {}
    starts: dict[str, float] = {}
    for name, child in model.backbone.named_children():
        child.register_forward_pre_hook(lambda m, i, name=name: starts.__setitem__(name, time.perf_counter()))
        child.register_forward_hook(lambda m, i, o, name=name: spent.__setitem__(name, spent.get(name, 0.0) + time.perf_counter() - starts[name]))
    with torch.inference_mode():
        model(left, right)
        spent.clear()
        start = time.perf_counter()
        model(left, right)
        total = time.perf_counter() - start
    rows = sorted(spent.items(), key=lambda kv: -kv[1])
    rows.append(("other (cost volume, regression, glue)", total - sum(spent.values())))
    rows.append(("total", total))
    return rows


# ------------------------------------------------------------------------------ driver


def measure(backbone: str, size: tuple[int, int], variant: str, args: argparse.Namespace, tmp: Path) -> dict:
    save = tmp / f"{backbone}_{size[0]}x{size[1]}_{variant}.npy"
    cmd = [sys.executable, __file__, "--worker", "--backbone", backbone, "--variant", variant, "--size",
           f"{size[0]}x{size[1]}", "--threads", str(args.threads), "--repeats", str(args.repeats),
           "--iters", str(args.iters), "--save", str(save)]
    proc = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "PYTHONWARNINGS": "ignore"})
    if proc.returncode:
        return {"error": proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else f"exit {proc.returncode}"}
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    result["median"] = statistics.median(result["times"])
    result["peak"] = statistics.median(result["machine_peaks"])
    result["save"] = save
    return result


def count(backbone: str, size: tuple[int, int], variant: str, args: argparse.Namespace) -> dict:
    cmd = [sys.executable, __file__, "--worker", "--count", "--backbone", backbone, "--variant", variant, "--size",
           f"{size[0]}x{size[1]}", "--iters", str(args.iters)]
    proc = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "PYTHONWARNINGS": "ignore"})
    if proc.returncode:
        return {}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="one small size, one repeat")
    p.add_argument("--sizes", nargs="+", type=parse_size, default=None, help="HxW sizes (default 256x512 384x1248)")
    p.add_argument("--backbones", nargs="+", default=list(BACKBONES), choices=BACKBONES)
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--iters", type=int, default=16, help="IGEV GRU iterations (the paper times 16)")
    p.add_argument("--profile", action="store_true", help="per-stage breakdown of the eager path at the largest size")
    p.add_argument("--memory-gb", type=float, default=8.0,
                   help="with two or more sizes: the largest image that fits this much memory in one pass (default 8)")
    p.add_argument("--no-bf16", action="store_true", help="skip the bf16 variant even on a CPU with native bf16")
    p.add_argument("--variants", nargs="+", default=None, help="measure only these variants (eager is always measured)")
    # worker mode (one measurement per process)
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--count", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--backbone", help=argparse.SUPPRESS)
    p.add_argument("--variant", help=argparse.SUPPRESS)
    p.add_argument("--size", type=parse_size, help=argparse.SUPPRESS)
    p.add_argument("--save", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.worker:
        sys.path.insert(0, str(REPO / "benchmarks"))
        count_worker(args) if args.count else worker(args)
        return 0

    import numpy as np

    sizes = args.sizes or ([(128, 256)] if args.quick else [(256, 512), (384, 1248)])
    if args.quick:
        args.repeats = 1
    variants = list(VARIANTS) + (["optimized-bf16"] if cpu_has_native_bf16() and not args.no_bf16 else [])
    try:
        import onnxruntime  # noqa: F401

        variants.append("onnxruntime")
    except ImportError:
        pass
    if args.variants:
        variants = ["eager"] + [v for v in variants if v in args.variants and v != "eager"]
    sys.path.insert(0, str(REPO / "benchmarks"))
    from flops import machine_peak

    from sg_stereo.cpu import cpu_flags, cpu_info

    peak = machine_peak(args.threads)
    isa = "AVX-512" if "avx512f" in cpu_flags() else ("AVX2" if "avx2" in cpu_flags() else "no AVX2")
    print(f"# inference speed: {cpu_info()[0]} ({isa}), batch 1, {args.threads} threads, median of {args.repeats} "
          f"after a warm-up, IGEV {args.iters} iterations; native bf16: {cpu_has_native_bf16()}")
    print(f"# practical fp32 peak at {args.threads} threads: 4096^2 GEMM {peak['gemm'] / 1e9:.1f} GFLOP/s, channels-last "
          f"Conv3d 32->32 3x3x3 on [1, 32, 48, 64, 128] {peak['conv3d'] / 1e9:.1f} GFLOP/s at the start; measured "
          "again right before every timed pass: 'of peak' is the median over the passes of each pass's rate "
          "against that peak, 'peak' the median of those peaks")
    print("| backbone | size | variant | time (s) | x eager | GFLOP | GFLOP/s | of peak | peak (GFLOP/s) | peak RSS (GB) | "
          "max abs d-disp to eager (px) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    summary = []
    with tempfile.TemporaryDirectory() as tmp:
        for backbone in args.backbones:
            for size in sizes:
                if backbone == "psmnet" and min(size) < 256:
                    size = (max(size[0], 256), max(size[1], 256))
                counts = {base: count(backbone, size, base, args).get("total") for base in ("eager", "sg-eager")
                          if any(v == base or v.startswith(base.replace("eager", "")) for v in variants)}
                results = {v: measure(backbone, size, v, args, Path(tmp)) for v in variants}
                eager = results["eager"]
                reference = np.load(eager["save"]) if "save" in eager else None
                for v, r in results.items():
                    if "error" in r:
                        print(f"| {backbone} | {size[0]}x{size[1]} | {v} | failed: {r['error']} | | | | | | | |")
                        continue
                    ratio = r["median"] / eager["median"] if "median" in eager else float("nan")
                    diff = "" if v.startswith("sg-") or reference is None else f"{np.abs(np.load(r['save']) - reference).max():.2e}"
                    flop = counts.get("sg-eager" if v.startswith("sg-") else "eager")
                    # each pass's rate against the peak measured right before it, the median over the passes
                    share = statistics.median(flop / t / p for t, p in zip(r["times"], r["machine_peaks"])) if flop else 0
                    rate = "" if not flop else f"{flop / r['median'] / 1e9:.1f} | {share:.0%}"
                    print(f"| {backbone} | {size[0]}x{size[1]} | {v} | {r['median']:.2f} | {ratio:.2f} | "
                          f"{'' if not flop else f'{flop / 1e9:.0f}'} | {rate or ' | '} | {r['peak'] / 1e9:.1f} | "
                          f"{r['peak_gb']:.2f} | {diff} |", flush=True)
                    summary.append({"backbone": backbone, "size": size, "variant": v, "seconds": r["median"],
                                    "ratio": ratio, "peak_gb": r["peak_gb"], "flops": flop,
                                    "machine_peak": r["peak"]})
    if len(sizes) > 1:
        print(f"\n## largest image in {args.memory_gb:g} GB in one pass (peak RSS linear in the pixel count, fitted on "
              "the sizes above; StereoPredictor(max_megapixels=...) tiles bound it: benchmarks/tiled_inference.py)")
        for backbone in args.backbones:
            for variant in ("eager", "optimized"):
                points = [(r["size"][0] * r["size"][1], r["peak_gb"]) for r in summary
                          if r["backbone"] == backbone and r["variant"] == variant]
                if len(points) < 2:
                    continue
                (p0, m0), (p1, m1) = points[0], points[-1]
                slope = (m1 - m0) / (p1 - p0)
                pixels = (args.memory_gb - m0) / slope + p0 if slope > 0 else float("inf")
                side = (pixels / 3.25) ** 0.5  # a KITTI-like aspect ratio, W = 3.25 H
                print(f"- {backbone} {variant}: {slope * 1e6:.2f} GB per megapixel; about {pixels / 1e6:.1f} MP, "
                      f"e.g. {int(side) // 32 * 32}x{int(side * 3.25) // 32 * 32}")
    if args.profile:
        size = max(sizes, key=lambda s: s[0] * s[1])
        for backbone in args.backbones:
            print(f"\n## eager {backbone} {size[0]}x{size[1]}: seconds per stage")
            for name, seconds in profile(backbone, size, args.threads, args.iters):
                print(f"- {name}: {seconds:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
