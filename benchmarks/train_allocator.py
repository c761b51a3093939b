"""Training throughput with glibc's default allocator and with ``retain_freed_memory``.

Each trial is a fresh process (the allocator setting is process-wide and cannot be taken back
cleanly) that times float32 training steps of the default LPAC network on a synthetic batch of
16 graphs of 32 robots (``learning.policy_bench.train_figures``, with and without its allocator
call). Trials alternate default / retained, so the machine's load drifts over both alike; it
prints each trial and the median ratio.

python benchmarks/train_allocator.py [--trials 3] [--batches 8] [--threads 2]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time

TRIAL = """
import json, sys, torch
from lpac_physics.learning.policy_bench import train_figures
torch.set_num_threads(int(sys.argv[3]))
figures = train_figures(int(sys.argv[2]), retain_memory=sys.argv[1] == "retained",
                        precisions=("fp32",), batch_samples=16, modes=("full",))
print(json.dumps(figures))
"""

def trial(mode: str, batches: int, threads: int) -> float:
    out = subprocess.run([sys.executable, "-c", TRIAL, mode, str(batches), str(threads)],
                         capture_output=True, text=True, check=True)  # fmt: skip
    return float(json.loads(out.stdout.strip().splitlines()[-1])["train_samples_per_s_fp32"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--trials", type=int, default=3)
    parser.add_argument("--batches", type=int, default=8)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    print(f"{time.strftime('%Y-%m-%d %H:%M')}, {args.trials} trials of {args.batches} batches, "
          f"{args.threads} torch threads, float32")  # fmt: skip
    rates: dict[str, list[float]] = {"default": [], "retained": []}
    for t in range(args.trials):
        for mode in rates:
            rates[mode].append(trial(mode, args.batches, args.threads))
            print(f"  trial {t + 1} {mode:>8}: {rates[mode][-1]:6.2f} samples/s", flush=True)
    med = {m: statistics.median(r) for m, r in rates.items()}
    ratios = [r / d for d, r in zip(rates["default"], rates["retained"], strict=True)]
    print(f"median: default {med['default']:.2f}, retained {med['retained']:.2f} samples/s; "
          f"retained / default per trial {' '.join(f'{x:.2f}' for x in ratios)}, "
          f"median {statistics.median(ratios):.2f}")


if __name__ == "__main__":
    main()
