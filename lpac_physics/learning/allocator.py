"""Keep freed memory in the process heap for reuse (glibc), so training stops page-faulting.

A training batch of 16 graphs puts 512 maps through the CNN: each activation is 512 x 32 x 30 x
30 floats, about 59 MB. glibc serves a block above its mmap threshold (at most 32 MiB) with a
fresh ``mmap`` and unmaps it on free, so every forward and backward pass faulted its whole
working set in again, and BatchNorm and LeakyReLU took longer than the
convolutions. With malloc's mmap off and the trim threshold raised, freed blocks stay mapped and
are reused: training went from 15.8 to 29 samples/s (BENCHMARKS.md). The price is that the
process keeps its peak heap until it exits, which suits a training process.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys

_M_TRIM_THRESHOLD = -1  # glibc's mallopt parameter numbers (malloc.h)
_M_MMAP_MAX = -4
_TRIM_THRESHOLD_BYTES = 1 << 30


def retain_freed_memory() -> bool:
    """Tell glibc's malloc to keep freed memory for reuse (process-wide, from now on).

    Returns True when applied; False where there is no glibc (macOS, Windows, musl), where it
    changes nothing.
    """
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    return bool(mallopt(_M_MMAP_MAX, 0)) and bool(
        mallopt(_M_TRIM_THRESHOLD, _TRIM_THRESHOLD_BYTES)
    )
