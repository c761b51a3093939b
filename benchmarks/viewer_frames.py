"""What one live frame costs a browser that renders WebGL on the CPU, by how it is sent.

A case's run (600 steps) is recorded in this process as the live view's snapshots, one every
``--every`` steps. Headless Chromium (Debian's, SwiftShader, 900 x 600) keeps the live page
open; the script builds the scene, then sends the run's frames ``GAP_S`` apart, and reads
Chromium's CPU time from /proc: the figure is its CPU per frame, less what it uses idle over
the same time, the median of ``--trials``. The frames' commands are made beforehand. Side by
side, in one run, alternating:

- ``now``: as the live viewer sends them (``MeshcatSink``): each frame's commands in one
  request (the server's ``batch``), sensed tiles as raw pixels, trajectory pieces merged
  log-structured (``TrailObjects``);
- ``before``: as the live viewer sent them until 2026-12-17: one request per command
  (meshcat's own protocol), sensed tiles as PNGs, a new object per trajectory piece.

python benchmarks/viewer_frames.py [--cases kinematic-32 mujoco-8] [--every 20] [--trials 3]
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import time
from functools import partial

import zmq
from meshcat import commands as mc
from viewer_overhead import CASES, CHROMIUM, case_world, process_tree_cpu_s
from viewer_redraw import EverySteps, chromium_watching

from lpac_physics.sim.registry import make_controller
from lpac_physics.sim.runner import run_controller
from lpac_physics.viz.frames import FrameBuilder, Snapshot, ViewRun, ViewStyle
from lpac_physics.viz.meshcat_scene import (
    command_frames,
    frame_commands,
    path,
    setup_commands,
    tile_object,
)
from lpac_physics.viz.meshcat_viewer import MeshcatClient, MeshcatServer, MeshcatSink, PagesDrawn

GAP_S = 0.4  # between frames: the page (10 frames/s at most) has drawn each before the next
STEPS = 600


def one_request_each(socket: zmq.Socket, commands: list) -> None:
    for command in commands:
        socket.send_multipart(command_frames(command))
        socket.recv()


class Commands:
    """A stand-in for ``MeshcatClient`` that keeps what it is sent, one list per call."""

    def __init__(self) -> None:
        self.calls: list[list] = []

    def send(self, commands: list) -> None:
        self.calls.append(list(commands))

    def sync(self) -> PagesDrawn:
        return PagesDrawn(0, 0)


def sink_commands(run: ViewRun, snapshots: list[Snapshot]) -> tuple[list, list[list]]:
    """(setup, per frame) commands as ``MeshcatSink`` sends them."""
    keep = Commands()
    sink = MeshcatSink(keep, ViewStyle())
    builder = FrameBuilder(run, sink.style)
    sink.begin(run, builder)
    for snap in snapshots:
        sink.frame(builder.update(snap), snap, builder)
    return keep.calls[0], keep.calls[1:]


def before_commands(run: ViewRun, snapshots: list[Snapshot]) -> tuple[list, list[list]]:
    """(setup, per frame) commands with PNG tiles and an object per trajectory piece."""
    builder = FrameBuilder(run, ViewStyle())
    frames = []
    for k, snap in enumerate(snapshots):
        update = builder.update(snap)
        rest = [c for c in frame_commands(update, f"p{k}")
                if not c.lower()["path"].startswith("/meshcat/sensed/")]  # fmt: skip
        pngs = [mc.SetObject(tile_object(t, as_png=True), path=path("sensed", t.name))
                for t in update.tiles]  # fmt: skip
        frames.append(rest + pngs)
    return setup_commands(builder.setup), frames


def frames_cpu_s(send, client: MeshcatClient, chrome: subprocess.Popen, setup: list,
                 frames: list[list]) -> float:  # fmt: skip
    """Chromium's CPU per frame over ``frames`` sent by ``send``, less its idle use."""
    client.send(setup)
    client.sync()
    time.sleep(1.0)
    c0 = process_tree_cpu_s(chrome.pid)
    time.sleep(GAP_S * len(frames))
    idle = process_tree_cpu_s(chrome.pid) - c0
    c0 = process_tree_cpu_s(chrome.pid)
    for commands in frames:
        t = time.monotonic()
        send(commands)
        time.sleep(max(0.0, GAP_S - (time.monotonic() - t)))
    return (process_tree_cpu_s(chrome.pid) - c0 - idle) / len(frames)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--cases", nargs="+", default=["kinematic-32", "mujoco-8"],
                        choices=["kinematic-32", "mujoco-8"])  # fmt: skip
    parser.add_argument("--every", type=int, default=20)
    parser.add_argument("--trials", type=int, default=3)
    args = parser.parse_args()
    print(f"{time.strftime('%Y-%m-%d %H:%M')}, a frame every {args.every} of {STEPS} steps, "
          f"{GAP_S} s apart, {args.trials} trials, Chromium at {CHROMIUM[-1].split('=')[1]}")
    for name in args.cases:
        case = CASES[name]
        scenario, field, starts = case_world(case, STEPS)
        keep = EverySteps(args.every)
        controller = make_controller(case.controller, scenario, field)
        run_controller(controller, scenario, field, starts, STEPS, observers=(keep,))
        with MeshcatServer() as server, chromium_watching(server) as (chrome, client):
            raw = zmq.Context.instance().socket(zmq.REQ)
            raw.connect(server.zmq_url)
            try:
                now = sink_commands(keep.run, keep.snapshots)
                before = before_commands(keep.run, keep.snapshots)
                modes = {"now": (client.send, now),
                         "before": (partial(one_request_each, raw), before)}  # fmt: skip
                per_frame: dict[str, list[float]] = {m: [] for m in modes}
                for _ in range(args.trials):
                    for mode, (send, (setup, frames)) in modes.items():
                        client.send([mc.Delete(path("trajectories"))])
                        per_frame[mode].append(frames_cpu_s(send, client, chrome, setup, frames))
            finally:
                raw.close(linger=0)
        print(f"\n{name}: {case.scenario}, {scenario.robots.count} drones, "
              f"{len(keep.snapshots)} frames (commands a frame: now "
              f"{statistics.mean(map(len, now[1])):.0f}, before "
              f"{statistics.mean(map(len, before[1])):.0f})")
        for mode, values in per_frame.items():
            each = " ".join(f"{v:.3f}" for v in values)
            print(f"  {mode:>16}: Chromium CPU per frame {statistics.median(values):.3f} s "
                  f"(trials {each})")


if __name__ == "__main__":
    main()
