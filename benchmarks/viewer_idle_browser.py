"""What a watching browser costs the run loop, measured within one run, windows interleaved.

A live run's paired comparison with a run without the viewer (``viewer_overhead.py``) is at
the mercy of this VM's drift, which moves the same run by tens of percent within minutes. This
benchmark compares within one run instead. Headless Chromium (SwiftShader) watches the live
page; every ``--period`` seconds the run switches between *on* windows (Chromium running and,
with ``--frames``, the live view drawing frames as it paces them) and *off* windows (no frames
sent, Chromium stopped with SIGSTOP once a frame in flight is drawn). The loop's mean step
time in the on windows is set against the off windows' (their first ``SETTLE_S`` left out),
so the machine's drift weighs on both alike. The frames fall in the on windows only, so these
hold more of them than a run's average stretch does. The run's first ``SKIP_S`` (its first
frame) are left out. Without ``--frames`` only the run's start frame (drawn before the loop)
and last frame are drawn: the on windows then show what an idle page costs. The on windows'
extra time (their steps times the difference of the means) is also given as a share of the
kept steps' time, which compares with the live viewer's own estimate of its frames' cost
(``viz.loop_loss``, over the whole run), printed next to it with the frames drawn.

python benchmarks/viewer_idle_browser.py [--cases mujoco-8-long kinematic-32-long]
    [--period 3.0] [--steps-factor 3] [--repeats 2] [--frames]
"""

from __future__ import annotations

import argparse
import os
import signal
import statistics
import subprocess
import threading
import time

import numba
import numpy as np
from viewer_overhead import CASES, CHROMIUM, case_world, process_tree

SKIP_S = 2.5  # the run's first seconds, with its first frame, are left out
SETTLE_S = 0.5  # an off window's start is left out: the frame before may still settle


def signal_all(pids: set[int], sig: signal.Signals) -> None:
    for pid in pids:
        try:
            os.kill(pid, sig)
        except ProcessLookupError:
            pass


def one_run(name: str, period_s: float, steps_factor: int, frames: bool
            ) -> tuple[float, int, float, int, float | None, int]:  # fmt: skip
    """(mean step time in the on windows, their steps, in the off windows, their steps, the
    live view's estimate of its frames' cost as a fraction of the loop, the frames drawn)."""
    from lpac_physics.sim.registry import make_controller
    from lpac_physics.sim.runner import run_controller
    from lpac_physics.viz.drawing_process import Pacing
    from lpac_physics.viz.meshcat_viewer import LiveViewer, MeshcatServer
    from lpac_physics.viz.observer import VizObserver

    case = CASES[name]
    steps = case.steps * steps_factor
    scenario, field, starts = case_world(case, steps)
    stamps: list[tuple[float, bool]] = []
    off = threading.Event()
    done = threading.Event()
    with MeshcatServer() as server:
        # else the start frame (drawn before the loop) and the last only
        pacing = Pacing() if frames else Pacing(min_interval_s=1e9)

        class GatedViewer(LiveViewer):
            def ready(self, step: int, steps: int, now_s: float) -> bool:
                wanted = super().ready(step, steps, now_s)
                return wanted and (step == steps or not off.is_set())

        sink = GatedViewer(server.zmq_url, pacing=pacing)
        chrome = subprocess.Popen([*CHROMIUM, server.web_url], stdout=subprocess.DEVNULL,
                                  stderr=subprocess.DEVNULL)  # fmt: skip
        try:
            time.sleep(3.0)  # page loaded and connected before the run starts
            pids = process_tree(chrome.pid)

            def toggle() -> None:
                time.sleep(SKIP_S)
                while not done.wait(period_s):
                    if off.is_set():
                        signal_all(pids, signal.SIGCONT)
                        off.clear()
                    else:
                        off.set()
                        while sink.loop_loss.in_flight and not done.is_set():
                            time.sleep(0.01)  # a frame in flight is drawn first
                        signal_all(pids, signal.SIGSTOP)
                signal_all(pids, signal.SIGCONT)

            class Stamped(VizObserver):
                def on_step(self, state) -> None:
                    stamps.append((time.monotonic(), off.is_set()))
                    super().on_step(state)

                def on_end(self, result) -> None:
                    done.set()
                    toggler.join()
                    super().on_end(result)

            toggler = threading.Thread(target=toggle, daemon=True)
            with Stamped([sink]) as observer:
                toggler.start()
                run_controller(make_controller(case.controller, scenario, field), scenario,
                               field, starts, steps, observers=(observer,))  # fmt: skip
        finally:
            done.set()
            chrome.terminate()
            chrome.wait()
    t = np.array([s[0] for s in stamps])
    halted = np.array([s[1] for s in stamps])
    # each step's window, and how long into it the step ran
    switch = np.flatnonzero(np.diff(halted.astype(int))) + 1
    window_start = np.zeros(len(t))
    for i in switch:
        window_start[i:] = t[i]
    dt = np.diff(t)
    # an off window's start may hold the settling of the last frame drawn before it
    settled = ~halted[:-1] | (t[:-1] - window_start[:-1] > SETTLE_S)
    kept = (t[1:] > t[0] + SKIP_S) & settled
    same = halted[1:] == halted[:-1]
    on, stopped = kept & same & ~halted[1:], kept & same & halted[1:]
    return (float(dt[on].mean()), int(on.sum()), float(dt[stopped].mean()), int(stopped.sum()),
            sink.loop_loss.fraction, sink.frames)  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--cases", nargs="+", default=["mujoco-8-long", "kinematic-32-long"],
                        choices=sorted(CASES))  # fmt: skip
    parser.add_argument("--period", type=float, default=3.0, help="seconds per window")
    parser.add_argument("--steps-factor", type=int, default=3, help="the case's steps times")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--frames", action="store_true", help="draw frames in the on windows")
    args = parser.parse_args()
    numba.set_num_threads(1)
    print(f"{time.strftime('%Y-%m-%d %H:%M')}, period {args.period} s, repeats {args.repeats}, "
          f"frames {'paced' if args.frames else 'start and last only'}")
    for name in args.cases:
        ratios = []
        for _ in range(args.repeats):
            on_s, on_n, off_s, off_n, metered, drawn = one_run(
                name, args.period, args.steps_factor, args.frames)  # fmt: skip
            ratios.append(on_s / off_s - 1)
            share = on_n * (on_s - off_s) / (on_n * on_s + off_n * off_s)
            estimate = "none" if metered is None else f"{100 * metered:+.1f} %"
            print(f"  {name}: step in the on windows {1e3 * on_s:.3f} ms ({on_n} steps), "
                  f"off {1e3 * off_s:.3f} ms ({off_n}): {100 * ratios[-1]:+.1f} %, "
                  f"{100 * share:+.1f} % of the kept steps' time; the live view's own "
                  f"estimate {estimate}, {drawn} frames", flush=True)  # fmt: skip
        print(f"{name}: on against off, median {100 * statistics.median(ratios):+.1f} %")


if __name__ == "__main__":
    main()
