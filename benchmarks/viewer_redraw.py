"""What one redraw of the live page costs a browser that renders WebGL on the CPU.

Headless Chromium (Debian's, SwiftShader) keeps the live page open on a case's scene, as built
at step 0 of a run (ground texture, drones, sensed tiles, lines). The script then makes the
page redraw ``--redraws`` times, ``GAP_S`` apart, by setting one property, and reads
Chromium's CPU time from /proc: the figure is its CPU per redraw, less what it uses idle over
the same time, the median of ``--trials``. Side by side, in one run, for

- the page as served (no multisampling on a software renderer, one pixel per CSS pixel, at most
  ``CPU_MAX_PIXELS`` in all), with ``multisample_on_cpu`` and, with ``--scale-factor`` above 1
  (a high-density screen: Chromium's ``--force-device-scale-factor``) or a ``--window`` larger
  than the budget, with ``full_resolution_on_cpu``;
- the drones as served (one mesh per material, 8-sided cylinders), one mesh per MuJoCo geom
  with 16-sided cylinders (as drawn before 2026-12-17), and hidden.

python benchmarks/viewer_redraw.py [--cases kinematic-32 mujoco-8 quickstart] [--redraws 20]
    [--trials 3] [--scale-factor 1] [--window 900x600]
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import time
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np
from meshcat import commands as mc
from viewer_overhead import CASES, CHROMIUM, case_world, process_tree_cpu_s

from lpac_physics.sim.registry import make_controller
from lpac_physics.sim.runner import RunStart, run_controller
from lpac_physics.viz.drone_mesh import shape_triangles
from lpac_physics.viz.frames import FrameBuilder, ViewRun, ViewStyle
from lpac_physics.viz.meshcat_scene import (
    drone_objects,
    frame_commands,
    path,
    setup_commands,
    triangle_mesh,
)
from lpac_physics.viz.meshcat_server import CPU_MAX_PIXELS
from lpac_physics.viz.meshcat_viewer import MeshcatClient, MeshcatServer
from lpac_physics.viz.observer import capture, drawn_positions

GAP_S = 0.2  # the page draws at most 10 frames a second


class EverySteps:
    """A run observer that keeps the run's start and a snapshot every ``every`` steps (step 0
    included)."""

    def __init__(self, every: int) -> None:
        self.every = every
        self.run: ViewRun | None = None
        self.snapshots: list = []

    def on_start(self, run: RunStart) -> None:
        self.run = ViewRun.of(run)
        self.altitude = run.scenario.physics.cruise_altitude_m
        self.history = np.zeros((run.steps + 1, run.backend.num_robots, 3))

    def on_step(self, state) -> None:
        p = drawn_positions(state, self.altitude)
        self.history[state.step] = p
        if state.step % self.every == 0:
            self.snapshots.append(capture(state, p, self.history))

    def on_end(self, result) -> None:
        pass


@contextmanager
def chromium_watching(server: MeshcatServer, flags: tuple[str, ...] = ()
                      ) -> Iterator[tuple[subprocess.Popen, MeshcatClient]]:  # fmt: skip
    """Headless Chromium (``CHROMIUM``, then ``flags``) on the server's page and a client, once
    the page is open."""
    chrome = subprocess.Popen([*CHROMIUM, *flags, server.web_url], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)  # fmt: skip
    client = MeshcatClient(server.zmq_url)
    try:
        deadline = time.monotonic() + 60
        while client.sync().pages == 0:
            if time.monotonic() > deadline:
                raise RuntimeError("Chromium never opened the page")
            time.sleep(0.2)
        yield chrome, client
    finally:
        client.close()
        chrome.terminate()
        chrome.wait()


def per_geom_commands(builder: FrameBuilder) -> list:
    """The drones redrawn one mesh per geom, 16-sided (as before ``drone_mesh``)."""
    objects = [(s.name, triangle_mesh(shape_triangles(s, 16, 12), s.rgba))
               for s in builder.setup.shapes]  # fmt: skip
    merged = [name for name, _ in drone_objects(builder.setup.shapes)]
    out: list = []
    for i in range(builder.num_robots):
        body = ("drones", f"d{i}", "body")
        out += [mc.Delete(path(*body, name)) for name in merged]
        out += [mc.SetObject(obj, path=path(*body, name)) for name, obj in objects]
    return out


def redraw_cpu_s(client: MeshcatClient, chrome: subprocess.Popen, redraws: int,
                 trials: int) -> float:  # fmt: skip
    """Chromium's CPU seconds per redraw, less its idle use over the same time (medians)."""
    def window(redraw: bool) -> float:
        c0 = process_tree_cpu_s(chrome.pid)
        for _ in range(redraws):
            if redraw:
                client.send([mc.SetProperty("visible", True, path("border"))])
            time.sleep(GAP_S)
        return (process_tree_cpu_s(chrome.pid) - c0) / redraws

    window(False)
    idle = statistics.median(window(False) for _ in range(trials))
    return statistics.median(window(True) for _ in range(trials)) - idle


def window_size(text: str) -> tuple[int, int]:
    """``WIDTHxHEIGHT`` (CSS pixels, each 100 to 8000) as two ints."""
    try:
        width, height = (int(part) for part in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected WIDTHxHEIGHT, e.g. 1920x1080, got {text!r}") from None
    if not (100 <= width <= 8000 and 100 <= height <= 8000):
        raise argparse.ArgumentTypeError(f"width and height must be 100 to 8000, got {text!r}")
    return width, height


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--cases", nargs="+", default=["kinematic-32", "mujoco-8"],
                        choices=["kinematic-32", "mujoco-8", "quickstart"])  # fmt: skip
    parser.add_argument("--redraws", type=int, default=20)
    parser.add_argument("--trials", type=int, default=3)
    parser.add_argument("--scale-factor", type=float, default=1.0,
                        help="the screen's device pixel ratio Chromium emulates")
    parser.add_argument("--window", default="900x600", type=window_size,
                        help="Chromium's window, WIDTHxHEIGHT in CSS pixels")  # fmt: skip
    args = parser.parse_args()
    width, height = args.window
    # Chromium takes a switch's last value: this one, not CHROMIUM's
    screen = (f"--window-size={width},{height}",) + (() if args.scale_factor == 1.0 else (
        f"--force-device-scale-factor={args.scale_factor}",))  # fmt: skip
    print(f"{time.strftime('%Y-%m-%d %H:%M')}, {args.redraws} redraws x {args.trials} trials, "
          f"Chromium at {width} x {height}, device pixel ratio {args.scale_factor}")
    for name in args.cases:
        case = CASES[name]
        scenario, field, starts = case_world(case, 1)
        first = EverySteps(2)
        controller = make_controller(case.controller, scenario, field)
        run_controller(controller, scenario, field, starts, 1, observers=(first,))
        print(f"\n{name}: {case.scenario}, {scenario.robots.count} drones "
              f"({len(FrameBuilder(first.run, ViewStyle()).setup.shapes)} geoms each)")
        pages = {"page as served": {}, "multisampling kept": {"multisample_on_cpu": True}}
        if args.scale_factor > 1 or width * height > CPU_MAX_PIXELS:
            pages["full resolution kept"] = {"full_resolution_on_cpu": True}
        for page, served in pages.items():
            builder = FrameBuilder(first.run, ViewStyle())
            update = builder.update(first.snapshots[0])
            with MeshcatServer(**served) as server, \
                    chromium_watching(server, screen) as (chrome, client):  # fmt: skip
                client.send(setup_commands(builder.setup) + frame_commands(update, "p1"))
                client.sync()
                merged = redraw_cpu_s(client, chrome, args.redraws, args.trials)
                client.send(per_geom_commands(builder))
                client.sync()
                per_geom = redraw_cpu_s(client, chrome, args.redraws, args.trials)
                client.send([mc.SetProperty("visible", False, path("drones"))])
                hidden = redraw_cpu_s(client, chrome, args.redraws, args.trials)
                print(f"  {page:>20}: CPU per redraw, drones one mesh per material "
                      f"{merged:.3f} s, one mesh per geom (16-sided) {per_geom:.3f} s, "
                      f"hidden {hidden:.3f} s")


if __name__ == "__main__":
    main()
