"""The live sink's drawing process (``viz.drawing_process``): what it draws is what the run did,
it draws in another process, and its failures, death and Ctrl-C are handled."""

from __future__ import annotations

import os
import pickle
import signal
import subprocess
import sys
import time
from dataclasses import replace
from functools import partial
from pathlib import Path

import numpy as np
import pytest
from test_viewer import Recording, run_with, small_run

from lpac_physics.viz.drawing_process import DrawingProcess, Pacing
from lpac_physics.viz.frames import FrameBuilder, FrameUpdate, Snapshot, ViewRun, ViewStyle
from lpac_physics.viz.loop_loss import MIN_CLEAN_STEPS
from lpac_physics.viz.observer import VizObserver

# frames as fast as the child draws them, once the loop's step time is known (MIN_CLEAN_STEPS)
UNPACED = Pacing(min_interval_s=0.0, unwatched_interval_s=0.0, duty=1.0, viewer_duty=1.0,
                 loop_duty=1.0)  # fmt: skip


class KeepingSink:
    """A ``ProcessSink`` that keeps what it draws and writes it to ``out`` when closed; it fails
    on frame ``fail_at`` (counting from 1) when given."""

    def __init__(self, out: Path, fail_at: int | None = None, viewers_s: float = 0.0,
                 on_cpu: bool = False, viewers: int = 0) -> None:  # fmt: skip
        self.out, self.fail_at = out, fail_at
        # reported for each frame
        self.viewers_s, self.viewers_on_cpu, self.viewers = viewers_s, on_cpu, viewers
        self.style = ViewStyle()
        self.pages_synced = 0
        self.kept: dict = {"pid": os.getpid(), "runs": [], "frames": [], "times": []}

    def begin(self, run: ViewRun, builder: FrameBuilder) -> None:
        self.kept["runs"].append((run.controller, run.steps, run.num_robots))
        self.pages_synced = 7  # reported back as the pages synced

    def frame(self, update: FrameUpdate, snap: Snapshot, builder: FrameBuilder) -> float:
        if self.fail_at is not None and len(self.kept["frames"]) + 1 == self.fail_at:
            raise OSError("no route to the viewer")
        whole = builder.trail_between(snap.history, 0, snap.step).segments
        self.kept["frames"].append((update.step, update.drone_poses[:, :3, 3],
                                    update.trail.segments, whole))  # fmt: skip
        self.kept["times"].append(time.monotonic())  # system-wide: the parent can compare
        return self.viewers_s

    def close(self) -> None:
        self.out.write_bytes(pickle.dumps(self.kept))


def segments(path: np.ndarray, start: int, stop: int) -> np.ndarray:
    """Each robot's (x, y) path from step ``start`` to ``stop`` as (S, 2, 2) segments, in the
    order ``FrameBuilder.trail_between`` gives them (step-major, then robot)."""
    return np.stack([path[start:stop], path[start + 1 : stop + 1]], axis=2).reshape(-1, 2, 2)


def drawn(out: Path) -> dict:
    return pickle.loads(out.read_bytes())


def test_the_drawing_process_draws_what_the_run_did(tmp_path: Path) -> None:
    """As many frames as the child can draw (no throttle): each frame's drone positions, its
    trajectory piece since the frame before and the whole trajectory so far equal the run's
    positions (the same run, recorded in this process), so the history rows the child gets
    with each snapshot add up to the run's history. The first frame, the drones where they
    start, is drawn before the loop's first step; the loop's own frames wait for the meter's
    clean steps."""
    scenario, field, starts = small_run(steps=60)
    reference = Recording()
    run_with(reference, scenario, field, starts)
    path = np.array(reference.positions)  # (steps + 1, N, 2)

    out = tmp_path / "drawn.pkl"
    live = DrawingProcess(partial(KeepingSink, out), pacing=UNPACED)
    first_step_s = []

    class Stamped(VizObserver):
        def on_step(self, state) -> None:
            if not first_step_s:
                first_step_s.append(time.monotonic())
            super().on_step(state)

    with Stamped([live]) as observer:
        run_with(observer, scenario, field, starts)
    assert live.frames >= 2 and live.pages_synced == 7 and live.error is None
    kept = drawn(out)
    assert kept["pid"] != os.getpid()  # drawn in another process
    assert kept["runs"] == [("centralized-cvt", 60, 8)]
    steps = [f[0] for f in kept["frames"]]
    assert steps[0] == 0 and steps[-1] == 60 and steps == sorted(set(steps))
    assert kept["times"][0] < first_step_s[0] < kept["times"][1]
    assert steps[1] >= MIN_CLEAN_STEPS
    previous = 0
    for step, positions, piece, whole in kept["frames"]:
        np.testing.assert_allclose(positions[:, :2], path[step])
        np.testing.assert_allclose(piece[:, :, :2], segments(path, previous, step), atol=1e-4)
        np.testing.assert_allclose(whole[:, :, :2], segments(path, 0, step), atol=1e-4)
        previous = step


def test_a_sink_that_fails_in_the_child_is_reported_and_the_run_goes_on(tmp_path: Path) -> None:
    scenario, field, starts = small_run(steps=20)
    live = DrawingProcess(partial(KeepingSink, tmp_path / "d.pkl", fail_at=2), pacing=UNPACED)
    observer = VizObserver([live])
    result = run_with(observer, scenario, field, starts)
    assert len(result.normalized_cost) == 21
    with pytest.raises(RuntimeError, match="viewer failed: no route to the viewer"):
        observer.close()
    assert len(drawn(tmp_path / "d.pkl")["frames"]) == 1  # the child closed its sink


def test_a_killed_drawing_process_is_reported_and_the_run_goes_on(tmp_path: Path) -> None:
    class KillAtStep5(VizObserver):
        def on_step(self, state) -> None:
            if state.step == 5:
                os.kill(live.pid, signal.SIGKILL)
            super().on_step(state)

    scenario, field, starts = small_run(steps=40)
    live = DrawingProcess(partial(KeepingSink, tmp_path / "d.pkl"), pacing=UNPACED)
    observer = KillAtStep5([live])
    result = run_with(observer, scenario, field, starts)
    assert len(result.normalized_cost) == 41
    with pytest.raises(RuntimeError, match=r"drawing process exited \(exit code -9\)"):
        observer.close()


def test_the_drawing_process_ignores_ctrl_c(tmp_path: Path) -> None:
    """A terminal's Ctrl-C reaches the whole process group; the child must not die of it (with
    a traceback of its own) but go on until its parent stops it."""
    scenario, field, starts = small_run(steps=20)
    live = DrawingProcess(partial(KeepingSink, tmp_path / "d.pkl"), pacing=UNPACED)
    with VizObserver([live]) as observer:
        os.kill(live.pid, signal.SIGINT)
        run_with(observer, scenario, field, starts)
    assert live.error is None and live.frames >= 2
    assert drawn(tmp_path / "d.pkl")["frames"][-1][0] == 20


def test_an_interrupted_run_stops_the_drawing_process_at_once(tmp_path: Path) -> None:
    """Leaving the observer on an error (Ctrl-C in the run) terminates the child instead of
    letting it draw what is queued; the error comes through."""
    live = DrawingProcess(partial(KeepingSink, tmp_path / "d.pkl"))
    pid = live.pid
    with pytest.raises(KeyboardInterrupt), VizObserver([live]):
        raise KeyboardInterrupt
    assert live.pid is None
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)


# a program whose drawing process crashes while it starts, before reading the run's scene
CRASHING_CHILD = """
import os, sys, time
sys.path.insert(0, sys.argv[1])
from test_viewer import run_with, small_run
from lpac_physics.viz.drawing_process import DrawingProcess
from lpac_physics.viz.observer import VizObserver

def crash_while_starting():
    time.sleep(2.0)  # the parent has queued the scene (its world: megabytes) by then
    os._exit(3)  # as a crash in a native library would: no error reported

if __name__ == "__main__":
    scenario, field, starts = small_run(steps=5)
    observer = VizObserver([DrawingProcess(crash_while_starting)])
    run_with(observer, scenario, field, starts)
    try:
        observer.close()
    except RuntimeError as error:
        print(error, flush=True)
"""


def test_a_program_whose_drawing_process_crashed_exits(tmp_path: Path) -> None:
    """The scene queued for a child that died before reading it is more than a pipe holds, so
    the queue's feeder thread blocks writing it; the program must still exit (it hung at
    interpreter exit, joining that thread, before ``close`` cancelled the join)."""
    script = tmp_path / "crashing_child.py"
    script.write_text(CRASHING_CHILD)
    done = subprocess.run([sys.executable, str(script), str(Path(__file__).parent)],
                          capture_output=True, text=True, timeout=60)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "the drawing process exited (exit code 3)" in done.stdout


# a program killed (SIGKILL: no cleanup of its own) while its drawing process waits for a frame
KILLED_PARENT = """
import os, signal, sys
sys.path.insert(0, sys.argv[1])
from functools import partial
from pathlib import Path
from test_drawing_process import KeepingSink
from test_viewer import run_with, small_run
from lpac_physics.viz.drawing_process import DrawingProcess
from lpac_physics.viz.observer import VizObserver

if __name__ == "__main__":
    scenario, field, starts = small_run(steps=5)
    live = DrawingProcess(partial(KeepingSink, Path(sys.argv[2])))
    run_with(VizObserver([live]), scenario, field, starts)
    print(live.pid, flush=True)
    os.kill(os.getpid(), signal.SIGKILL)
"""


def running(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie no longer does: an orphan's reaper may be slow)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def test_a_drawing_process_whose_parent_was_killed_exits(tmp_path: Path) -> None:
    """The child reads its parent's messages from a pipe, whose end it sees when the parent
    dies: it closes its sink and exits instead of waiting for a frame for ever (as it did
    reading a multiprocessing queue)."""
    script, out, printed = tmp_path / "killed_parent.py", tmp_path / "d.pkl", tmp_path / "out"
    script.write_text(KILLED_PARENT)
    with printed.open("w") as stdout:  # a file, not a pipe: an orphan would hold a pipe open
        done = subprocess.run([sys.executable, str(script), str(Path(__file__).parent),
                               str(out)], stdout=stdout, stderr=subprocess.STDOUT,
                              timeout=60)  # fmt: skip
    assert done.returncode == -signal.SIGKILL, printed.read_text()
    child = int(printed.read_text())
    try:
        deadline = time.monotonic() + 20
        while running(child):
            assert time.monotonic() < deadline, "the orphaned drawing process went on running"
            time.sleep(0.05)
    finally:
        if running(child):
            os.kill(child, signal.SIGKILL)
    assert drawn(out)["frames"][0][0] == 0  # it closed its sink on the way out


def test_the_drawing_process_leaves_nothing_to_the_resource_tracker(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """No named semaphores (a multiprocessing queue makes three): the resource tracker has
    nothing to warn of, whenever and however the program ends."""
    from multiprocessing import get_context, resource_tracker

    registered: list[tuple[str, str]] = []
    register = resource_tracker.register
    monkeypatch.setattr(resource_tracker, "register",
                        lambda name, rtype: (registered.append((name, rtype)),
                                             register(name, rtype)))  # fmt: skip
    get_context("spawn").Queue().close()
    assert [rtype for _, rtype in registered] == ["semaphore"] * 3  # the check sees them
    registered.clear()
    scenario, field, starts = small_run(steps=20)
    live = DrawingProcess(partial(KeepingSink, tmp_path / "d.pkl"), pacing=UNPACED)
    with VizObserver([live]) as observer:
        run_with(observer, scenario, field, starts)
    assert live.frames >= 2 and live.error is None
    assert registered == []


def test_pacing_arguments_are_checked() -> None:
    for name, value in (("duty", 0.0), ("viewer_duty", 1.5), ("loop_duty", -0.1),
                        ("min_interval_s", float("nan")),
                        ("unwatched_interval_s", -1.0)):  # fmt: skip
        with pytest.raises(ValueError, match=name):
            Pacing(**{name: value})


@pytest.mark.parametrize("on_cpu", [False, True])
def test_a_frame_waits_by_the_viewer_duty_and_frames_on_the_cpu_are_counted(
    tmp_path: Path, on_cpu: bool
) -> None:
    """Viewers that took 1 s to show a frame: the next waits 9 s at viewer_duty 10 %, whether
    or not the sink says a viewer renders on the CPU (a page on SwiftShader), which is counted.
    The start frame (before the loop) and the last are drawn (the last always is), none
    between."""
    scenario, field, starts = small_run(steps=20)
    sink = partial(KeepingSink, tmp_path / "d.pkl", viewers_s=1.0, on_cpu=on_cpu, viewers=1)
    live = DrawingProcess(sink, Pacing(viewer_duty=0.1))
    with VizObserver([live]) as observer:
        run_with(observer, scenario, field, starts)
    drawn_s, _, viewers_s, _ = live._drawn  # the last frame's answer, when it came
    assert live.frames == 2 and live.frames_on_cpu == (2 if on_cpu else 0)  # start and last
    assert viewers_s == 1.0 and live.next_due_s - drawn_s >= 9.0 - 1e-9


class SlowedClock:
    """A monotonic clock that runs ``slowed_s`` ahead of the real one each time ``slow`` is
    called: a step's time, as the run loop's observer and live sink see it, made longer."""

    def __init__(self) -> None:
        self.ahead_s = 0.0

    def __call__(self) -> float:
        return time.monotonic() + self.ahead_s

    def slow(self, by_s: float) -> None:
        self.ahead_s += by_s


@pytest.mark.parametrize("loop_duty", [1.0, 0.05])
def test_the_loop_time_frames_cost_is_measured_and_kept_to_the_loop_duty(
    tmp_path: Path, loop_duty: float
) -> None:
    """On the clock the observer and the sink read, every step of the run takes 1 s longer,
    and a step while a frame is in flight 13 s longer (and 10 ms slept, so that the frame is
    drawn within the step): so long that the steps' real times hardly count, even on a loaded
    machine. The sink's estimate of the loop time lost to frames is the 12.1 s more a busy step
    took; with ``loop_duty`` 5 % the frames are spaced so that the loss stays near 5 % of the
    loop's time, without (1.0) they follow each other (``MIN_CLEAN_STEPS`` after each settling
    phase) and the loss is a third of it or more."""
    clock = SlowedClock()
    live = DrawingProcess(partial(KeepingSink, tmp_path / "d.pkl"),
                          replace(UNPACED, loop_duty=loop_duty), clock=clock)  # fmt: skip
    phases: list[list[int]] = []  # the steps that ran while a frame was in flight
    last_busy = False

    class SlowSteps(VizObserver):
        def on_step(self, state) -> None:
            nonlocal last_busy
            busy = live.loop_loss.in_flight  # as the step that ends now ran
            clock.slow(13.0 if busy else 1.0)
            if busy:
                time.sleep(0.01)
                if not last_busy:
                    phases.append([])
                phases[-1].append(state.step)
            last_busy = busy
            super().on_step(state)

    scenario, field, starts = small_run(steps=1500)
    with SlowSteps([live], clock=clock) as observer:
        run_with(observer, scenario, field, starts)
    meter = live.loop_loss
    # the last frame may be in flight, or settling, at the end
    estimated = phases if meter.estimated == len(phases) else phases[:-1]
    busy_steps = sum(len(p) for p in estimated)
    assert meter.estimated == len(estimated) >= 2, (meter, phases)
    # what was added to those steps; their real times (a few ms, up to ~0.15 s on a loaded
    # machine, where the drawing process takes from the loop too) differ little
    lost_s = 12.1 * busy_steps
    assert meter.lost_s == pytest.approx(lost_s, rel=0.08), (meter, phases)
    if loop_duty == 1.0:
        assert meter.fraction > 0.25, meter
    else:
        assert 0.02 < meter.fraction < 0.08, (meter, phases)


def test_frames_wait_in_proportion_to_drawing_to_the_viewers_and_to_the_loop_loss() -> None:
    """A frame that took 0.05 s to draw (5 %: the next after 0.95 s), whose viewers took 0.3 s
    to show it (20 %: after 1.2 s), or that cost the loop 0.1 s (5 %: after 1.9 s); whichever
    is longest; never before the minimum; a negative loss estimate is none."""
    pacing = Pacing(min_interval_s=0.1, duty=0.05, viewer_duty=0.2, loop_duty=0.05)
    assert pacing.wait_s(0.05, 0.0) == pytest.approx(0.95)
    assert pacing.wait_s(0.05, 0.3) == pytest.approx(1.2)
    assert pacing.wait_s(0.05, 0.3, 0.1) == pytest.approx(1.9)
    assert pacing.wait_s(0.001, 0.001, -0.5) == 0.1
    # a frame no viewer showed: the next after unwatched_interval_s (1 s) at least
    assert pacing.wait_s(0.05, 0.0, watched=False) == 1.0
    assert pacing.wait_s(0.05, 0.3, 0.1, watched=False) == pytest.approx(1.9)


@pytest.mark.parametrize("viewers", [0, 1])
def test_frames_no_viewer_watches_come_at_most_every_unwatched_interval(
    tmp_path: Path, viewers: int
) -> None:
    """On the loop's clock every step takes 0.02 s longer (and 10 ms of real sleep). With no
    viewer showing the frames they are at least ``unwatched_interval_s`` (1 s) apart on that
    clock; with one watching, nothing else paces them (``UNPACED``): the next is due at once.
    Gaps are read on the loop's clock, so a loaded machine changes how many steps lie between
    frames, not what is asserted."""
    clock = SlowedClock()
    live = DrawingProcess(partial(KeepingSink, tmp_path / "d.pkl", viewers=viewers),
                          replace(UNPACED, unwatched_interval_s=1.0), clock=clock)  # fmt: skip
    step_clock: dict[int, float] = {}

    class SlowSteps(VizObserver):
        def on_step(self, state) -> None:
            clock.slow(0.02)
            time.sleep(0.01)
            step_clock[state.step] = clock()
            super().on_step(state)

    scenario, field, starts = small_run(steps=400)
    with SlowSteps([live], clock=clock) as observer:
        run_with(observer, scenario, field, starts)
    steps = [f[0] for f in drawn(tmp_path / "d.pkl")["frames"]][:-1]  # the last always comes
    # from the first loop frame on: the start frame's answer came before step 0
    gaps_s = np.diff([step_clock[k] for k in steps[1:]])
    wait_s = live.next_due_s - live._drawn[0]  # what the last answer made the next frame wait
    if viewers:
        assert wait_s < 1.0 and len(steps) >= 4, (steps, wait_s)
    else:
        assert wait_s >= 1.0 and len(steps) >= 3 and gaps_s.min() >= 1.0, (steps, gaps_s)
