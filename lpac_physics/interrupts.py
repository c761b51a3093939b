"""Ctrl-C: held back while a group of files is written, so an interrupted command leaves them
all from the same moment; held back while a module is being imported, where a KeyboardInterrupt
is lost; and recognised in the form it takes when it lands inside a Numba kernel, a SystemError
("returned a result with an exception set") caused by it."""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
from collections.abc import Iterator
from types import FrameType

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


RESEND_S = 0.05  # how soon a SIGINT held back during an import is sent again


def _inside_import(frame: FrameType | None) -> bool:
    while frame is not None:
        if frame.f_code.co_filename.startswith("<frozen importlib"):
            return True
        frame = frame.f_back
    return False


class _HeldSigint:
    """A SIGINT held back during an import, and the timer that sends it again."""

    def __init__(self) -> None:
        self.held = False
        self.closing = False  # the block is ending: only record
        self.timer: threading.Timer | None = None

    def resend(self) -> None:  # on the timer's thread
        self.timer = None
        if self.held:
            self.held = False  # the handler holds it again if the import is still running
            os.kill(os.getpid(), signal.SIGINT)

    def hold(self) -> None:
        self.held = True
        if self.timer is None:  # one resend at a time, however many SIGINTs come meanwhile
            timer = threading.Timer(RESEND_S, self.resend)
            timer.daemon = True
            try:
                timer.start()
            except RuntimeError:  # no thread to be had: it is raised when the block ends
                return
            self.timer = timer

    def stop(self) -> None:
        timer = self.timer
        if timer is not None:
            timer.cancel()
            timer.join()


@contextlib.contextmanager
def interrupts_outside_imports() -> Iterator[None]:
    """A command's SIGINT handler: KeyboardInterrupt as Python's own handler raises it, except
    while a module is being imported. Raised inside the import machinery it can land in a
    weak-reference callback of a module lock, where Python prints "Exception ignored" and drops
    it (a ``train`` then ran on through its epochs), or leave a module half imported; so there
    the SIGINT is held back and sent again ``RESEND_S`` later, until it lands outside the import.
    One still held when the block ends is raised then. A no-op where SIGINT is not Python's
    default handler (ignored, as for a shell's background job, or handled by the embedding
    program) and outside the main thread (where Python delivers signals)."""
    if (threading.current_thread() is not threading.main_thread()
            or signal.getsignal(signal.SIGINT) is not signal.default_int_handler):  # fmt: skip
        yield
        return
    state = _HeldSigint()

    def handle(signum: int, frame: FrameType | None) -> None:
        if state.closing:
            state.held = True
        elif _inside_import(frame):
            state.hold()
        else:
            state.held = False
            state.stop()
            raise KeyboardInterrupt

    signal.signal(signal.SIGINT, handle)
    try:
        yield
    finally:
        state.closing = True
        state.stop()
        # a SIGINT the timer sent before it stopped is handled here, while still closing
        signal.signal(signal.SIGINT, signal.default_int_handler)
    if state.held:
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
