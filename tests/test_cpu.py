"""``sg_stereo.cpu``: the heap setting the optimised CPU path runs under (``retained_heap``).

Each check runs in a fresh interpreter: page-fault counts depend on the heap's history. In a process that
has run the rest of the suite, a free hole of 64 MB or more that earlier allocations left inside the heap
serves the test's buffers without a fresh mapping, so even "outside the block" only the first pass faults
(seen once in CI: 16389 faults for five 64 MB passes).
"""

from __future__ import annotations

import ctypes
import os
import resource
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from sg_stereo.cpu import _glibc, retained_heap

pytestmark = pytest.mark.skipif(_glibc() is None, reason="retained_heap acts only with glibc")

MB = 1024 * 1024


def _faults_of(passes: int, nbytes: int = 64 * MB) -> int:
    """Minor page faults of allocating, touching and freeing one ``nbytes`` buffer ``passes`` times."""
    start = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    libc = _glibc()
    libc.malloc.argtypes, libc.malloc.restype = [ctypes.c_size_t], ctypes.c_void_p
    libc.free.argtypes, libc.free.restype = [ctypes.c_void_p], None
    for _ in range(passes):
        buffer = libc.malloc(nbytes)  # the C allocator itself, as torch's CPU tensors use it
        ctypes.memset(buffer, 1, nbytes)
        libc.free(buffer)
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - start


def _rss_mb() -> float:
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("VmRSS")) / 1024


def _in_fresh_process(check: str) -> None:
    """Run the function ``check`` of this file in a new interpreter (its assertion, if any, is the failure)."""
    repo = str(Path(__file__).resolve().parents[1])
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in (repo, os.environ.get("PYTHONPATH")) if p))
    code = "import runpy, sys; runpy.run_path(sys.argv[1])[sys.argv[2]]()"
    proc = subprocess.run([sys.executable, "-c", code, __file__, check], capture_output=True, text=True, env=env,
                          timeout=300, check=False)
    assert proc.returncode == 0, f"{check} failed in a fresh process:\n{proc.stderr[-3000:]}"


def test_retained_heap_reuses_freed_pages_and_returns_them_on_exit():
    _in_fresh_process("check_reuse_and_return")


def test_retained_heap_nests_and_spans_threads():
    _in_fresh_process("check_nesting_and_threads")


def check_reuse_and_return():
    """Outside the block every 64 MB buffer is a fresh mapping (about 16k page faults each); inside it the
    second and later ones reuse the first one's pages; leaving the block gives the memory
    back and the next buffers are fresh mappings again."""
    pages = 64 * MB // resource.getpagesize()
    outside = _faults_of(5)
    assert outside > 4 * pages  # the default: every pass maps and faults its pages anew
    with retained_heap() as applied:
        assert applied
        _faults_of(1)  # the heap grows once
        rss_inside = _rss_mb()
        inside = _faults_of(5)
    assert inside < pages // 2, (inside, outside)
    assert _rss_mb() < rss_inside - 32  # malloc_trim gave the freed 64 MB back
    assert _faults_of(4) > 2 * pages  # and large buffers are mapped afresh again


def check_nesting_and_threads():
    """The setting is the process's: it holds until the last of several overlapping blocks (nested, or in
    other threads) leaves, and ``enabled=False`` leaves it alone."""
    pages = 64 * MB // resource.getpagesize()
    entered, release = threading.Event(), threading.Event()

    def other_thread():
        with retained_heap():
            entered.set()
            release.wait(30)

    thread = threading.Thread(target=other_thread)
    with retained_heap():
        with retained_heap():
            pass
        thread.start()
        entered.wait(30)
    # the main thread's block has ended; the other thread's still holds the setting
    _faults_of(1)
    assert _faults_of(4) < pages // 2
    release.set()
    thread.join(30)
    assert _faults_of(4) > 2 * pages
    with retained_heap(enabled=False) as applied:
        assert not applied
        assert _faults_of(4) > 2 * pages
