"""Ctrl-C: held back while a group of files is written, so an interrupted command leaves them
all from the same moment; and recognised in the form it takes when it lands inside a Numba
kernel, a SystemError ("returned a result with an exception set") caused by it."""

from __future__ import annotations

import contextlib
import signal
import sys
import threading
from collections.abc import Iterator

INTERRUPTED_STATUS = 130  # a command ended by Ctrl-C, as shells report SIGINT


def interrupted_exit() -> int:
    """Says that the command was interrupted, in its one line on stderr; its exit status."""
    print("lpac-physics: interrupted", file=sys.stderr)
    return INTERRUPTED_STATUS


@contextlib.contextmanager
def deferred_interrupt() -> Iterator[None]:
    """Holds back SIGINT until the block is done, then raises KeyboardInterrupt; a no-op outside
    the main thread (where Python delivers signals)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: caught.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if caught:
        raise KeyboardInterrupt


def is_interrupt(err: BaseException) -> bool:
    """Whether ``err`` is a KeyboardInterrupt or was caused by one."""
    seen: set[int] = set()
    cause: BaseException | None = err
    while cause is not None and id(cause) not in seen:
        if isinstance(cause, KeyboardInterrupt):
            return True
        seen.add(id(cause))
        cause = cause.__cause__ or cause.__context__
    return False
