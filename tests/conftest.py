"""Fixtures shared by several test modules."""

from __future__ import annotations

from collections.abc import Iterator

import numba
import pytest
import torch


@pytest.fixture(scope="module")
def single_threaded() -> Iterator[None]:
    """One torch and one Numba thread for a module: deterministic, and much faster on a busy
    2-core machine (OpenMP barriers of 2 threads on oversubscribed cores cost ~100x); the previous
    thread counts are restored afterwards. Use with ``pytestmark = pytest.mark.usefixtures(...)``.
    """
    torch_threads, numba_threads = torch.get_num_threads(), numba.get_num_threads()
    torch.set_num_threads(1)
    numba.set_num_threads(1)
    yield
    torch.set_num_threads(torch_threads)
    numba.set_num_threads(numba_threads)
