"""What a live run's first frames cost a fresh browser that renders WebGL on the CPU, with and
without the scene's warm-up specks (``meshcat_scene.warm_up_commands``).

A case's run is recorded in this process as the live view sees it: its start snapshot (the
drones where they start, nothing sensed) and a snapshot every ``--every`` steps. For each
trial and each way, a new Meshcat server and a new headless Chromium (Debian's, SwiftShader,
900 x 600) on its page: the sink's ``begin`` (the scene, waited for), the start frame, then the
run's frames ``GAP_S`` apart. The figure is Chromium's CPU per frame from its send to the next
frame's, less its idle use over as long; the first loop frame is the first with sensed tiles and
trajectories. The ways, alternating:

- ``specks``: as the live viewer sends the scene (``MeshcatSink.begin``: the scene and the two
  specks drawn with a sensed tile's and a trajectory's materials);
- ``no specks``: the scene alone (as before 2026-12-17 22:00).

python benchmarks/viewer_first_frames.py [--cases quickstart] [--every 50] [--frames 6]
    [--trials 3]
"""

from __future__ import annotations

import argparse
import statistics
import time

from viewer_overhead import CASES, CHROMIUM, case_world, process_tree_cpu_s
from viewer_redraw import chromium_watching

from lpac_physics.sim.registry import make_controller
from lpac_physics.sim.runner import run_controller
from lpac_physics.viz.frames import FrameBuilder, Snapshot, ViewRun, ViewStyle
from lpac_physics.viz.meshcat_scene import setup_commands
from lpac_physics.viz.meshcat_viewer import MeshcatServer, MeshcatSink
from lpac_physics.viz.observer import VizObserver

GAP_S = 1.5  # between frames: a frame's work in the page is done well before the next


class Keeping:
    """A live sink that keeps the start snapshot and every ``every``-th step's."""

    live = True
    error = None

    def __init__(self, every: int) -> None:
        self.every = every
        self.run: ViewRun | None = None
        self.snapshots: list[Snapshot] = []

    def begin(self, run: ViewRun, start: Snapshot) -> None:
        self.run, self.snapshots = run, [start]

    def ready(self, step: int, steps: int, now_s: float) -> bool:
        return step > 0 and step % self.every == 0

    def frame(self, snap: Snapshot) -> None:
        self.snapshots.append(snap)

    def end(self, result: object) -> None:
        pass

    def close(self, wait_s: float = 0.0) -> None:
        pass


def frames_cpu_s(run: ViewRun, snapshots: list[Snapshot], specks: bool) -> list[float]:
    """Chromium's CPU (s) for the start frame and each later one, less its idle use."""
    builder = FrameBuilder(run, ViewStyle())
    out = []
    with MeshcatServer() as server, chromium_watching(server) as (chrome, client):
        sink = MeshcatSink(client, ViewStyle())
        if specks:
            sink.begin(run, builder)
        else:
            client.send(setup_commands(builder.setup))
            client.sync()
        time.sleep(GAP_S)
        c0 = process_tree_cpu_s(chrome.pid)
        time.sleep(2 * GAP_S)
        idle_s = (process_tree_cpu_s(chrome.pid) - c0) / 2
        for snap in snapshots:
            c0 = process_tree_cpu_s(chrome.pid)
            sink.frame(builder.update(snap), snap, builder)
            time.sleep(GAP_S)
            out.append(process_tree_cpu_s(chrome.pid) - c0 - idle_s)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--cases", nargs="+", default=["quickstart"], choices=sorted(CASES))
    parser.add_argument("--every", type=int, default=50)
    parser.add_argument("--frames", type=int, default=6, help="frames after the start frame")
    parser.add_argument("--trials", type=int, default=3)
    args = parser.parse_args()
    print(f"{time.strftime('%Y-%m-%d %H:%M')}, a frame every {args.every} steps, {GAP_S} s "
          f"apart, {args.trials} trials, Chromium at {CHROMIUM[-1].split('=')[1]}")
    for name in args.cases:
        case = CASES[name]
        steps = args.every * args.frames
        scenario, field, starts = case_world(case, steps)
        keep = Keeping(args.every)
        controller = make_controller(case.controller, scenario, field)
        with VizObserver([keep]) as observer:
            run_controller(controller, scenario, field, starts, steps, observers=(observer,))
        costs: dict[bool, list[list[float]]] = {True: [], False: []}
        for trial in range(args.trials):
            for specks in (True, False) if trial % 2 == 0 else (False, True):
                costs[specks].append(frames_cpu_s(keep.run, keep.snapshots, specks))
        print(f"\n{name}: {case.scenario} on {case.backend}, {case.controller}, "
              f"{scenario.robots.count} drones, start frame and {args.frames} more")
        for specks, trials in costs.items():
            start, first = (statistics.median(t[k] for t in trials) for k in (0, 1))
            later = statistics.median(c for t in trials for c in t[2:])
            print(f"  {'specks' if specks else 'no specks':>9}: Chromium CPU, start frame "
                  f"{start:.3f} s, first loop frame {first:.3f} s, later ones {later:.3f} s "
                  f"(median); each trial's first loop frame "
                  + " ".join(f"{t[1]:.3f}" for t in trials))


if __name__ == "__main__":
    main()
