"""What the Meshcat viewer costs the simulation: the same run without and with it, in one process.

Each case runs one controller on one scenario (same seed, world and starts) several times,
alternating: no viewer, live viewer (``--viewer meshcat``: drawn in a process of its own),
``live-thread`` (the same drawing on a thread of this process, as the live viewer drew until
2026-12-17, for comparison), replay recorder (``--record``), in turn, the order reversed every
other repeat, so that the machine's load drifts over all variants alike. Besides medians it
prints each variant's ratios to the no-viewer run of the same repeat, which ran next to it.
The figure is the run loop's wall time (``ControllerResult.wall_time_s``: takeoff, controller,
backend, sensing, cost and the observer's calls, while the drawing competes for the cores,
and a drawing thread for the interpreter too); the viewer's own drawing time, the drawing
process's CPU time and the time to finish drawing after the loop are printed too.
``--browser`` keeps a headless Chromium (Debian's) connected to the live view during the live
runs, as a person watching would (it renders with SwiftShader on the CPU, so on a small machine
it competes for the cores as well), and then also reports the CPU time Chromium's processes used
during the loop. Chromium decodes and uploads the scene's setup (textures, drone meshes) once,
at the start of each run, which weighs on a short run; the ``-long`` cases (5x the steps) show
what a longer run pays. ``--browser pinned`` puts this process (the simulation) on CPU 0 and
Chromium and the drawing process on CPU 1; ``--browser nice`` starts Chromium at nice 19, and
so does the ``live+nice`` variant, for a side-by-side comparison with ``live``;
``live+idle`` starts it under SCHED_IDLE (``chrt --idle 0``: it runs only on a CPU with nothing
else to run). ``live+warm`` keeps one Chromium on one server's page for the whole case
(opened before the warm-up runs, so its start, page load and shader compiles are done once, as
for a person who keeps the page open across runs; idle between its runs), so ``live`` against
``live+warm`` shows what a browser's start costs the run after it.
``live-still`` keeps the page open on the run's scene but sends no frame in the loop but the
last (``Pacing.min_interval_s`` of 1e9 s): what a watching browser's mere presence costs.
``live@D`` paces the frames by the pages' duty D alone, the loop's measured loss not paced
(``live@0.05`` is how pages that render on the CPU were paced before 2026-12-17 16:30);
``live-loop@D`` paces them as ``live`` does but with the loop's duty D (``Pacing.loop_duty``).
For each live variant it prints the live view's own estimate of the loop time its frames cost
(``viz.loop_loss``), and also the CPU steal time (/proc/stat, as vmstat's "st").
``again`` is a second run without a viewer in each repeat, an A/A control: its pairs with
``none`` show how far two runs that differ in nothing fall apart on this machine, so how many
of a live variant's pairs over +10 % the noise alone would give. Before each run of every
variant the benchmark waits ``--settle`` seconds (default 2), and after a run with Chromium it
first waits for all of Chromium's processes to be gone, so that no run starts in the wake of a
browser's exit (BENCHMARKS.md, 2026-12-18, the A/A control).

python benchmarks/viewer_overhead.py [--repeats 3] [--cases mujoco-8 kinematic-32]
    [--browser [shared|pinned|nice]] [--torch-threads N]   (VARIANT:tN: that variant's runs
    with PyTorch on N threads, paired with none:tN where it is given)
    [--variants none again live live+nice live+idle live+warm live@0.1 live-loop@0.03
     live-thread record] [--settle 2.0] [--log runs.jsonl]

``--log FILE`` appends each run to FILE as one JSON line, written as the run ends (so an
interrupted benchmark keeps the runs it finished): the benchmark's start, the case, variant,
repeat and the figures above. ``benchmarks/viewer_pool.py FILE`` pools the pairs of many such
benchmarks, taken at different hours.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import queue
import statistics
import subprocess
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from tempfile import TemporaryDirectory

import numba
from viewer_pool import mean_bound, median_bound

from lpac_physics.config import Scenario, load_scenario
from lpac_physics.sim.registry import make_controller
from lpac_physics.sim.runner import run_controller
from lpac_physics.sim.worlds import build_field, initial_positions, scenario_rngs

ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Case:
    name: str
    scenario: str
    backend: str
    steps: int
    controller: str = "centralized-cvt"


CASES = {
    "mujoco-8": Case("mujoco-8", "px4-demo.toml", "mujoco", 600),  # 250 m, 8 X500s, 120 s
    "mujoco-16": Case("mujoco-16", "quickstart.toml", "mujoco", 150),
    "kinematic-32": Case("kinematic-32", "paper.toml", "kinematic", 900),  # 1024 m, 32 robots
    "mujoco-8-long": Case("mujoco-8-long", "px4-demo.toml", "mujoco", 3000),  # 600 s
    "kinematic-32-long": Case("kinematic-32-long", "paper.toml", "kinematic", 4500),
    # the README's main command, whole: 16 X500s fly the shipped LPAC policy for 180 s
    "quickstart": Case("quickstart", "quickstart.toml", "mujoco", 900, "lpac"),
}
CLOCK_TICKS_PER_S = os.sysconf("SC_CLK_TCK")
# Debian's headless Chromium, WebGL on the CPU (SwiftShader); the other viewer benchmarks too
CHROMIUM = ["/usr/bin/chromium", "--headless", "--no-sandbox", "--enable-unsafe-swiftshader",
            "--use-gl=angle", "--use-angle=swiftshader", "--window-size=900,600"]  # fmt: skip
# how Chromium shares the machine with the simulation (--browser PLACEMENT)
BROWSER_PREFIX = {
    "shared": [],  # wherever the scheduler puts it
    "pinned": ["taskset", "-c", "1"],  # CPU 1, the simulation and its thread pools on CPU 0
    "nice": ["nice", "-n", "19"],  # lowest priority: on the simulation's CPU it yields to it
    "idle": ["chrt", "--idle", "0"],  # SCHED_IDLE: only on a CPU with nothing else to run
}


def steal_ticks() -> tuple[int, int]:
    """(steal, total) CPU ticks since boot, all CPUs (the first line of /proc/stat)."""
    fields = [int(v) for v in Path("/proc/stat").read_text().split("\n")[0].split()[1:]]
    return fields[7], sum(fields[:8])


def stat_fields(pid: int) -> list[str] | None:
    """The fields of /proc/PID/stat after the command's name (state first); None once the
    process has exited."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None


def process_tree(root: int) -> set[int]:
    """Process ``root`` and its live descendants (/proc)."""
    parents: dict[int, int] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit() and (fields := stat_fields(int(entry.name))) is not None:
            parents[int(entry.name)] = int(fields[1])
    tree, frontier = {root}, [root]
    while frontier:
        parent = frontier.pop()
        children = [p for p, pp in parents.items() if pp == parent and p not in tree]
        tree.update(children)
        frontier.extend(children)
    return tree


def process_tree_cpu_s(root: int) -> float:
    """User + system CPU seconds of process ``root`` and its live descendants (/proc), plus
    the children it has reaped."""
    total = 0.0
    for pid in process_tree(root):
        if (fields := stat_fields(pid)) is None:
            continue  # exited meanwhile
        utime, stime, cutime, cstime = (int(v) for v in fields[11:15])
        total += (utime + stime + (cutime + cstime if pid == root else 0)) / CLOCK_TICKS_PER_S
    return total


def stop_browser(chrome: subprocess.Popen, timeout_s: float = 10.0) -> None:
    """Ends Chromium and waits until all its processes are gone (or zombies), not only the
    first, which the others outlived by up to 0.03 s in a check (BENCHMARKS.md, 2026-12-18)."""
    tree = process_tree(chrome.pid)
    chrome.terminate()
    chrome.wait()
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and any(alive(pid) for pid in tree - {chrome.pid}):
        time.sleep(0.05)


def alive(pid: int) -> bool:
    """Whether process ``pid`` exists and is not a zombie (/proc)."""
    fields = stat_fields(pid)
    return fields is not None and fields[0] != "Z"


class WarmBrowser:
    """One Meshcat server with Chromium on its page for a whole case (``live+warm``). Between
    its runs the page is idle (no frames come); it is not stopped, as Chromium's hang watchdog
    closes a page stopped for seconds."""

    def __init__(self, profile_dir: Path) -> None:
        from lpac_physics.viz.meshcat_viewer import MeshcatServer

        self.server = MeshcatServer().start()
        self.chrome = subprocess.Popen(
            [*CHROMIUM, f"--user-data-dir={profile_dir}", self.server.web_url],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )  # fmt: skip
        time.sleep(3.0)  # page loaded and connected

    def close(self) -> None:
        stop_browser(self.chrome)
        self.server.close()


class ThreadedLive:
    """A ``LiveSink`` that draws with a ``MeshcatSink`` on a thread of this process (the live
    viewer's design until 2026-12-17), with the same throttle as ``DrawingProcess``."""

    live = True

    def __init__(self, zmq_url: str, min_interval_s: float = 0.1, duty: float = 0.05) -> None:
        from lpac_physics.viz.frames import ViewStyle
        from lpac_physics.viz.meshcat_viewer import MeshcatSink

        self.sink = MeshcatSink.connect(zmq_url, ViewStyle())
        self.min_interval_s, self.duty = min_interval_s, duty
        self.error: str | None = None
        self.frames, self.frames_s, self.next_due_s = 0, 0.0, 0.0
        self._queue: queue.Queue = queue.Queue()
        self._idle = threading.Event()
        self._idle.set()
        self._thread = threading.Thread(target=self._work, daemon=True)
        self._thread.start()

    def begin(self, run, start) -> None:
        from lpac_physics.viz.frames import FrameBuilder

        self._builder = FrameBuilder(run, self.sink.style)
        self.sink.begin(run, self._builder)
        self.sink.frame(self._builder.update(start), start, self._builder)

    def ready(self, step: int, steps: int, now_s: float) -> bool:
        return (now_s >= self.next_due_s and self._idle.is_set()) or step == steps

    def frame(self, snap) -> None:
        self._idle.clear()
        self._queue.put(snap)

    def end(self, result) -> None:
        self.next_due_s = 0.0

    def close(self, wait_s: float = 30.0) -> None:
        if self._thread is not None:
            self._queue.put(None)
            self._thread.join()
            self._thread = None
            self.sink.close()

    def _work(self) -> None:
        from lpac_physics.viz.drawing_process import Pacing

        pacing = Pacing(min_interval_s=self.min_interval_s, duty=self.duty, viewer_duty=0.1)
        while (snap := self._queue.get()) is not None:
            start = time.monotonic()
            viewers = self.sink.frame(self._builder.update(snap), snap, self._builder)
            busy = time.monotonic() - start - viewers
            self.frames += 1
            self.frames_s += busy
            self.next_due_s = time.monotonic() + pacing.wait_s(busy, viewers)
            if self._queue.empty():
                self._idle.set()


class LoopClock:
    """An observer that only reads this thread's CPU time at the loop's start and end."""

    def on_start(self, run) -> None:
        self.cpu_s = -time.thread_time()

    def on_step(self, state) -> None:
        pass

    def on_end(self, result) -> None:
        self.cpu_s += time.thread_time()


def make_loop_times(sinks: list, chrome_pid: int | None, child_pid: int | None):
    """A ``VizObserver`` that reads this thread's, Chromium's and the drawing process's CPU
    times when the loop starts (after the scene's setup) and when it ends."""
    from lpac_physics.viz.observer import VizObserver

    class LoopTimes(VizObserver):
        def read(self) -> tuple[float, float, float]:
            return (time.thread_time(),
                    process_tree_cpu_s(chrome_pid) if chrome_pid is not None else 0.0,
                    process_tree_cpu_s(child_pid) if child_pid is not None else 0.0)  # fmt: skip

        def on_start(self, run) -> None:
            super().on_start(run)
            self.started = self.read()

        def on_end(self, result) -> None:
            self.ended = self.read()
            super().on_end(result)

        def in_loop(self) -> tuple[float, float, float]:
            """(this thread's, Chromium's, the drawing process's) CPU seconds in the loop."""
            return tuple(b - a for a, b in zip(self.started, self.ended, strict=True))

    return LoopTimes(sinks)


def case_world(case: Case, steps: int) -> tuple[Scenario, object, object]:
    """The case's scenario (on its backend, for ``steps``), world and start positions."""
    scenario = load_scenario(ROOT / "scenarios" / case.scenario).replace(
        **{"run.steps": steps, "run.backend": case.backend}
    )
    world_rng, robots_rng = scenario_rngs(scenario.seed)
    field = build_field(scenario, world_rng)
    return scenario, field, initial_positions(scenario, field, robots_rng)


def one_run(scenario: Scenario, field, starts, case: Case, variant: str, tmp: Path,
            browser: str | None, warm: WarmBrowser | None = None) -> dict[str, float]:  # fmt: skip
    from lpac_physics.viz.drawing_process import Pacing
    from lpac_physics.viz.meshcat_viewer import LiveViewer, MeshcatServer
    from lpac_physics.viz.replay import ReplayRecorder

    controller = make_controller(case.controller, scenario, field)
    if variant in ("none", "again"):
        clock = LoopClock()
        r = run_controller(controller, scenario, field, starts, case.steps, observers=(clock,))
        return {"loop_s": r.wall_time_s, "cpu_s": clock.cpu_s, "draw_s": 0.0,
                "frames_s": 0.0, "drain_s": 0.0, "frames": 0, "browser_cpu_s": 0.0,
                "child_cpu_s": 0.0, "viewers_s": 0.0, "metered_loss": 0.0,
                "copying": 0.0}  # fmt: skip
    server = chrome = None
    live = variant.startswith("live")
    if variant == "live+warm":
        assert warm is not None
        sink = LiveViewer(warm.server.zmq_url)
    elif live:
        server = MeshcatServer().start()
        if variant.startswith("live-loop@"):  # live-loop@D: the loop's duty D
            sink = LiveViewer(server.zmq_url, pacing=Pacing(loop_duty=float(variant[10:])))
        elif variant.startswith("live@"):  # live@D: the pages' duty D, the loop's loss unpaced
            pacing = Pacing(viewer_duty=float(variant[5:]), loop_duty=1.0)
            sink = LiveViewer(server.zmq_url, pacing=pacing)
        elif variant == "live-still":  # the page open on the scene, no frame in the loop
            sink = LiveViewer(server.zmq_url, pacing=Pacing(min_interval_s=1e9))
        elif variant in ("live", "live+nice", "live+idle"):
            sink = LiveViewer(server.zmq_url)
        else:
            sink = ThreadedLive(server.zmq_url)
        if browser == "pinned":  # the drawing process (spawned on CPU 0, as this one) too
            os.sched_setaffinity(sink.pid, {1})
        if browser:
            placement = variant.partition("+")[2] or browser
            chrome = subprocess.Popen(
                [*BROWSER_PREFIX[placement], *CHROMIUM, server.web_url],
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            )  # fmt: skip
            time.sleep(3.0)  # page loaded and connected before the run starts
    else:
        sink = ReplayRecorder(tmp / f"{case.name}.html")
    chrome_pid = chrome.pid if chrome is not None else None
    if variant == "live+warm":
        chrome_pid = warm.chrome.pid
    observer = make_loop_times([sink], chrome_pid, getattr(sink, "pid", None))
    try:
        r = run_controller(controller, scenario, field, starts, case.steps, observers=(observer,))
        cpu, browser_cpu, child_cpu = observer.in_loop()
        t = time.perf_counter()
        observer.close()
        drain = time.perf_counter() - t
    finally:
        if chrome is not None:
            stop_browser(chrome)
        if server is not None:
            server.close()
    return {"loop_s": r.wall_time_s, "cpu_s": cpu, "draw_s": observer.busy_s,
            "frames_s": sink.frames_s if live else 0.0, "drain_s": drain,
            "frames": sink.frames if live else observer.frames_drawn,
            "browser_cpu_s": browser_cpu, "child_cpu_s": child_cpu,
            "viewers_s": getattr(sink, "viewers_s", 0.0),
            "metered_loss": metered_loss(sink),
            "copying": observer.step_fraction or float("nan")}  # fmt: skip


@contextmanager
def torch_threads(variant: str) -> Iterator[str]:
    """PyTorch on N threads for a ``VARIANT:tN`` run (as given otherwise); yields VARIANT."""
    base, _, threads = variant.partition(":t")
    if not threads:
        yield base
        return
    import torch

    previous = torch.get_num_threads()
    torch.set_num_threads(int(threads))
    try:
        yield base
    finally:
        torch.set_num_threads(previous)


def metered_loss(sink) -> float:
    """The live viewer's own estimate of the loop time its frames cost, as a fraction of the
    loop (``DrawingProcess.loop_loss_fraction``); NaN where it has none."""
    fraction = getattr(sink, "loop_loss_fraction", None)
    return float("nan") if fraction is None else fraction


def paired_line(plain: list[dict[str, float]], variant: list[dict[str, float]]) -> str:
    """The variant's run against the no-viewer run of the same repeat, which ran next to it
    (seconds apart, where the medians compare runs minutes apart): median and range of the
    ratios, for the loop's wall time and for its thread's CPU time, and the wall ratios' mean
    and its standard error (the repeats' order alternates, so a steady drift of the machine's
    speed cancels in the mean of an even number of repeats, not in the median), and one-sided
    95 % upper bounds on the median (distribution-free, ``viewer_pool.median_bound``) and on the
    mean (Student's t: the ratios taken as independent draws)."""
    def ratios(key: str) -> list[float]:
        return sorted(v[key] / p[key] - 1 for p, v in zip(plain, variant, strict=True))

    wall, cpu = ratios("loop_s"), ratios("cpu_s")
    over = sum(r > 0.10 for r in wall)
    mean, error, bound = mean_bound(wall)
    median_up = median_bound(wall)  # NaN below 5 pairs
    median_text = "" if math.isnan(median_up) else f"upper bound {100 * median_up:+.1f} %; "
    return (f"paired with the no-viewer run of its repeat: wall "
            f"{100 * statistics.median(wall):+.1f} % "
            f"({median_text}{100 * wall[0]:+.1f} to {100 * wall[-1]:+.1f}, "
            f"{over} of {len(wall)} over +10 %; "
            f"mean {100 * mean:+.1f} +- {100 * error:.1f} %, one-sided 95 % "
            f"upper bound on the mean {100 * bound:+.1f} %), "
            f"loop thread CPU {100 * statistics.median(cpu):+.1f} % "
            f"({100 * cpu[0]:+.1f} to {100 * cpu[-1]:+.1f})")


def log_run(log: Path, record: dict[str, object]) -> None:
    """Appends ``record`` to ``log`` as one JSON line, flushed to disk (NaN written as null)."""
    line = json.dumps({k: None if isinstance(v, float) and math.isnan(v) else v
                       for k, v in record.items()})  # fmt: skip
    with log.open("a", encoding="utf-8") as f:
        f.write(line + "\n")
        f.flush()
        os.fsync(f.fileno())


def main() -> None:
    from lpac_physics.policy.threads import request_thread_invariant_products

    request_thread_invariant_products()  # before PyTorch's first product, as the CLI does
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--cases", nargs="+", default=["mujoco-8", "kinematic-32"],
                        choices=sorted(CASES))  # fmt: skip
    parser.add_argument("--variants", nargs="+", default=["none", "live", "record"],
                        help="none, again (none once more: an A/A control), live, "
                        "live+nice, live+idle (Chromium so placed), "
                        "live+warm (one Chromium kept on the page for the case), "
                        "live-still (the page open, no frame in the loop but the last), "
                        "live@D (viewer_duty D, the loop's loss not paced), live-loop@D "
                        "(loop_duty D), live-thread, record")

    parser.add_argument("--browser", nargs="?", const="shared", choices=sorted(BROWSER_PREFIX),
                        help="Chromium watches the live runs, placed so (default shared)")
    parser.add_argument("--numba-threads", type=int, default=1)
    parser.add_argument("--torch-threads", type=int, default=None,
                        help="PyTorch's threads for the LPAC policy (default: PyTorch's own)")
    parser.add_argument("--settle", type=float, default=2.0,
                        help="seconds to wait before each run, every variant alike (default 2)")
    parser.add_argument("--log", type=Path, default=None,
                        help="append each run to this file as a JSON line (viewer_pool.py)")
    args = parser.parse_args()
    if not 0 <= args.settle < math.inf:
        parser.error(f"--settle takes seconds >= 0, got {args.settle}")
    for variant in args.variants:
        variant, _, threads = variant.partition(":t")  # VARIANT:tN: PyTorch on N threads
        if threads and not threads.isdigit():
            parser.error(f"a variant's :tN suffix takes a thread count, got {threads!r}")
        if variant not in ("none", "again", "live", "live+nice", "live+idle", "live+warm",
                           "live-still", "live-thread", "record") and not (
                variant.startswith("live@") and 0 < float(variant[5:]) <= 1) and not (
                variant.startswith("live-loop@") and 0 < float(variant[10:]) <= 1):  # fmt: skip
            parser.error(f"unknown variant {variant!r}: none, again, live, live+nice, live+idle, "
                         "live+warm, live-still, live@D, live-loop@D, live-thread, record")
    if args.browser == "pinned":
        os.sched_setaffinity(0, {0})  # before Numba's and torch's threads start
    numba.set_num_threads(args.numba_threads)
    import torch

    if args.torch_threads is not None:
        torch.set_num_threads(args.torch_threads)
    steal0, total0 = steal_ticks()
    started = time.strftime("%Y-%m-%dT%H:%M:%S")
    print(f"{started[:16].replace('T', ' ')}, repeats {args.repeats}, browser {args.browser}, "
          f"PyTorch threads {torch.get_num_threads()}")
    with TemporaryDirectory() as tmp:
        for name in args.cases:
            case = CASES[name]
            scenario, field, starts = case_world(case, case.steps)
            warm_browser = None
            if "live+warm" in args.variants:
                warm_browser = WarmBrowser(Path(tmp) / f"profile-{name}")
            # warm-up: Numba kernels, MuJoCo, the viewer's imports (and the kept page's scene)
            warm = Case(case.name, case.scenario, case.backend, 2, case.controller)
            for variant in args.variants:
                with torch_threads(variant) as base_variant:
                    one_run(scenario, field, starts, warm, base_variant, Path(tmp), None,
                            warm_browser)  # fmt: skip
            runs: dict[str, list[dict[str, float]]] = {v: [] for v in args.variants}
            for repeat in range(args.repeats):
                # ABBA: the order flips each repeat, so a steady drift of the machine's speed
                # weighs on each variant alike within a pair of repeats
                order = args.variants if repeat % 2 == 0 else args.variants[::-1]
                for variant in order:
                    time.sleep(args.settle)
                    with torch_threads(variant) as base_variant:
                        run = one_run(scenario, field, starts, case, base_variant, Path(tmp),
                                      args.browser, warm_browser)  # fmt: skip
                    runs[variant].append(run)
                    if args.log is not None:
                        log_run(args.log, {"started": started, "case": name,
                                           "variant": variant, "repeat": repeat,
                                           "browser": args.browser,
                                           "settle_s": args.settle, **run})  # fmt: skip
            if warm_browser is not None:
                warm_browser.close()
            plain = [r["loop_s"] for r in runs.get("none", [])] or [float("nan")]
            base, base_min = statistics.median(plain), min(plain)
            print(f"\n{case.name}: {case.scenario} on {case.backend}, {case.controller}, "
                  f"{case.steps} steps, robots {scenario.robots.count}")
            for variant, rs in runs.items():
                med = {k: statistics.median(r[k] for r in rs) for k in rs[0]}
                each = " ".join(f"{r['loop_s']:.2f}" for r in rs)
                fastest = min(r["loop_s"] for r in rs)
                print(f"  {variant:>6}: loop median {med['loop_s']:6.2f} s "
                      f"{100 * (med['loop_s'] / base - 1):+5.1f} %, fastest {fastest:.2f} s "
                      f"{100 * (fastest / base_min - 1):+5.1f} % (runs {each})")
                print(f"          loop thread CPU {med['cpu_s']:5.2f} s; drawing: all "
                      f"{med['draw_s']:5.2f} s, live frames {med['frames_s']:5.2f} s "
                      f"({100 * med['frames_s'] / med['loop_s']:.1f} % of the loop), "
                      f"after the loop {med['drain_s']:4.2f} s; frames {med['frames']:.0f}")
                if med["child_cpu_s"]:
                    print(f"          drawing process CPU during the loop "
                          f"{med['child_cpu_s']:5.2f} s; waiting for the page to draw "
                          f"{med['viewers_s']:5.2f} s")
                if med["browser_cpu_s"]:
                    print(f"          Chromium CPU during the loop {med['browser_cpu_s']:5.2f} s "
                          f"({med['browser_cpu_s'] / med['loop_s']:.2f} of a core)")
                threads = variant.partition(":t")[2]
                plain_key = f"none:t{threads}" if f"none:t{threads}" in runs else "none"
                if variant != plain_key and plain_key in runs:
                    print(f"          against {plain_key}, " + paired_line(runs[plain_key], rs))
                metered = sorted(r["metered_loss"] for r in rs
                                 if not math.isnan(r["metered_loss"]))  # fmt: skip
                if variant.startswith("live") and metered and variant != "live-thread":
                    print(f"          the viewer's own estimate of the loop time its frames "
                          f"cost: median {100 * statistics.median(metered):+.1f} % "
                          f"({100 * metered[0]:+.1f} to {100 * metered[-1]:+.1f}); its "
                          f"observer's own time on the loop's thread {100 * med['copying']:.1f} %")
    steal1, total1 = steal_ticks()
    print(f"\nCPU steal during the benchmark: {100 * (steal1 - steal0) / (total1 - total0):.1f} %")


if __name__ == "__main__":
    main()
