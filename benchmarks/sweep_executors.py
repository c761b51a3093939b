"""A sweep's overhead per cell, and Ray's throughput against local processes.

A 40-cell sweep (8 robot counts x 5 feature counts, ``--worlds`` worlds a cell, ``--steps``
steps, D-CVT and C-CVT on a 256 m world, so a world takes about a second) runs into a fresh
folder with ``--executor local`` and with ``--executor ray`` (a Ray cluster of this machine,
started before the clock runs), each ``--workers`` wide; rounds alternate the two, since this
machine's speed drifts. Reported: the wall time of each, Ray / local (median over rounds), and
the overhead per cell: (wall x workers - the worlds' own loop times) / cells / (the cells' mean
loop time), the share of a cell spent outside its worlds' runs (scheduling, writing, summing).

python benchmarks/sweep_executors.py [--worlds 4] [--steps 100] [--workers 2] [--rounds 3]
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

SWEEP = """\
[sweep]
controllers = ["centralized-cvt", "decentralized-cvt"]
worlds = {worlds}
steps = {steps}
seed = 1
[grid]
"robots.count" = [4, 6, 8, 10, 12, 14, 16, 18]
"world.num_features" = [4, 6, 8, 10, 12]
"world.size_m" = [256.0]
"comm.range_m" = [64.0]
"control.local_window_m" = [128.0]
"""


def loop_seconds(root: Path) -> float:
    """Sum over every world file of its controllers' loop times."""
    total = 0.0
    for path in root.glob("cells/*/worlds/*.json"):
        total += sum(c["wall_time_s"] for c in json.loads(path.read_text())["controllers"].values())
    return total


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--worlds", type=int, default=4)
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()

    from lpac_physics.parallel import make_parallel_map
    from lpac_physics.sim.sweep import load_sweep, run_sweep

    work = Path(tempfile.mkdtemp(prefix="sweep-bench-"))
    sweep_file = work / "sweep.toml"
    sweep_file.write_text(SWEEP.format(worlds=args.worlds, steps=args.steps), encoding="utf-8")
    spec = load_sweep(sweep_file)
    ray_map = make_parallel_map(args.workers, "ray")
    ray_map._connect()  # the cluster starts before the clock runs
    local_map = make_parallel_map(args.workers, "local")
    run_sweep(work / "warm", spec, local_map, progress=False)  # Numba's compilation
    walls: dict[str, list[float]] = {"local": [], "ray": []}
    overheads: dict[str, list[float]] = {"local": [], "ray": []}
    for r in range(args.rounds):
        for name, pmap in (("local", local_map), ("ray", ray_map)):
            root = work / f"{name}-{r}"
            start = time.perf_counter()
            run_sweep(root, spec, pmap, progress=False)
            wall = time.perf_counter() - start
            loops = loop_seconds(root)
            cells = len(spec.cells)
            walls[name].append(wall)
            overheads[name].append((wall * args.workers - loops) / cells / (loops / cells))
    ray_map.close()
    ratio = statistics.median(b / a for a, b in zip(walls["local"], walls["ray"], strict=True))
    for name in ("local", "ray"):
        print(f"{name:5s}: wall {statistics.median(walls[name]):.1f} s (rounds "
              f"{min(walls[name]):.1f}-{max(walls[name]):.1f}), overhead per cell "
              f"{100 * statistics.median(overheads[name]):.1f} % of its loop time")  # fmt: skip
    print(f"ray / local wall time: {ratio:.3f} ({len(spec.cells)} cells x {args.worlds} worlds, "
          f"{args.steps} steps, {args.workers} workers, {args.rounds} rounds)")  # fmt: skip


if __name__ == "__main__":
    main()
