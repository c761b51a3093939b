"""PyTorch's threads: products whose bits do not depend on how many there are, and a thread lent
to a browser on this machine while it draws a live frame.

MKL sums a float32 matrix product in an order that depends on its thread count, unless it is
asked for strict conditional numerical reproducibility before its first call: with
``MKL_CBWR=AUTO,STRICT`` it keeps the fastest code path for this CPU, and its ?gemm results no
longer depend on the thread count (oneMKL Developer Guide, "Obtaining Numerically Reproducible
Results": strict CNR mode). Then an LPAC run's result does not depend on the thread count
either, and may change it during a run (``tests/test_threads.py``). It may still differ across
CPUs with other instruction sets (AVX2, AVX-512): ``AUTO`` picks the code path per CPU.
"""

from __future__ import annotations

import os
import sys

STRICT_CNR = "AUTO,STRICT"  # MKL_CBWR: this CPU's fastest code path, thread-count invariant


def request_thread_invariant_products() -> None:
    """Asks MKL for strict CNR (``MKL_CBWR=AUTO,STRICT``) unless the user set ``MKL_CBWR``.

    MKL reads it at its first call: this takes effect only in a process that has made none
    yet (the command line calls it first thing), and in the processes it starts after."""
    os.environ.setdefault("MKL_CBWR", STRICT_CNR)


def products_thread_invariant() -> bool:
    """Whether this process's float32 products give the same bits on 1 and 2 threads: one of
    the graph filters' shape (16 x 1024 @ 1024 x 256, which differs in its last bits without
    strict CNR) computed on both. A few milliseconds; the thread count is restored."""
    import torch

    before = torch.get_num_threads()
    generator = torch.Generator().manual_seed(0)
    a = torch.randn(16, 1024, generator=generator)
    b = torch.randn(1024, 256, generator=generator)
    try:
        torch.set_num_threads(1)
        one = a @ b
        torch.set_num_threads(2)
        two = a @ b
    finally:
        torch.set_num_threads(before)
    return torch.equal(one, two)


class TorchThreadLender:
    """Lends one of PyTorch's threads (``viz.drawing_process.ThreadLender``): while a page that
    renders WebGL on the CPU draws a live frame, PyTorch runs on one thread fewer.

    A policy on all of a small machine's cores waits at each parallel region for the thread
    whose core the browser took; with one thread fewer it goes on at the pace of the cores it
    has (BENCHMARKS.md, 2026-12-18: about 40 % less loop time lost per frame on the quick
    start). It acts only where it cannot change a result or cost a stall: PyTorch already
    imported (by the run's policy), on 2 threads or more, with thread-invariant products
    (``products_thread_invariant``, checked at the first ``lend``). Otherwise it does nothing.
    """

    def __init__(self) -> None:
        self._usable: bool | None = None  # decided at the first lend
        self._threads = 0  # the count lent from, while lent

    @property
    def lent(self) -> bool:
        return self._threads > 0

    def lend(self) -> None:
        if self.lent or "torch" not in sys.modules:  # no policy in this run: nothing to lend
            return
        import torch

        threads = torch.get_num_threads()
        if threads < 2:
            return
        if self._usable is None:
            self._usable = products_thread_invariant()
        if self._usable:
            self._threads = threads
            torch.set_num_threads(threads - 1)

    def give_back(self) -> None:
        if self.lent:
            import torch

            torch.set_num_threads(self._threads)
            self._threads = 0

    def __repr__(self) -> str:
        usable = {None: "unchecked", True: "usable", False: "unusable"}[self._usable]
        return f"TorchThreadLender({usable}, lent={self.lent})"
