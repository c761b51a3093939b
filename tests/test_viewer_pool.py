"""``benchmarks/viewer_pool.py``: pairs logged runs as ``viewer_overhead.py`` does, pools them,
and names the file and line of a malformed log."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

POOL = Path(__file__).parents[1] / "benchmarks" / "viewer_pool.py"


def viewer_pool():
    spec = importlib.util.spec_from_file_location("viewer_pool", POOL)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def run(started: str, variant: str, repeat: int, loop_s: float, case: str = "quickstart") -> dict:
    return {"started": started, "case": case, "variant": variant, "repeat": repeat,
            "loop_s": loop_s, "frames": 4}  # fmt: skip


def test_each_run_is_paired_with_the_no_viewer_run_of_its_benchmark_and_repeat() -> None:
    pool = viewer_pool()
    runs = [
        run("2026-12-18T00:28:00", "none", 0, 10.0), run("2026-12-18T00:28:00", "live", 0, 11.0),
        run("2026-12-18T00:28:00", "live", 1, 30.0),  # repeat 1's no-viewer run is not logged
        run("2026-12-18T06:48:00", "live", 0, 12.0), run("2026-12-18T06:48:00", "none", 0, 16.0),
        run("2026-12-18T06:48:00", "none:t1", 0, 20.0),
        run("2026-12-18T06:48:00", "live:t1", 0, 21.0),
        run("2026-12-18T06:48:00", "none", 0, 5.0, case="mujoco-8"),
    ]
    pairs = pool.paired_ratios(runs)
    assert sorted(pairs) == [("quickstart", "live"), ("quickstart", "live:t1")]
    assert pairs["quickstart", "live"] == [("2026-12-18T00:28:00", pytest.approx(0.1)),
                                           ("2026-12-18T06:48:00", pytest.approx(-0.25))]
    assert pairs["quickstart", "live:t1"] == [("2026-12-18T06:48:00", pytest.approx(0.05))]


def test_the_command_pools_logs_and_names_a_malformed_line(tmp_path: Path) -> None:
    log = tmp_path / "runs.jsonl"
    lines = [run("2026-12-18T00:28:00", "none", r, 10.0) for r in range(3)]
    lines += [run("2026-12-18T00:28:00", "live", r, t) for r, t in enumerate((10.0, 10.5, 12.0))]
    log.write_text("\n".join(json.dumps(x) for x in lines) + "\n")
    done = subprocess.run([sys.executable, str(POOL), str(log)], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert "quickstart, live: 3 pairs in 1 benchmarks" in done.stdout
    assert "pooled: median +5.0 %, 1 of 3 over +10 %; mean +8.3 +- 6.0 %" in done.stdout
    assert "00h +5.0 % (3)" in done.stdout

    broken = tmp_path / "broken.jsonl"
    broken.write_text(json.dumps(lines[0]) + "\n{not json\n")
    done = subprocess.run([sys.executable, str(POOL), str(log), str(broken)],
                          capture_output=True, text=True)  # fmt: skip
    assert done.returncode == 2
    assert f"{broken}:2: not JSON" in done.stderr
    missing = tmp_path / "missing.jsonl"
    missing.write_text(json.dumps({"case": "quickstart"}) + "\n")
    done = subprocess.run([sys.executable, str(POOL), str(missing)], capture_output=True,
                          text=True)  # fmt: skip
    assert done.returncode == 2
    assert f"{missing}:1: a run needs started, variant, repeat, loop_s" in done.stderr


def test_the_median_bound_is_the_binomial_order_statistic_and_covers_the_median() -> None:
    from math import comb, isnan

    import numpy as np

    pool = viewer_pool()

    def plain_k(n: int) -> int:  # the least k with P(Binomial(n, 1/2) <= k - 1) >= 0.95
        return next(k for k in range(1, n + 1)
                    if sum(comb(n, i) for i in range(k)) / 2**n >= 0.95)  # fmt: skip

    ratios = [0.01 * i for i in range(40, 0, -1)]  # unsorted on purpose
    for n in (5, 6, 12, 20, 32, 40):
        assert pool.median_bound(ratios[:n]) == sorted(ratios[:n])[plain_k(n) - 1]
    assert pool.median_bound(ratios[:32]) == sorted(ratios[:32])[21]  # the 22nd of 32
    assert isnan(pool.median_bound(ratios[:4])) and isnan(pool.median_bound([]))
    # a stalled pair moves the mean's bound, not the median's
    assert pool.median_bound([*ratios[:11], 2.0]) == pool.median_bound([*ratios[:11], 0.5])
    # coverage: the bound lies at or above the true median in at least 95 % of samples
    rng = np.random.default_rng(6)
    samples = rng.lognormal(mean=0.0, sigma=0.5, size=(4000, 16)) - 1.0  # median 0
    covered = np.mean([pool.median_bound(list(s)) >= 0.0 for s in samples])
    assert 0.95 <= covered < 0.99


def test_the_command_prints_the_median_bound_where_there_are_enough_pairs(tmp_path: Path) -> None:
    log = tmp_path / "runs.jsonl"
    lines = [run("2026-12-18T10:32:00", "none", r, 10.0) for r in range(6)]
    walls = (10.1, 10.2, 10.3, 10.4, 10.5, 13.0)
    lines += [run("2026-12-18T10:32:00", "live", r, t) for r, t in enumerate(walls)]
    log.write_text("\n".join(json.dumps(x) for x in lines) + "\n")
    done = subprocess.run([sys.executable, str(POOL), str(log)], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    # 6 pairs: the bound is the 6th smallest (P(Binomial(6, 1/2) <= 4) = 0.89 < 0.95)
    assert "pooled: median +3.5 % (one-sided 95 % upper bound +30.0 %), 1 of 6 over" in done.stdout


def test_runs_with_a_settling_wait_are_pooled_apart_by_its_length() -> None:
    pool = viewer_pool()
    settled = [{**run("2026-12-18T11:55:00", v, 0, t), "settle_s": 2.0}
               for v, t in (("none", 10.0), ("live", 10.4), ("again", 9.9))]  # fmt: skip
    earlier = "2026-12-18T10:50:00"
    runs = [run(earlier, "none", 0, 10.0), run(earlier, "live", 0, 11.0), *settled]
    pairs = pool.paired_ratios(runs)
    assert sorted(pairs) == [("quickstart", "again, settled 2 s"), ("quickstart", "live"),
                             ("quickstart", "live, settled 2 s")]  # fmt: skip
    assert pairs["quickstart", "live, settled 2 s"] == [("2026-12-18T11:55:00",
                                                         pytest.approx(0.04))]  # fmt: skip
    assert pairs["quickstart", "live"] == [(earlier, pytest.approx(0.1))]
