"""Floating-point operations of a forward pass, and the machine's practical fp32 peak, for
``benchmarks/inference_speed.py``.

* :func:`count_flops`: ``torch.utils.flop_counter.FlopCounterMode`` counts the convolutions (2D, 3D,
  transposed) and matrix products, 2 FLOPs per multiply-add. The group-wise correlation volumes (GwcNet-g,
  MSNet3D, IGEV) are elementwise products and means, which it does not see: :func:`counting_cost_volumes`
  adds them, ``2 * B * C * N * h * w`` per volume (one multiply and one add per feature channel, bin and
  position). PSMNet's concatenation volume and MSNet2D's interlacing move data without arithmetic; their
  learned reductions are convolutions and are counted. Normalisation, activations, softmax and the
  regression are left out (memory-bound and a few percent of the FLOPs).
* :func:`machine_peak`: what torch reaches on this CPU with ``threads`` threads on two large compute-bound
  kernels, a 4096x4096 fp32 GEMM and a channels-last 32->32 3x3x3 ``Conv3d`` on ``[1, 32, 48, 64, 128]``
  (a GwcNet-g aggregation layer at 256x512): the better of the two is the peak the rows are compared with.

``tests/test_flops.py`` checks the counts by hand on one layer of each kind.
"""

from __future__ import annotations

import contextlib
import time
from typing import Iterator

import torch
from torch.utils.flop_counter import FlopCounterMode


@contextlib.contextmanager
def counting_cost_volumes(counter: dict) -> Iterator[dict]:
    """While active, every group-wise correlation volume built by a backbone adds its FLOPs to
    ``counter["cost_volume"]`` (the backbones import ``gwc_volume`` by name: it is wrapped in each): one
    product and one sum per channel at every column that has a partner, ``2 * B * C * h * (w - |s|)`` for
    each shift ``s`` (the columns without one are zeros, not computed)."""
    import sg_stereo.backbones.igev as igev
    import sg_stereo.backbones.layers as layers

    counter.setdefault("cost_volume", 0)
    originals = {}
    for module in (layers, igev):
        original = module.gwc_volume

        def wrapped(left, right, num_bins, num_groups, shift0=0, *args, _original=original, **kwargs):
            b, c, h, w = left.shape
            overlap = sum(max(w - abs(shift0 + i), 0) for i in range(num_bins))
            counter["cost_volume"] += 2 * b * c * h * overlap
            return _original(left, right, num_bins, num_groups, shift0, *args, **kwargs)

        originals[module] = original
        module.gwc_volume = wrapped
    try:
        yield counter
    finally:
        for module, original in originals.items():
            module.gwc_volume = original


def count_flops(model: torch.nn.Module, left: torch.Tensor, right: torch.Tensor) -> dict:
    """FLOPs of ``model(left, right)``: ``{"total", "conv_and_matmul", "cost_volume", "by_op"}``."""
    counter: dict = {}
    with torch.no_grad(), counting_cost_volumes(counter), FlopCounterMode(display=False) as mode:
        model(left, right)
    by_op = {getattr(op, "__name__", str(op)): int(n) for op, n in mode.get_flop_counts().get("Global", {}).items()}
    dense = int(mode.get_total_flops())
    return {"total": dense + counter["cost_volume"], "conv_and_matmul": dense, "cost_volume": counter["cost_volume"],
            "by_op": by_op}


def _best_rate(fn, flops: float, repeats: int) -> float:
    fn()  # warm-up
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return flops / best


def machine_peak(threads: int, repeats: int = 3) -> dict:
    """Practical fp32 peak (FLOP/s) of torch on this CPU: ``{"gemm", "conv3d", "peak"}``."""
    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        with torch.no_grad():
            n = 4096
            a, b = torch.randn(n, n), torch.randn(n, n)
            gemm = _best_rate(lambda: torch.mm(a, b), 2.0 * n ** 3, repeats)
            x = torch.randn(1, 32, 48, 64, 128).contiguous(memory_format=torch.channels_last_3d)
            conv = torch.nn.Conv3d(32, 32, 3, padding=1, bias=False).to(memory_format=torch.channels_last_3d)
            conv_flops = 2.0 * 32 * 32 * 27 * 48 * 64 * 128
            conv3d = _best_rate(lambda: conv(x), conv_flops, repeats)
    finally:
        torch.set_num_threads(previous)
    return {"gemm": gemm, "conv3d": conv3d, "peak": max(gemm, conv3d)}
