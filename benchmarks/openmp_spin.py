"""What libgomp's spin-waiting costs the quick start, with and without a CPU-rendering browser,
side by side in one run.

PyTorch's CPU build runs its parallel regions on libgomp, whose idle threads spin after each
region for ``GOMP_SPINCOUNT`` iterations (300,000 by default) before they sleep. A spinning
thread holds a vCPU the browser could draw on. The spin count is read once, when libgomp loads,
so each setting needs a process of its own: each round runs, for each ``--spin-counts`` value in
turn (the order reversed every other round, so that a steady drift of the machine weighs on
all alike), one process of ``viewer_overhead.py --repeats 1 --variants none live --cases
CASE`` (``--browser``: headless Chromium on the live page) with ``GOMP_SPINCOUNT`` set to it
("default": unset). Per setting it prints the no-viewer loop times (the setting's own cost,
against the first setting's in the same rounds) and the live run's ratio to the no-viewer run
of its own process.

python benchmarks/openmp_spin.py [--rounds 5] [--spin-counts default 2000] [--case quickstart]
    [--no-browser]
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
import time
from pathlib import Path

OVERHEAD = Path(__file__).with_name("viewer_overhead.py")
NONE_LINE = re.compile(r"^\s+none: loop median\s+([\d.]+) s")
PAIRED_LINE = re.compile(r"paired with the no-viewer run of its repeat: wall ([+-][\d.]+) %")
FRAMES_LINE = re.compile(r"^\s+loop thread CPU .* frames (\d+)")


def one_process(spin: str, case: str, browser: bool, live_first: bool) -> tuple[float, float, int]:
    """(no-viewer loop s, live / no-viewer - 1 in %, live frames) from one process."""
    env = dict(os.environ)
    env.pop("GOMP_SPINCOUNT", None)
    if spin != "default":
        env["GOMP_SPINCOUNT"] = spin
    variants = ["live", "none"] if live_first else ["none", "live"]
    cmd = [sys.executable, str(OVERHEAD), "--repeats", "1", "--cases", case, "--variants",
           *variants, *(["--browser"] if browser else [])]  # fmt: skip
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True).stdout
    none = [float(m.group(1)) for line in out.splitlines() if (m := NONE_LINE.match(line))]
    paired = [float(m.group(1)) for m in PAIRED_LINE.finditer(out)]
    frames = [int(m.group(1)) for line in out.splitlines() if (m := FRAMES_LINE.match(line))]
    if len(none) != 1 or len(paired) != 1:
        raise RuntimeError(f"unexpected viewer_overhead output:\n{out}")
    return none[0], paired[0], max(frames)  # the no-viewer run draws none


def summary(values: list[float]) -> str:
    mean = statistics.fmean(values)
    se = statistics.stdev(values) / len(values) ** 0.5 if len(values) > 1 else float("nan")
    return f"median {statistics.median(values):+.1f} % (mean {mean:+.1f} +- {se:.1f} %)"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--spin-counts", nargs="+", default=["default", "2000"])
    parser.add_argument("--case", default="quickstart")
    parser.add_argument("--no-browser", action="store_true")
    args = parser.parse_args()
    browser = not args.no_browser
    print(f"{time.strftime('%Y-%m-%d %H:%M')}, {args.rounds} rounds, case {args.case}, "
          f"{'Chromium watching the live runs' if browser else 'no browser'}", flush=True)
    runs: dict[str, list[tuple[float, float, int]]] = {s: [] for s in args.spin_counts}
    for r in range(args.rounds):
        order = args.spin_counts if r % 2 == 0 else args.spin_counts[::-1]
        for spin in order:
            none_s, paired, frames = one_process(spin, args.case, browser, live_first=r % 2 == 1)
            runs[spin].append((none_s, paired, frames))
            print(f"  round {r + 1}, GOMP_SPINCOUNT {spin}: no viewer {none_s:.2f} s, live "
                  f"{paired:+.1f} %, {frames} frames", flush=True)
    first = args.spin_counts[0]
    for spin, rows in runs.items():
        none = [n for n, _, _ in rows]
        own = [100 * (n / b - 1) for n, (b, _, _) in zip(none, runs[first], strict=True)]
        print(f"GOMP_SPINCOUNT {spin}: no-viewer loop median {statistics.median(none):.2f} s "
              f"({' '.join(f'{n:.2f}' for n in none)}); against {first} in the same round: "
              f"{summary(own)}; live against no viewer: {summary([p for _, p, _ in rows])}, "
              f"frames {statistics.median([f for _, _, f in rows]):g}")


if __name__ == "__main__":
    main()
