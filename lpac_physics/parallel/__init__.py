"""Pluggable parallel map for embarrassingly parallel jobs (data generation, evaluation).

A ``ParallelMap`` takes a picklable top-level function and a list of tasks and yields
``(index, result)`` as results complete, in any order. ``SerialMap`` runs in-process;
``ProcessMap`` uses worker processes on this machine (spawned, so Numba's and PyTorch's threads
are never forked). A cluster backend only has to implement the same call.
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from typing import Any, Protocol, TypeVar

from lpac_physics.interrupts import is_interrupt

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


def _single_threaded_worker() -> None:
    os.environ["NUMBA_NUM_THREADS"] = "1"
    os.environ["OMP_NUM_THREADS"] = "1"
    import torch

    torch.set_num_threads(1)


def _call(fn: Callable[[T], R], task: T) -> R:
    """``fn(task)`` in a worker. Ctrl-C reaches the workers too; inside a Numba kernel it is a
    SystemError whose cause, the KeyboardInterrupt, would not survive pickling back to the
    parent, so it goes back as a KeyboardInterrupt."""
    try:
        return fn(task)
    except SystemError as err:
        if is_interrupt(err):
            raise KeyboardInterrupt from None
        raise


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
            self.workers, mp_context=ctx, initializer=_single_threaded_worker
        ) as pool:
            pending: dict[Future[Any], int] = {}
            queue = iter(enumerate(tasks))
            try:
                while True:
                    while len(pending) < 2 * self.workers:
                        try:
                            i, task = next(queue)
                        except StopIteration:
                            break
                        pending[pool.submit(_call, fn, task)] = i
                    if not pending:
                        return
                    done, _ = wait(pending, return_when=FIRST_COMPLETED)
                    for future in done:
                        yield pending.pop(future), future.result()
            finally:
                for future in pending:
                    future.cancel()


def make_parallel_map(workers: int) -> ParallelMap:
    """Serial for 1 worker, processes otherwise."""
    return SerialMap() if workers <= 1 else ProcessMap(workers)
