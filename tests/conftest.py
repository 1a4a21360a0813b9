"""pytest fixtures shared by every test module (helper functions live in ``tests/helpers.py``)."""

from __future__ import annotations

import pytest
import torch

from helpers import torch_threads


@pytest.fixture(autouse=True)
def _seeded_and_threads_kept():
    """Every test starts from the same global RNG state, and leaves torch's thread count as it found it
    (a test that changes it fails here: later tests would compute with another thread count)."""
    torch.manual_seed(0)
    before = torch.get_num_threads()
    yield
    after = torch.get_num_threads()
    if after != before:
        torch.set_num_threads(before)
        pytest.fail(f"the test left torch's intra-op thread count at {after} (it was {before}): "
                    "use helpers.torch_threads, which restores it")


@pytest.fixture(scope="module")
def single_thread():
    """One intra-op thread for a whole test module (``pytestmark = pytest.mark.usefixtures("single_thread")``):
    on a small CPU shared with other processes, multi-threaded small convolutions mostly wait on each other."""
    with torch_threads(1):
        yield
