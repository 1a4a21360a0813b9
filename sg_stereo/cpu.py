"""What this CPU is and whether it computes bfloat16 natively: the one place that reads ``/proc/cpuinfo``.

bf16 is fast only where the CPU has it in hardware (AVX512-BF16 or AMX-BF16); elsewhere oneDNN emulates it,
many times slower than float32 (about 20x on AVX2). ``StereoPredictor(dtype="auto")``, ``sg-stereo env`` and
the benchmarks all ask :func:`cpu_has_native_bf16`.

It also holds :func:`retained_heap`, the one place that talks to the C library's allocator: a forward
pass at stereo sizes allocates and frees hundreds of tensors of tens to hundreds of MB, and glibc serves
each of those with a fresh ``mmap`` whose pages the kernel zeroes on first touch and unmaps on ``free``.
Inside :func:`retained_heap` they come from the heap instead, and a freed block is reused by the next
allocation. Imports neither torch nor the rest of the package.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import platform
import threading
from typing import Iterator, Optional

__all__ = ["BF16_FLAGS", "cpu_flags", "cpu_has_native_bf16", "cpu_info", "retained_heap"]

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


# glibc's mallopt parameters (malloc.h) and its defaults where the environment sets none.
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD, _M_MMAP_MAX = -1, -3, -4
_DEFAULT_TRIM_THRESHOLD = 128 * 1024
_DEFAULT_MMAP_MAX = 65536
# The ceiling glibc's own dynamic mmap threshold rises to on 64-bit systems (DEFAULT_MMAP_THRESHOLD_MAX).
_MMAP_THRESHOLD_CEILING = 32 * 1024 * 1024
_heap_lock = threading.Lock()
_heap_depth = 0


def _glibc():
    """The process's C library when it is glibc with ``mallopt``/``malloc_trim``, else ``None``."""
    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return None
    try:
        libc = ctypes.CDLL(None)
        libc.mallopt.argtypes, libc.mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
        libc.malloc_trim.argtypes, libc.malloc_trim.restype = [ctypes.c_size_t], ctypes.c_int
    except (OSError, AttributeError):
        return None
    return libc


def _env_int(name: str, default: int) -> int:
    try:
        return int(os.environ[name])
    except (KeyError, ValueError):
        return default


@contextlib.contextmanager
def retained_heap(enabled: bool = True) -> Iterator[bool]:
    """Keep freed memory in the process heap for the duration of the block; yields whether it applies.

    On Linux with glibc: inside the block ``malloc`` takes every allocation, however large, from the heap
    (``M_MMAP_MAX = 0``) and keeps what is freed (``M_TRIM_THRESHOLD`` at its maximum), so the second and
    later tensors of a size reuse pages that are already mapped. On leaving, the free memory goes back to
    the kernel (``malloc_trim(0)``) and large allocations are ``mmap``-ed again: with ``MALLOC_MMAP_MAX_`` /
    ``MALLOC_TRIM_THRESHOLD_`` / ``MALLOC_MMAP_THRESHOLD_`` from the environment where they are set, else
    glibc's defaults (the mmap threshold at the 32 MiB that glibc's own adjustment rises to, since setting
    any of these stops that adjustment). The memory a forward pass holds at its peak is the same; what
    changes is the kernel work per allocation (``docs/performance.md`` measures it: 0.67-0.80x the time of
    a PSMNet pass at 256x832 on a 2-core AMD EPYC).

    Blocks may nest and may run in several threads: the setting is the process's, applied by the first
    block to enter and restored by the last to leave. Elsewhere (another C library, macOS, Windows, or
    ``enabled=False``) it does nothing and yields ``False``.
    """
    global _heap_depth
    libc = _glibc() if enabled else None
    if libc is None:
        yield False
        return
    with _heap_lock:
        if _heap_depth == 0:
            libc.mallopt(_M_MMAP_MAX, 0)
            libc.mallopt(_M_TRIM_THRESHOLD, 2**31 - 1)
        _heap_depth += 1
    try:
        yield True
    finally:
        with _heap_lock:
            _heap_depth -= 1
            if _heap_depth == 0:
                libc.mallopt(_M_TRIM_THRESHOLD, _env_int("MALLOC_TRIM_THRESHOLD_", _DEFAULT_TRIM_THRESHOLD))
                libc.mallopt(_M_MMAP_THRESHOLD, _env_int("MALLOC_MMAP_THRESHOLD_", _MMAP_THRESHOLD_CEILING))
                libc.mallopt(_M_MMAP_MAX, _env_int("MALLOC_MMAP_MAX_", _DEFAULT_MMAP_MAX))
                libc.malloc_trim(0)
