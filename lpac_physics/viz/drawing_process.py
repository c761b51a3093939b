"""A live sink that draws in a process of its own, so that drawing takes nothing from the loop.

A drawing thread in the simulation's process would share its interpreter lock: for every
frame it holds the lock through the frame's NumPy and msgpack work, and the run loop
waits. ``DrawingProcess`` spawns a child that owns a ``ProcessSink`` (the Meshcat one:
``meshcat_viewer.MeshcatSink``) and a ``FrameBuilder``; the run loop's thread only copies a
``Snapshot`` and queues it (a multiprocessing queue: its feeder thread writes the pipe, so
queueing never blocks). A snapshot carries only the history rows the child does not have yet;
the child keeps the run's whole history for the trajectories.

Messages to the child: ``("start", ViewRun)``, ``("frame", (Snapshot, first_history_row))``,
``None`` (stop). From it: ``("started", pages_synced)``,
``("drew", (drawing_s, pages_s, pages_on_cpu))``, ``("error", message)``, after which it exits.
"""

from __future__ import annotations

import multiprocessing
import time
from collections.abc import Callable
from dataclasses import replace
from multiprocessing.connection import Connection
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from lpac_physics.parallel import ignore_sigint, sigint_blocked
from lpac_physics.viz.frames import FrameBuilder, FrameUpdate, Snapshot, ViewRun, ViewStyle

if TYPE_CHECKING:
    from lpac_physics.sim.runner import ControllerResult


class ProcessSink(Protocol):
    """What a drawing process draws with: ``begin`` once per run, before its loop (its
    ``pages_synced`` is then reported), ``frame`` for each frame (returning how long it then
    waited for its viewers to show the frame, 0 if it does not wait; its ``viewers_on_cpu`` is
    then reported), ``close`` at the end."""

    style: ViewStyle  # the child's FrameBuilder draws with it
    pages_synced: int
    viewers_on_cpu: bool  # whether a viewer that showed the last frame renders on the CPU

    def begin(self, run: ViewRun, builder: FrameBuilder) -> None: ...

    def frame(self, update: FrameUpdate, snap: Snapshot, builder: FrameBuilder) -> float: ...

    def close(self) -> None: ...


def frame_wait_s(drawing_s: float, viewers_s: float, min_interval_s: float, duty: float,
                 viewer_duty: float) -> float:  # fmt: skip
    """How long after a frame the next may be sent: each share of wall time (drawing, waiting
    for the viewers) kept to its duty, and never sooner than ``min_interval_s``."""
    return max(min_interval_s, drawing_s * (1.0 - duty) / duty,
               viewers_s * (1.0 - viewer_duty) / viewer_duty)  # fmt: skip


class DrawingProcess:
    """A live sink (``observer.LiveSink``): a ``ProcessSink`` in a drawing process of its own.

    The run loop's thread only copies a snapshot and queues it; building the frame (NumPy,
    msgpack) and sending it happen in the child, on another core, so the loop never waits for
    the interpreter lock a drawing thread would hold. A frame is offered only when the child
    has drawn the previous one and the throttle allows, so frames are dropped, never queued
    up (the last step's is always drawn). The child ignores Ctrl-C; ``close`` stops it.

    Args:
      make_sink: makes the sink, in the child (picklable: a top-level function or a partial).
      min_interval_s: at most one frame per this (wall) time.
      duty: at most this fraction of wall time spent drawing: after a frame that took b
        seconds to build and send, the next waits b (1 - duty) / duty.
      viewer_duty: at most this fraction of wall time spent waiting for the viewers (a
        browser) to show a frame: after a wait of v seconds the next frame waits
        v (1 - viewer_duty) / viewer_duty. Either way the frame rate follows what the
        viewers can show.
      cpu_viewer_duty: ``viewer_duty`` after a frame that a viewer rendering on the CPU
        showed (the sink's ``viewers_on_cpu``). The Meshcat server binds 127.0.0.1, so such a
        browser runs on the simulation's machine and takes its cores while it draws (on a
        2-core machine, headless Chromium on SwiftShader used about a tenth of a core and
        slowed the run by 3 to 18 %; BENCHMARKS.md); one with a GPU hardly takes them.
    """

    live = True

    def __init__(
        self, make_sink: Callable[[], ProcessSink], min_interval_s: float = 0.1,
        duty: float = 0.05, viewer_duty: float = 0.1, cpu_viewer_duty: float = 0.05,
    ) -> None:  # fmt: skip
        for name, value in (("duty", duty), ("viewer_duty", viewer_duty),
                            ("cpu_viewer_duty", cpu_viewer_duty)):  # fmt: skip
            if not 0 < value <= 1:
                raise ValueError(f"{name} must be in (0, 1], got {value}")
        self.viewer_duty = float(viewer_duty)
        self.cpu_viewer_duty = float(cpu_viewer_duty)
        self.min_interval_s = float(min_interval_s)
        self.duty = float(duty)
        self.next_due_s = 0.0
        self.frames = 0  # frames drawn
        self.frames_s = 0.0  # the drawing process's time building and sending them
        self.viewers_s = 0.0  # its time waiting for the viewers to show them
        self.frames_on_cpu = 0  # frames a viewer rendering on the CPU showed
        self.pages_synced = 0  # pages that had drawn the last run's scene before it started
        self.error: str | None = None
        self._sent = 0
        self._started = False
        self._history_sent = 0  # history rows the child has
        context = multiprocessing.get_context("spawn")
        self._commands = context.Queue()  # a feeder thread writes: sending never blocks
        self._acks, child_acks = context.Pipe(duplex=False)
        self._process = context.Process(
            target=_draw, args=(self._commands, child_acks, make_sink),
            name="lpac-viewer", daemon=True,
        )  # fmt: skip
        with sigint_blocked():
            self._process.start()
        child_acks.close()

    @property
    def pid(self) -> int | None:
        """The drawing process's id (None once closed)."""
        return None if self._process is None else self._process.pid

    def begin(self, run: ViewRun) -> None:
        """Sends the run's scene and waits until it is drawn (and the watching pages synced)."""
        self._history_sent = 0
        self.next_due_s = 0.0
        self._started = False
        if self._put(("start", run)):
            self._wait(lambda: self._started)

    def ready(self, step: int, steps: int, now_s: float) -> bool:
        """Whether to send the frame of ``step`` now (cheap: called on every step)."""
        if now_s < self.next_due_s and step != steps:
            return False
        self._drain()  # the previous frame's answer sets when the next is due
        if self.error is not None:
            return False
        return step == steps or (self._sent == self.frames and now_s >= self.next_due_s)

    def frame(self, snap: Snapshot) -> None:
        """Queues a frame; the history rows the child lacks go with it."""
        first = self._history_sent
        rows = snap.history[first : snap.step + 1].copy()
        self._history_sent = snap.step + 1
        if self._put(("frame", (replace(snap, history=rows), first))):
            self._sent += 1

    def end(self, result: ControllerResult) -> None:
        self.next_due_s = 0.0

    def close(self, wait_s: float = 30.0) -> None:
        """Lets the child draw what is queued (up to ``wait_s``; 0: not at all), then stops it.
        Idempotent; ``error`` keeps what failed."""
        if self._process is None:
            return
        if wait_s > 0 and self._put(None):
            self._process.join(wait_s)
        if self._process.is_alive():
            self._process.terminate()
            self._commands.cancel_join_thread()
        self._process.join()
        self._drain(exiting=True)
        self._commands.close()
        self._acks.close()
        self._process = None

    # --- the parent's side of the drawing process -----------------------------------------------
    def _put(self, message: object) -> bool:
        if self.error is not None:
            return False
        if not self._process.is_alive():
            self._fail_exited()
            return False
        self._commands.put(message)
        return True

    def _wait(self, done: Callable[[], bool]) -> None:
        while self.error is None and not done():
            if self._acks.poll(0.1):
                self._drain()
            elif not self._process.is_alive():
                self._drain()
                self._fail_exited()

    def _drain(self, exiting: bool = False) -> None:
        """Reads the child's acknowledgements; at its end of file it has exited, which is a
        failure unless it was told to (``exiting``)."""
        try:
            while self._acks.poll():
                kind, value = self._acks.recv()
                if kind == "drew":
                    drawing_s, viewers_s, on_cpu = value
                    self.frames += 1
                    self.frames_s += drawing_s
                    self.viewers_s += viewers_s
                    self.frames_on_cpu += on_cpu
                    viewer_duty = self.cpu_viewer_duty if on_cpu else self.viewer_duty
                    self.next_due_s = time.monotonic() + frame_wait_s(
                        drawing_s, viewers_s, self.min_interval_s, self.duty, viewer_duty)
                elif kind == "started":
                    self.pages_synced, self._started = value, True
                else:
                    self.error = self.error or value
        except (EOFError, OSError):
            if not exiting:
                self._fail_exited()

    def _fail_exited(self) -> None:
        if self.error is None:
            code = self._process.exitcode if self._process is not None else None
            self.error = f"the drawing process exited (exit code {code})"


def _draw(commands: Any, acks: Connection, make_sink: Callable[[], ProcessSink]) -> None:
    """The drawing process: builds frames and hands them to its sink until told to stop."""
    ignore_sigint()
    sink: ProcessSink | None = None
    try:
        sink = make_sink()
        builder: FrameBuilder | None = None
        history = np.zeros((1, 0, 3))
        while (message := commands.get()) is not None:
            kind, payload = message
            start = time.monotonic()
            if kind == "start":
                history = np.zeros((payload.steps + 1, payload.num_robots, 3))
                builder = FrameBuilder(payload, sink.style)
                sink.begin(payload, builder)
                acks.send(("started", sink.pages_synced))
            else:
                snap, first = payload
                history[first : first + len(snap.history)] = snap.history
                snap = replace(snap, history=history)
                viewers_s = sink.frame(builder.update(snap), snap, builder)
                acks.send(("drew", (time.monotonic() - start - viewers_s, viewers_s,
                                    sink.viewers_on_cpu)))  # fmt: skip
    except Exception as error:  # reported by the parent's close(); the run goes on
        acks.send(("error", str(error) or type(error).__name__))
    finally:
        if sink is not None:
            sink.close()
