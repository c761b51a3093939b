"""What MKL's strict CNR mode (``MKL_CBWR=AUTO,STRICT``, which ``lpac-physics`` asks for so that an
LPAC run does not depend on PyTorch's thread count) costs: the same commands with it and with
MKL's default, alternated (ABBA) in fresh processes.

Cases: ``run``, the quick start (16 MuJoCo drones, the shipped LPAC policy) for ``--steps``
steps, timed by its loop (``wall_time_s`` in summary.json); ``train``, 2 epochs on a small expert
dataset (generated once, before the rounds), timed as the whole command. The default-MKL
processes run the same command line with ``request_thread_invariant_products`` disabled.

python benchmarks/mkl_cnr.py [--rounds 3] [--steps 300] [--cases run train]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path
from tempfile import TemporaryDirectory

REPO = Path(__file__).resolve().parents[1]
# the command line, with or without its request for strict CNR
CLI = ("import sys, lpac_physics.cli as cli\n"
       "if sys.argv[1] == 'default':\n"
       "    cli.request_thread_invariant_products = lambda: None\n"
       "raise SystemExit(cli.main(sys.argv[2:]))")  # fmt: skip
SMALL_DATA = """\
name = "cnr-train"
[world]
size_m = 256.0
num_features = 8
[robots]
count = 8
[run]
steps = 200
"""


def lpac_physics(mode: str, *args: str) -> float:
    """Runs ``lpac-physics ARGS`` with MKL in ``mode``; returns its wall time."""
    start = time.perf_counter()
    subprocess.run([sys.executable, "-c", CLI, mode, *args], check=True, cwd=REPO,
                   stdout=subprocess.DEVNULL)  # fmt: skip
    return time.perf_counter() - start


def one(case: str, mode: str, out: Path, data: Path, steps: int) -> float:
    """One timed command in ``out`` (a new folder: ``train`` would resume from a checkpoint)."""
    if case == "run":
        lpac_physics(mode, "run", "scenarios/quickstart.toml", "--steps", str(steps), "--quiet",
                     "--out", str(out))  # fmt: skip
        summary = json.loads((out / "summary.json").read_text())
        return summary["controllers"]["lpac"]["wall_time_s"]
    return lpac_physics(mode, "train", str(data), "--epochs", "2", "--quiet", "--out", str(out))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--cases", nargs="+", default=["run", "train"], choices=["run", "train"])
    args = parser.parse_args()
    print(f"{time.strftime('%Y-%m-%d %H:%M')}, rounds {args.rounds} (ABBA: 2 runs each way)")
    with TemporaryDirectory() as name:
        tmp = Path(name)
        if "train" in args.cases:
            (tmp / "small.toml").write_text(SMALL_DATA)
            lpac_physics("strict", "generate", str(tmp / "small.toml"), "--worlds", "4", "--out",
                         str(tmp / "data"), "--workers", "1", "--quiet")  # fmt: skip
        for case in args.cases:
            times: dict[str, list[float]] = {"default": [], "strict": []}
            for r in range(args.rounds):
                for i, mode in enumerate(("default", "strict", "strict", "default")):
                    out = tmp / f"{case}-{r}-{i}"
                    times[mode].append(one(case, mode, out, tmp / "data", args.steps))
            default = statistics.median(times["default"])
            strict = statistics.median(times["strict"])
            print(f"{case}: default MKL median {default:.2f} s, strict CNR {strict:.2f} s "
                  f"({100 * (strict / default - 1):+.1f} %)")
            for mode, ts in times.items():
                print(f"  {mode:>7}: " + " ".join(f"{t:.2f}" for t in ts))


if __name__ == "__main__":
    main()
