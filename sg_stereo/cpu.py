"""What this CPU is and whether it computes bfloat16 natively: the one place that reads ``/proc/cpuinfo``.

bf16 is fast only where the CPU has it in hardware (AVX512-BF16 or AMX-BF16); elsewhere oneDNN emulates it,
many times slower than float32 (about 20x on AVX2). ``StereoPredictor(dtype="auto")``, ``sg-stereo env`` and
the benchmarks all ask :func:`cpu_has_native_bf16`. Imports neither torch nor the rest of the package.
"""

from __future__ import annotations

import platform
from typing import Optional

__all__ = ["BF16_FLAGS", "cpu_flags", "cpu_has_native_bf16", "cpu_info"]

#: The CPU flags (as Linux names them) of native bfloat16 arithmetic.
BF16_FLAGS = frozenset({"avx512_bf16", "amx_bf16"})


def cpu_info(cpuinfo: str = "/proc/cpuinfo") -> tuple[str, frozenset[str]]:
    """The CPU's model name and its feature flags (empty where there is no ``/proc/cpuinfo``)."""
    name, flags = "", frozenset()
    try:
        with open(cpuinfo) as f:
            for line in f:
                key, _, value = line.partition(":")
                key = key.strip()
                if key == "model name" and not name:
                    name = value.strip()
                elif key in ("flags", "Features") and not flags:
                    flags = frozenset(value.split())
    except OSError:
        pass
    return name or platform.processor() or platform.machine() or "unknown", flags


def cpu_flags() -> frozenset[str]:
    return cpu_info()[1]


def cpu_has_native_bf16(flags: Optional[frozenset[str]] = None) -> bool:
    """Whether this CPU (or one with ``flags``) computes bfloat16 natively. Not Linux: ``False``, the safe
    answer (float32)."""
    return bool(BF16_FLAGS & (cpu_flags() if flags is None else flags))
