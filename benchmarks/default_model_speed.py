#!/usr/bin/env python
"""Time the default predictor on Middlebury Motorcycle (500x741) for several models, side by side.

    python benchmarks/default_model_speed.py --models reference pretrained/sg-stereo-synthetic

Each model runs in its own process (so its peak RSS is its own): ``StereoPredictor(model,
dtype=torch.float32)`` -- the default path, optimised, float32 --, one warm-up call, then ``--repeats``
timed calls of ``predict(left, right)``; the processes alternate round by round (``--rounds``) so that a
machine's drift falls on every model alike, and the median over all timed calls is reported. ``reference``
is a random-init model of the configuration shipped before the 192 px range (SG-GwcNet-g, max_disp 96,
d_ext 16): weights do not change speed, so it stands for that model. Ratios are to the first model. A model
written ``MODEL@S`` runs with ``StereoPredictor(..., input_scale=S)`` (the pair resized by ``S`` before the network):

    python benchmarks/default_model_speed.py --models reference pretrained/sg-stereo-synthetic pretrained/sg-stereo-synthetic@1.5
"""

from __future__ import annotations

import argparse
import json
import platform
import re
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

REFERENCE = {"backbone": "gwcnet-g", "max_disp": 96, "d_ext": 16}


def split_spec(spec: str) -> tuple[str, float | str]:
    """``"MODEL@S"`` -> ``("MODEL", S)``, ``"MODEL@auto"`` -> ``("MODEL", "auto")``; a spec without a numeric or
    ``auto`` suffix after ``@`` has input scale 1."""
    model, sep, scale = spec.rpartition("@")
    if sep and scale == "auto":
        return model, scale
    if sep and re.fullmatch(r"\d+(\.\d+)?", scale):
        return model, float(scale)
    return spec, 1.0


def worker_spec(spec: str) -> str:
    """``spec`` as a worker process (which runs in ``benchmarks/``) must be given it: a model folder made absolute
    (a path relative to the caller's directory would be looked for in ``benchmarks/``, then on the Hub)."""
    model, scale = split_spec(spec)
    if model == "reference":
        return spec
    return str(Path(model).resolve()) + (f"@{scale}" if scale != 1.0 else "")


def worker(model_spec: str, repeats: int, threads: int) -> None:
    import torch

    from middlebury_motorcycle import load_motorcycle
    from sg_stereo import SGConfig, SGStereoModel, StereoPredictor

    torch.set_num_threads(threads)
    model_spec, input_scale = split_spec(model_spec)
    if model_spec == "reference":
        torch.manual_seed(0)
        model = SGStereoModel(SGConfig(**REFERENCE))
    else:
        model = SGStereoModel.from_pretrained(model_spec)
    predictor = StereoPredictor(model, dtype=torch.float32, input_scale=input_scale)
    left, right, _ = load_motorcycle()
    predictor.predict(left, right)  # warm-up (builds the optimised network)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        predictor.predict(left, right)
        times.append(time.perf_counter() - start)
    peak_gb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2
    print(json.dumps({"times": times, "peak_gb": peak_gb, "max_disp": model.config.max_disp,
                      "backbone": model.config.backbone}))


def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--models", nargs="+", default=["reference", "pretrained/sg-stereo-synthetic"],
                   help="'reference' or save_pretrained directories (ratios are to the first)")
    p.add_argument("--rounds", type=int, default=2, help="alternating rounds, one process per model each")
    p.add_argument("--repeats", type=int, default=2, help="timed calls per process after one warm-up")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.worker is not None:
        worker(args.worker, args.repeats, args.threads)
        return
    for spec in args.models:
        m, scale = split_spec(spec)
        if m != "reference" and not (Path(m) / "config.json").is_file():
            p.error(f"{m} is neither 'reference' nor a save_pretrained directory")
        from sg_stereo.inference.predictor import check_input_scale

        try:
            check_input_scale(scale)
        except ValueError as e:
            p.error(f"{spec}: the input scale after '@': {e}")
    if args.rounds < 1 or args.repeats < 1:
        p.error("--rounds and --repeats must be >= 1")
    results = {m: {"times": [], "peak_gb": 0.0} for m in args.models}
    for _ in range(args.rounds):
        for m in args.models:
            cmd = [sys.executable, __file__, "--worker", worker_spec(m), "--repeats", str(args.repeats), "--threads", str(args.threads)]
            out = subprocess.run(cmd, check=True, capture_output=True, text=True, cwd=REPO / "benchmarks").stdout
            r = json.loads(out.strip().splitlines()[-1])
            results[m]["times"] += r["times"]
            results[m]["peak_gb"] = max(results[m]["peak_gb"], r["peak_gb"])
            results[m].update(max_disp=r["max_disp"], backbone=r["backbone"])
    base = statistics.median(results[args.models[0]]["times"])
    print(f"Motorcycle 500x741, default predictor, float32, {args.threads} threads, {cpu_name()}; "
          f"median of {args.rounds} x {args.repeats} calls")
    print("| model | backbone | range (px) | time (s) | x first | peak RSS (GB) |")
    print("|---|---|---|---|---|---|")
    for m, r in results.items():
        t = statistics.median(r["times"])
        r.update(median_s=t, ratio=t / base)
        print(f"| {m} | {r['backbone']} | {r['max_disp']} | {t:.2f} | {t / base:.2f} | {r['peak_gb']:.2f} |")
    if args.json:
        args.json.write_text(json.dumps({"cpu": cpu_name(), "threads": args.threads, "results": results}, indent=2))


if __name__ == "__main__":
    main()
