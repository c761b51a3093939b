"""Where a watching browser's work falls against the live view's frames, and what it does to
the run loop's steps there: a check of the phases ``viz.loop_loss`` measures on.

Headless Chromium (SwiftShader) watches a live run. A sampler in a process of its own (so that
it shares nothing with the loop's interpreter) reads, every 20 ms, the CPU time of Chromium's
processes, of the drawing process and of the Meshcat server. The live view's meter logs when
each frame is sent and seen drawn. Afterwards each sample and each loop step is put in the
phase it fell in (busy: a frame in flight; settling: as long again after it; clean: the rest,
as ``LoopLossMeter`` sorts them) and the benchmark prints, per phase, its time, each process
group's CPU per second and the loop's mean step time; and per frame, its busy time,
Chromium's CPU from its send to its settling's end, and its loss from the timeline (those
steps' time less as many of the run's mean clean step). If the meter's phases hold the
browser's work, Chromium's CPU per second in the clean phases is near its idle use, and the
meter's estimate agrees with the timeline's.

python benchmarks/viewer_timeline.py [--cases mujoco-8-long kinematic-32-long]
    [--steps-factor 2] [--repeats 1]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numba
import numpy as np
from viewer_overhead import CASES, CHROMIUM, case_world, process_tree

from lpac_physics.viz.loop_loss import LoopLossMeter

SAMPLE_S = 0.02
PHASES = ("busy", "settling", "clean")

# the sampler: one line per sample, "monotonic_s cpu_s cpu_s ..." (one CPU time per group)
SAMPLER = """
import os, sys, time
groups = [[int(p) for p in g.split(",")] for g in sys.argv[2:]]
tick = os.sysconf("SC_CLK_TCK")
def cpu_s(pids):
    total = 0
    for pid in pids:
        try:
            fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        total += int(fields[11]) + int(fields[12])
    return total / tick
while True:
    print(time.monotonic(), *(cpu_s(g) for g in groups), flush=True)
    time.sleep(float(sys.argv[1]))
"""


class LoggedMeter(LoopLossMeter):
    """A ``LoopLossMeter`` that keeps when frames were sent and seen drawn."""

    def __init__(self) -> None:
        super().__init__()
        self.events: list[tuple[float, str]] = []

    def sent(self) -> None:
        self.events.append((time.monotonic(), "sent"))
        super().sent()

    def drawn(self) -> None:
        self.events.append((time.monotonic(), "drawn"))
        super().drawn()


def cycles(events: list[tuple[float, str]]) -> list[tuple[float, float, float]]:
    """(sent, drawn, settled) times of each busy phase (overlapping frames are one)."""
    out, sent, in_flight = [], 0.0, 0
    for t, kind in events:
        if kind == "sent":
            sent = t if in_flight == 0 else sent
            in_flight += 1
        elif in_flight:
            in_flight -= 1
            if in_flight == 0:
                out.append((sent, t, t + (t - sent)))
    return out


def phase_of(times: np.ndarray, spans: list[tuple[float, float, float]]) -> np.ndarray:
    """Each time's phase: 0 busy, 1 settling, 2 clean (a settling ended by the next send)."""
    phase = np.full(len(times), 2)
    for i, (sent, drawn, settled) in enumerate(spans):
        end = min(settled, spans[i + 1][0]) if i + 1 < len(spans) else settled
        phase[(times >= drawn) & (times < end)] = 1
        phase[(times >= sent) & (times < drawn)] = 0
    return phase


def one_run(name: str, steps_factor: int) -> None:
    from lpac_physics.sim.registry import make_controller
    from lpac_physics.sim.runner import run_controller
    from lpac_physics.viz.meshcat_viewer import LiveViewer, MeshcatServer
    from lpac_physics.viz.observer import VizObserver

    case = CASES[name]
    steps = case.steps * steps_factor
    scenario, field, starts = case_world(case, steps)
    stamps: list[float] = []

    class Logged(LiveViewer):
        def begin(self, run, start) -> None:
            super().begin(run, start)
            self.loop_loss = LoggedMeter()

    class Stamped(VizObserver):
        def on_step(self, state) -> None:
            stamps.append(time.monotonic())
            super().on_step(state)

    with MeshcatServer() as server, tempfile.NamedTemporaryFile("w+") as out:
        sink = Logged(server.zmq_url)
        chrome = subprocess.Popen([*CHROMIUM, server.web_url], stdout=subprocess.DEVNULL,
                                  stderr=subprocess.DEVNULL)  # fmt: skip
        sampler = None
        try:
            time.sleep(3.0)  # page loaded and connected before the run starts
            groups = [process_tree(chrome.pid), {sink.pid}, {server.pid}]
            sampler = subprocess.Popen(
                [sys.executable, "-c", SAMPLER, str(SAMPLE_S),
                 *(",".join(str(p) for p in sorted(g)) for g in groups)], stdout=out,
            )  # fmt: skip
            controller = make_controller(case.controller, scenario, field)
            with Stamped([sink]) as observer:
                result = run_controller(controller, scenario, field, starts, steps,
                                        observers=(observer,))  # fmt: skip
        finally:
            if sampler is not None:
                sampler.terminate()
                sampler.wait()
            chrome.terminate()
            chrome.wait()
        samples = np.loadtxt(Path(out.name), ndmin=2)
    meter = sink.loop_loss
    assert isinstance(meter, LoggedMeter)
    spans = cycles(meter.events)
    t = np.array(stamps)
    dt, step_phase = np.diff(t), phase_of(t[1:], spans)  # a step counts to the phase it ended in
    mid = 0.5 * (samples[1:, 0] + samples[:-1, 0])
    inside = (mid >= t[0]) & (mid <= t[-1])
    used = np.diff(samples[:, 1:], axis=0)[inside]
    sample_phase = phase_of(mid[inside], spans)
    sample_s = np.diff(samples[:, 0])[inside]
    clean_step = dt[step_phase == 2].mean()
    estimate = sink.loop_loss_fraction
    print(f"  {name}, {steps} steps: loop {result.wall_time_s:.2f} s, frames {sink.frames}; "
          f"the meter's estimate {'none' if estimate is None else f'{100 * estimate:+.1f} %'}")
    for k, label in enumerate(PHASES):
        span_s = sample_s[sample_phase == k].sum()
        per_s = used[sample_phase == k].sum(axis=0) / max(span_s, 1e-9)
        n = int((step_phase == k).sum())
        mean = f"{1e3 * dt[step_phase == k].mean():.3f} ms" if n else "-"
        print(f"    {label:>8}: {span_s:6.2f} s; CPU per second: Chromium {per_s[0]:.2f}, "
              f"drawing process {per_s[1]:.2f}, server {per_s[2]:.2f}; steps {n}, mean {mean}")
    lost = 0.0
    for sent, drawn, settled in spans:
        chromium = used[(mid[inside] >= sent) & (mid[inside] < settled), 0].sum()
        steps_in = (t[1:] > sent) & (t[1:] <= settled)
        loss = dt[steps_in].sum() - steps_in.sum() * clean_step
        lost += loss if t[-1] >= settled else 0.0
        print(f"    frame sent at {sent - t[0]:6.2f} s: busy {drawn - sent:.2f} s, Chromium "
              f"{chromium:.2f} s CPU to its settling's end, loss {loss:+.2f} s")
    print(f"    timeline's loss over the frames settled in the loop: "
          f"{100 * lost / (t[-1] - t[0]):+.1f} % of the loop")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--cases", nargs="+", default=["mujoco-8-long", "kinematic-32-long"],
                        choices=sorted(CASES))  # fmt: skip
    parser.add_argument("--steps-factor", type=int, default=2, help="the case's steps times")
    parser.add_argument("--repeats", type=int, default=1)
    args = parser.parse_args()
    numba.set_num_threads(1)
    print(f"{time.strftime('%Y-%m-%d %H:%M')}, steps factor {args.steps_factor}")
    for name in args.cases:
        for _ in range(args.repeats):
            one_run(name, args.steps_factor)


if __name__ == "__main__":
    main()
