"""Batching samples for a ``torch.utils.data.DataLoader``: :func:`collate` and :func:`worker_init_fn`."""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
import torch

__all__ = ["collate", "worker_init_fn"]

# ============================================================================================
# Collation
# ============================================================================================
def collate(samples: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Collate samples for a ``torch.utils.data.DataLoader``.

    Tensors are stacked (``[B, ...]``); strings and other values become lists.

    Raises:
        ValueError: samples with different keys, or tensors of different shapes (use a crop, or
            ``batch_size=1`` for full-size evaluation of varying sizes).
    """
    if not samples:
        raise ValueError("collate: empty batch")
    keys = list(samples[0].keys())
    for s in samples[1:]:
        if set(s.keys()) != set(keys):
            raise ValueError(f"collate: samples have different keys: {sorted(keys)} vs {sorted(s.keys())}")
    out: dict[str, Any] = {}
    for k in keys:
        values = [s[k] for s in samples]
        if isinstance(values[0], torch.Tensor):
            shapes = {tuple(v.shape) for v in values}
            if len(shapes) > 1:
                raise ValueError(
                    f"collate: {k!r} has different shapes in one batch {sorted(shapes)}; crop to a common "
                    "size or use batch_size=1"
                )
            out[k] = torch.stack(values)
        elif isinstance(values[0], np.ndarray):
            out[k] = torch.from_numpy(np.stack(values))
        elif isinstance(values[0], (bool, int, float)) and not isinstance(values[0], str):
            out[k] = torch.tensor(values)
        else:
            out[k] = list(values)
    return out


def worker_init_fn(worker_id: int) -> None:
    """DataLoader ``worker_init_fn``: one torch thread per worker (no oversubscription).

    OpenCV's thread pool is already off (see :mod:`sg_stereo.data`); do not call
    ``cv2.setNumThreads`` inside a forked worker: re-configuring a pool inherited from the parent
    deadlocks.
    """
    torch.set_num_threads(1)
