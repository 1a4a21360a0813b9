"""Torch's intra-op thread count for one block of code: :func:`torch_threads`."""

from __future__ import annotations

import contextlib
from typing import Iterator, Optional

import torch

__all__ = ["torch_threads"]


@contextlib.contextmanager
def torch_threads(n: Optional[int]) -> Iterator[None]:
    """Run a block with ``n`` intra-op threads (``None`` or 0: leave the count as it is), then restore the
    previous count. Library entry points that take a thread count and may be called in-process (training,
    the benchmarks) use it, so that a caller's later computations keep their own thread count."""
    before = torch.get_num_threads()
    if n:
        torch.set_num_threads(int(n))
    try:
        yield
    finally:
        torch.set_num_threads(before)
