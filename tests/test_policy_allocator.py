"""``learning.allocator``: glibc keeps freed memory for reuse once told to."""

from __future__ import annotations

import ctypes
import ctypes.util
import subprocess
import sys

import pytest

GLIBC = sys.platform.startswith("linux") and bool(ctypes.util.find_library("c"))

# Frees a written 64 MiB block, allocates and writes another; prints that one's page faults.
PROBE = """
import ctypes, resource, sys
from lpac_physics.learning.allocator import retain_freed_memory
if sys.argv[1] == "on":
    assert retain_freed_memory()
libc = ctypes.CDLL("libc.so.6")
libc.malloc.restype = ctypes.c_void_p
libc.free.argtypes = [ctypes.c_void_p]
size = 64 << 20
libc.free(ctypes.memset(libc.malloc(size), 1, size))
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
ctypes.memset(libc.malloc(size), 1, size)
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""

@pytest.mark.skipif(not GLIBC, reason="glibc's mallopt only")
def test_freed_blocks_are_reused_without_page_faults():
    def faults(mode: str) -> int:
        out = subprocess.run([sys.executable, "-c", PROBE, mode], capture_output=True, text=True,
                             check=True)  # fmt: skip
        return int(out.stdout)

    # 64 MB is 16,384 pages: by default each is faulted in again; kept, they are reused.
    assert faults("off") > 10_000
    assert faults("on") < 1_000
