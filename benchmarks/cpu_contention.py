"""How much work on this machine's other CPU slows a single-threaded loop on this one.

A probe (300 single-threaded 300 x 300 matrix products, then a 3-million-step Python loop)
runs pinned to CPU 0, alone and with a load pinned to CPU 1: a Python loop, NumPy matrix
products (SIMD), or a memory copy. Each round runs the probe alone and under each load, in
turn, since this machine's speed drifts over minutes; the figure is the median over rounds of
each load's time over the same round's time alone. A browser that renders WebGL on the CPU
(SwiftShader) runs SIMD code; where the two CPUs share a physical core (a VM's vCPUs can be
hyperthreads of one) it slows the simulation although it runs on the other CPU. Needs 2 CPUs
and ``taskset``.

python benchmarks/cpu_contention.py [--rounds 5]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before NumPy: single-threaded products
os.environ.setdefault("OMP_NUM_THREADS", "1")
import numpy as np

LOADS = {
    "none": None,
    "Python loop": "x = 0\nwhile True: x += 1",
    "NumPy matrix products": "import numpy as np\na = np.random.rand(400, 400)\nwhile True: a @ a",
    "memory copy (64 MB)": "import numpy as np\na = np.ones(8_000_000)\nb = np.empty_like(a)\n"
                           "while True: np.copyto(b, a)",
}  # fmt: skip


def probe(a: np.ndarray) -> tuple[float, float]:
    """(wall, CPU) seconds of a fixed mix of NumPy and Python work on this thread."""
    wall, cpu = time.perf_counter(), time.thread_time()
    total = 0.0
    for _ in range(300):
        total += float((a @ a).sum())
    x = 0
    for i in range(3_000_000):
        x += i & 7
    return time.perf_counter() - wall, time.thread_time() - cpu


def main() -> None:
    import statistics

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    if (os.cpu_count() or 1) < 2:
        parser.error("needs 2 CPUs")
    os.sched_setaffinity(0, {0})
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    a = np.random.default_rng(0).random((300, 300))
    probe(a)  # warm-up
    print(f"{time.strftime('%Y-%m-%d %H:%M')}, probe on CPU 0, {args.rounds} rounds")
    ratios: dict[str, list[float]] = {name: [] for name in LOADS if LOADS[name]}
    alone_s: list[float] = []
    for _ in range(args.rounds):
        alone = probe(a)[0]
        alone_s.append(alone)
        for name, code in LOADS.items():
            if code is None:
                continue
            load = subprocess.Popen(["taskset", "-c", "1", sys.executable, "-c", code], env=env)
            try:
                time.sleep(1.0)
                ratios[name].append(probe(a)[0] / alone)
            finally:
                load.kill()
                load.wait()
    print(f"  alone: {statistics.median(alone_s):.3f} s (rounds "
          f"{' '.join(f'{t:.3f}' for t in alone_s)})")
    for name, values in ratios.items():
        print(f"  load on CPU 1: {name:>22}: {100 * (statistics.median(values) - 1):+5.1f} % "
              f"(rounds {' '.join(f'{100 * (v - 1):+.0f}' for v in values)})")


if __name__ == "__main__":
    main()
