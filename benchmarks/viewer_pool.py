"""Pools the paired runs of many ``viewer_overhead.py --log`` benchmarks, taken at different hours.

Each variant's run is paired with the no-viewer run of the same benchmark, case and repeat (and
PyTorch thread suffix, ``VARIANT:tN`` with ``none:tN`` where both ran), as ``viewer_overhead.py``
pairs them; the figure is the loop's wall time over its pair's, less 1. Benchmarks run with a
settling wait before each run (``--settle``; runs logged without one had none) are pooled
apart from those without, by its length. For each benchmark it prints the paired median, and
over all of them, per case and variant, the pooled median with its one-sided 95 % upper bound
(``median_bound``), the pairs over +10 %, the mean with its standard error and one-sided 95 %
upper bound (the pairs taken as independent draws; a pair in which the machine stalled weighs
on the mean, not on the median or its bound), and the medians by the hour the benchmark
started.

python benchmarks/viewer_pool.py runs.jsonl [more.jsonl ...]
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
from collections import defaultdict
from pathlib import Path

REQUIRED = ("started", "case", "variant", "repeat", "loop_s")


def read_runs(paths: list[Path]) -> list[dict]:
    """The logged runs; a ValueError naming the file and line of a malformed one."""
    runs = []
    for path in paths:
        for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            if not line.strip():
                continue
            try:
                run = json.loads(line)
            except json.JSONDecodeError as error:
                raise ValueError(f"{path}:{number}: not JSON ({error}); each line of a log is "
                                 "one run, as viewer_overhead.py --log writes it") from None
            missing = [k for k in REQUIRED if not isinstance(run, dict) or k not in run]
            if missing:
                raise ValueError(f"{path}:{number}: a run needs {', '.join(missing)}")
            runs.append(run)
    return runs


def paired_ratios(runs: list[dict]) -> dict[tuple[str, str], list[tuple[str, float]]]:
    """(case, variant) -> [(benchmark start, wall ratio - 1)] for every variant run whose
    no-viewer run of the same benchmark, case and repeat was logged; a variant run with a
    settling wait before it (``settle_s``) is keyed ``VARIANT, settled S s``."""
    plain = {(r["started"], r["case"], r["repeat"], r["variant"].partition(":t")[2]): r
             for r in runs if r["variant"].partition(":t")[0] == "none"}  # fmt: skip
    out: dict[tuple[str, str], list[tuple[str, float]]] = defaultdict(list)
    for r in runs:
        base, _, threads = r["variant"].partition(":t")
        if base == "none":
            continue
        pair = plain.get((r["started"], r["case"], r["repeat"], threads)) or plain.get(
            (r["started"], r["case"], r["repeat"], ""))
        if pair is not None:
            settle_s = r.get("settle_s") or 0.0
            variant = f"{r['variant']}, settled {settle_s:g} s" if settle_s else r["variant"]
            out[r["case"], variant].append((r["started"], r["loop_s"] / pair["loop_s"] - 1))
    return out


def mean_bound(ratios: list[float]) -> tuple[float, float, float]:
    """The ratios' mean, its standard error and the mean's one-sided 95 % upper bound
    (Student's t: the ratios taken as independent draws); the last two NaN for one ratio."""
    mean = statistics.mean(ratios)
    if len(ratios) < 2:
        return mean, math.nan, math.nan
    from scipy.stats import t

    error = statistics.stdev(ratios) / math.sqrt(len(ratios))
    return mean, error, mean + float(t.ppf(0.95, len(ratios) - 1)) * error


def median_bound(ratios: list[float], confidence: float = 0.95) -> float:
    """A one-sided upper confidence bound on the ratios' median, distribution-free: the k-th
    smallest ratio, k the least with P(Binomial(n, 1/2) <= k - 1) >= ``confidence`` (the
    median exceeds it only if k or more of n independent draws fall below the median). Robust
    to the pairs in which this VM stalled, which the mean's bound is not; NaN for fewer than
    the log2(1 / (1 - confidence)) ratios a bound needs (5 at 95 %)."""
    from scipy.stats import binom

    n = len(ratios)
    if n == 0 or binom.cdf(n - 1, n, 0.5) < confidence:
        return math.nan
    k = int(binom.ppf(confidence, n, 0.5)) + 1  # ppf: the least k - 1 whose cdf reaches it
    return sorted(ratios)[k - 1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("logs", nargs="+", type=Path, help="viewer_overhead.py --log files")
    args = parser.parse_args()
    try:
        pairs = paired_ratios(read_runs(args.logs))
    except (OSError, ValueError) as error:
        parser.error(str(error))
    if not pairs:
        parser.error("no paired runs: the logs need a variant and a 'none' run of each repeat")
    for (case, variant), found in sorted(pairs.items()):
        ratios = [r for _, r in found]
        by_benchmark: dict[str, list[float]] = defaultdict(list)
        for started, ratio in found:
            by_benchmark[started].append(ratio)
        print(f"{case}, {variant}: {len(ratios)} pairs in {len(by_benchmark)} benchmarks")
        for started, rs in sorted(by_benchmark.items()):
            print(f"  {started}: median {100 * statistics.median(rs):+.1f} % of {len(rs)}")
        over = sum(r > 0.10 for r in ratios)
        line = f"  pooled: median {100 * statistics.median(ratios):+.1f} %"
        if not math.isnan(bound := median_bound(ratios)):
            line += f" (one-sided 95 % upper bound {100 * bound:+.1f} %)"
        line += f", {over} of {len(ratios)} over +10 %"
        if len(ratios) > 1:
            mean, error, bound = mean_bound(ratios)
            line += (f"; mean {100 * mean:+.1f} +- {100 * error:.1f} %, one-sided 95 % upper "
                     f"bound {100 * bound:+.1f} %")
        print(line)
        hours: dict[str, list[float]] = defaultdict(list)
        for started, ratio in found:
            hours[started[11:13]].append(ratio)
        print("  by the hour the benchmark started: " + ", ".join(
            f"{h}h {100 * statistics.median(rs):+.1f} % ({len(rs)})"
            for h, rs in sorted(hours.items())))  # fmt: skip


if __name__ == "__main__":
    main()
