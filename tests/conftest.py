"""pytest fixtures shared by every test module (helper functions live in ``tests/helpers.py``)."""

from __future__ import annotations

import pytest
import torch

from helpers import torch_threads


@pytest.fixture(autouse=True)
def _seeded():
    """Every test starts from the same global RNG state."""
    torch.manual_seed(0)
    yield


@pytest.fixture(scope="module")
def single_thread():
    """One intra-op thread for a whole test module (``pytestmark = pytest.mark.usefixtures("single_thread")``):
    on a small CPU shared with other processes, multi-threaded small convolutions mostly wait on each other."""
    with torch_threads(1):
        yield
