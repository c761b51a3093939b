"""PyTorch's threads: products whose bits do not depend on how many there are.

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


def start_numba_keeping_torch_threads(threads: int | None = None) -> None:
    """Starts Numba's threading layer now, then runs PyTorch on ``threads`` threads (None: the
    count it has, from ``OMP_NUM_THREADS``, ``torch.set_num_threads`` or its default).

    Numba's OpenMP layer, where it is the one in use, sets the process's OpenMP thread count
    to ``NUMBA_NUM_THREADS`` (all CPUs) when it starts, at the first parallel kernel, and
    PyTorch's parallel regions and MKL follow that count: ``OMP_NUM_THREADS=1`` would otherwise
    hold only until the run's first Voronoi step. So call this before any Numba kernel runs
    (``LPACController`` does: the command line builds a run's controllers before running them);
    once the layer has started, the count it set is the one kept. Starting it is idempotent;
    Numba's kernels keep their own count (``numba.set_num_threads``)."""
    import numba
    import torch

    threads = torch.get_num_threads() if threads is None else threads
    numba.get_num_threads()  # starts the threading layer
    torch.set_num_threads(threads)
