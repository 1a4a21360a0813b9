"""``sg-stereo env [--json]``: versions, torch threads, the CPU (does it compute bf16 natively?) and CUDA, for
bug reports."""

from __future__ import annotations

import importlib.metadata
import os
import platform
from typing import Optional, Sequence

from .base import ArgumentParser, command, prog

SUMMARY = "print versions, threads, CPU (fast bf16?) and CUDA, for bug reports"


def version(dist: str) -> Optional[str]:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return None


def environment() -> dict[str, object]:
    """What ``sg-stereo env`` prints, as a dict."""
    import torch

    versions = {label: version(dist) for label, dist in (
        ("sg_stereo", "sg-stereo"), ("torch", "torch"), ("transformers", "transformers"), ("accelerate", "accelerate"),
        ("datasets", "datasets"), ("numpy", "numpy"), ("opencv", "opencv-python-headless"), ("onnx", "onnx"),
        ("onnxruntime", "onnxruntime"), ("gradio", "gradio"))}
    if versions["opencv"] is None:
        try:
            import cv2

            versions["opencv"] = cv2.__version__
        except ImportError:
            pass
    from ..cpu import BF16_FLAGS, cpu_info

    name, flags = cpu_info()
    bf16_flags = sorted(flags & BF16_FLAGS)
    try:
        capability = torch.backends.cpu.get_cpu_capability()
    except AttributeError:
        capability = "unknown"
    cuda = torch.cuda.is_available()
    return {
        "versions": {k: v for k, v in versions.items() if v is not None or k not in ("onnx", "onnxruntime", "gradio")},
        "python": platform.python_version(),
        "platform": platform.platform(),
        "cpu": name,
        "cpu_cores": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
        "cpu_capability": capability,
        "bf16_cpu_flags": bf16_flags,
        "fast_bf16_cpu": bool(bf16_flags),  # sg_stereo.cpu.cpu_has_native_bf16, what dtype="auto" follows
        "mkldnn": torch.backends.mkldnn.is_available(),
        "cuda_available": cuda,
        "cuda_devices": [torch.cuda.get_device_name(i) for i in range(torch.cuda.device_count())] if cuda else [],
        "cuda_version": torch.version.cuda,
    }


def format_environment(env: dict) -> str:
    lines = [f"{k:<16}{v if v is not None else 'not installed'}" for k, v in env["versions"].items()]
    fast = env["fast_bf16_cpu"]
    lines += [
        f"{'python':<16}{env['python']} ({env['platform']})",
        f"{'cpu':<16}{env['cpu']} ({env['cpu_cores']} logical cores)",
        f"{'torch threads':<16}{env['torch_threads']}",
        f"{'cpu capability':<16}{env['cpu_capability']} (mkldnn {'on' if env['mkldnn'] else 'off'})",
        f"{'bf16 on cpu':<16}" + (f"fast (native: {', '.join(env['bf16_cpu_flags'])})" if fast else
                                  "slow (no avx512_bf16 / amx_bf16: emulated, about 20x slower than float32; use float32)"),
        f"{'cuda':<16}" + (f"available: {', '.join(env['cuda_devices'])} (CUDA {env['cuda_version']})"
                           if env["cuda_available"] else "not available"),
    ]
    return "\n".join(lines)


@command
def main(argv: Optional[Sequence[str]] = None) -> int:
    """``sg-stereo env [--json]``."""
    parser = ArgumentParser(prog=prog("env"), description=SUMMARY)
    parser.add_argument("--json", action="store_true", help="print a JSON object instead of a table")
    args = parser.parse_args(argv)
    env = environment()
    if args.json:
        import json

        print(json.dumps(env, indent=2))
    else:
        print(format_environment(env))
    return 0
