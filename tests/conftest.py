"""Fixtures shared by several test modules."""

from __future__ import annotations

import signal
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


@pytest.fixture(scope="session", autouse=True)
def deliverable_ctrl_c() -> Iterator[None]:
    """Ctrl-C (SIGINT) reaches the tests and the commands they start, however pytest was launched.

    A shell starts background jobs with SIGINT ignored, and an ignored signal stays ignored across
    exec, so every command a test starts would ignore it too and the Ctrl-C tests would fail. A
    handled signal is reset to the default at exec, so installing Python's handler here is enough.
    """
    previous = signal.getsignal(signal.SIGINT)
    if previous is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


@pytest.fixture(autouse=True)
def ctrl_c_left_deliverable() -> Iterator[None]:
    """Fails a test that leaves SIGINT blocked or ignored in this (pytest's main) thread, and
    puts it right for the next. A blocked mask and an ignored disposition both pass on to every
    process started from here, so a later test's command would never see its Ctrl-C (serve,
    started by test_mavlink_fly, once sat 60 s in its select loop after one)."""
    yield
    blocked = signal.SIGINT in signal.pthread_sigmask(signal.SIG_BLOCK, [])
    handler = signal.getsignal(signal.SIGINT)
    if blocked:
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    if handler is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    assert not blocked and handler is not signal.SIG_IGN, (
        f"this test left SIGINT {'blocked' if blocked else 'ignored'} in pytest's main thread")
