"""How many SIGINTs to `serve`'s loop raise KeyboardInterrupt, with the mode enums as served
(``lpac_physics.enums.CodeEnum``) and with Python 3.11's own enum attribute lookup put back,
side by side in one run.

A child process builds the px4-demo server (8 MuJoCo drones, --speed 2, no client) and runs its
loop, answering each KeyboardInterrupt with one byte and going on. The parent sends a SIGINT,
waits up to 2 s for the answer (none: lost), sleeps 5 to 50 ms so that the next lands anywhere
in the loop, and sends the next. With ``--enum-lookup python`` the child deletes
``CodeEnumType.__getattr__`` first, so the enums' classes answer NumPy's attribute probes with
``EnumType.__getattr__``, in Python, as IntEnum did before 2026-12-18.

python benchmarks/sigint_delivery.py [--signals 1000] [--enum-lookup c python]
"""

from __future__ import annotations

import argparse
import os
import random
import select
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from lpac_physics.mavlink.px4 import free_port_offset

# SIGINT is blocked while the child writes to the parent, so that a signal the parent sends as
# soon as it reads a byte (before the write call has returned in the child) is raised inside the
# loop's ``try`` when unblocked, not at the write, outside it
CHILD = """\
import os, signal, sys
from lpac_physics import enums
from lpac_physics.config import load_scenario
from lpac_physics.mavlink.settings import ServeConfig
from lpac_physics.mavlink.server import build_server

if sys.argv[2] == "python":
    del enums.CodeEnumType.__getattr__  # EnumType's, in Python, as before
scenario = load_scenario("scenarios/px4-demo.toml")
signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
with build_server(scenario, ServeConfig(speed=2.0, gcs=False, port_offset=int(sys.argv[1]))) as s:
    os.write(1, b"r")
    while True:
        try:
            signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
            s.run()
        except KeyboardInterrupt:
            signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
            os.write(1, b"k")
"""


def lost_signals(script: Path, lookup: str, signals: int, rng: random.Random) -> tuple[int, int]:
    """(signals sent, signals that raised nothing within 2 s) for ``CHILD``, written to
    ``script``, with the enum lookup ``lookup`` ("c": as served, "python": as before)."""
    offset = free_port_offset(np.random.default_rng(rng.randrange(2**32)), 8)
    proc = subprocess.Popen([sys.executable, str(script), str(offset), lookup],
                            stdout=subprocess.PIPE, cwd=Path(__file__).parents[1])  # fmt: skip
    lost = 0
    try:
        started, _, _ = select.select([proc.stdout], [], [], 120.0)
        if not started or proc.stdout.read(1) != b"r":
            raise RuntimeError("the server did not start within 120 s")
        for _ in range(signals):
            proc.send_signal(signal.SIGINT)
            answered, _, _ = select.select([proc.stdout], [], [], 2.0)
            if not answered:
                lost += 1
            elif os.read(proc.stdout.fileno(), 1) != b"k":
                raise RuntimeError("the server ended")
            time.sleep(rng.uniform(0.005, 0.05))
    finally:
        proc.kill()
        proc.wait()
    return signals, lost


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--signals", type=int, default=1000)
    parser.add_argument("--enum-lookup", nargs="+", default=["c", "python"],
                        choices=["c", "python"])  # fmt: skip
    args = parser.parse_args()
    print(f"{time.strftime('%Y-%m-%d %H:%M')}, {args.signals} SIGINTs to serve's loop per way")
    rng = random.Random(0)
    with tempfile.TemporaryDirectory() as tmp:
        script = Path(tmp) / "catching_server.py"
        script.write_text(CHILD, encoding="utf-8")
        for lookup in args.enum_lookup:
            sent, lost = lost_signals(script, lookup, args.signals, rng)
            way = "CodeEnum (as served)" if lookup == "c" else "EnumType.__getattr__ (before)"
            print(f"  enum lookup {way}: {sent - lost} of {sent} raised KeyboardInterrupt, "
                  f"{lost} lost ({100 * lost / sent:.1f} %)", flush=True)


if __name__ == "__main__":
    main()
