"""Pluggable parallel map for embarrassingly parallel jobs (data generation, evaluation).

A ``ParallelMap`` takes a picklable top-level function and a list of tasks and yields
``(index, result)`` as results complete, in any order. ``SerialMap`` runs in-process;
``ProcessMap`` uses worker processes on this machine (spawned, so Numba's and PyTorch's threads
are never forked); ``ray_map.RayMap`` Ray tasks, on a cluster or on this machine.

Ctrl-C: a terminal sends SIGINT to the whole process group. Workers ignore it, since one that
is idle or unpickling its next task would die with a traceback of its own; the parent gets
the KeyboardInterrupt and stops the workers itself. Workers are spawned with SIGINT blocked
(the mask survives exec) until their initializer ignores it, so none is caught starting up.
On Linux a worker dies with its parent, however the parent dies (``_die_with``).
"""

from __future__ import annotations

import ctypes
import multiprocessing
import os
import signal
import sys
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from contextlib import contextmanager
from typing import Any, Protocol, TypeVar

T = TypeVar("T")
R = TypeVar("R")


class ParallelMap(Protocol):
    def __call__(self, fn: Callable[[T], R], tasks: Sequence[T]) -> Iterator[tuple[int, R]]: ...


class SerialMap:
    """In this process, in order."""

    def __call__(self, fn: Callable[[T], R], tasks: Sequence[T]) -> Iterator[tuple[int, R]]:
        for i, task in enumerate(tasks):
            yield i, fn(task)

    def __repr__(self) -> str:
        return "SerialMap()"


@contextmanager
def sigint_blocked() -> Iterator[None]:
    """SIGINT blocked in this thread meanwhile: a process spawned here starts with it blocked
    (the mask survives exec) and can ignore it (``ignore_sigint``) before one arrives. A Ctrl-C
    meanwhile is taken by another thread of this process, or raised here right after."""
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


def ignore_sigint() -> None:
    """In a child started under ``sigint_blocked``: ignore Ctrl-C from now on (its parent
    handles it and stops the child), then unblock SIGINT."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


def _die_with(parent_pid: int) -> None:
    """On Linux this process is killed when its parent dies, even by kill -9 or the OOM killer
    (``prctl(PR_SET_PDEATHSIG)``), so no worker outlives the job; and it exits now if the
    parent is already gone."""
    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL))
        except (OSError, AttributeError):  # no prctl here: the parent's cleanup still runs
            pass
    if os.getppid() != parent_pid:
        os._exit(1)


_PR_SET_PDEATHSIG = 1  # linux/prctl.h


def _worker_setup(parent_pid: int) -> None:
    _die_with(parent_pid)
    ignore_sigint()  # the parent handles Ctrl-C (module docstring)
    os.environ["NUMBA_NUM_THREADS"] = "1"
    os.environ["OMP_NUM_THREADS"] = "1"
    import torch

    torch.set_num_threads(1)


def _stop_workers(pool: ProcessPoolExecutor) -> None:
    """Terminates the pool's processes: they ignore SIGINT, and a running task would otherwise
    finish before ``shutdown`` returns. (``ProcessPoolExecutor.terminate_workers`` is 3.14+.)"""
    for process in list((pool._processes or {}).values()):
        process.terminate()


def _submit_blocking_sigint(pool: ProcessPoolExecutor, fn: Callable[[T], R], task: T) -> Future[R]:
    """``pool.submit``, which spawns any missing worker, under ``sigint_blocked``."""
    with sigint_blocked():
        return pool.submit(fn, task)


class ProcessMap:
    """``workers`` spawned processes, each single-threaded; at most 2 tasks queued per worker so
    an interrupt loses little work."""

    def __init__(self, workers: int) -> None:
        if workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        self.workers = workers

    def __repr__(self) -> str:
        return f"ProcessMap(workers={self.workers})"

    def __call__(self, fn: Callable[[T], R], tasks: Sequence[T]) -> Iterator[tuple[int, R]]:
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(
            self.workers, mp_context=ctx, initializer=_worker_setup, initargs=(os.getpid(),)
        ) as pool:
            pending: dict[Future[Any], int] = {}
            queue = iter(enumerate(tasks))
            finished = False
            try:
                while True:
                    while len(pending) < 2 * self.workers:
                        try:
                            i, task = next(queue)
                        except StopIteration:
                            break
                        pending[_submit_blocking_sigint(pool, fn, task)] = i
                    if not pending:
                        finished = True
                        return
                    done, _ = wait(pending, return_when=FIRST_COMPLETED)
                    for future in done:
                        yield pending.pop(future), future.result()
            finally:
                # no future.cancel() here: the pool's thread sets an error on every future it
                # still holds once its workers are gone, and on a cancelled one that raises
                # InvalidStateError (a traceback after Ctrl-C)
                if not finished:  # interrupted, failed, or closed early by the caller
                    _stop_workers(pool)


EXECUTORS = ("local", "ray")


def make_parallel_map(
    workers: int, executor: str = "local", ray_address: str | None = None
) -> ParallelMap:
    """``executor`` local: serial for 1 worker, processes otherwise; ray: a ``RayMap`` (joining
    ``ray_address``, or a cluster of this machine with ``workers`` CPUs)."""
    if executor not in EXECUTORS:
        raise ValueError(f"unknown executor {executor!r}; choose from {', '.join(EXECUTORS)}")
    if ray_address is not None and executor != "ray":
        raise ValueError("--ray-address needs --executor ray")
    if executor == "ray":
        from lpac_physics.parallel.ray_map import RayMap

        return RayMap(ray_address, workers if ray_address is None else None)
    return SerialMap() if workers <= 1 else ProcessMap(workers)
