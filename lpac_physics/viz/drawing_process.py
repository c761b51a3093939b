"""A live sink that draws in a process of its own, so that drawing takes nothing from the loop.

A drawing thread in the simulation's process would share its interpreter lock: for every
frame it holds the lock through the frame's NumPy and msgpack work, and the run loop
waits. ``DrawingProcess`` spawns a child that owns a ``ProcessSink`` (the Meshcat one:
``meshcat_viewer.MeshcatSink``) and a ``FrameBuilder``; the run loop's thread only copies a
``Snapshot`` and queues it (``Outbox``: a thread of its own writes the pipe, so queueing never
blocks). A snapshot carries only the history rows the child does not have yet; the child keeps
the run's whole history for the trajectories.

Messages to the child: ``("start", (ViewRun, start Snapshot))``,
``("frame", (Snapshot, first_history_row))``, ``None`` (stop). From it:
``("started", (pages_synced, drawing_s, pages_s, pages_on_cpu, pages))`` (all but the first: of
the start frame), ``("drew", (drawing_s, pages_s, pages_on_cpu, pages))``, ``("error", message)``,
after which it exits.
"""

from __future__ import annotations

import multiprocessing
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, replace
from multiprocessing.connection import Connection
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from lpac_physics.parallel import ignore_sigint, sigint_blocked
from lpac_physics.viz.frames import FrameBuilder, FrameUpdate, Snapshot, ViewRun, ViewStyle
from lpac_physics.viz.loop_loss import MIN_CLEAN_STEPS, LoopLossMeter

if TYPE_CHECKING:
    from lpac_physics.sim.runner import ControllerResult


class ProcessSink(Protocol):
    """What a drawing process draws with: ``begin`` once per run, before its loop (its
    ``pages_synced`` is then reported), ``frame`` for each frame (returning how long it then
    waited for its viewers to show the frame, 0 if it does not wait; its ``viewers`` and
    ``viewers_on_cpu`` are then reported), ``close`` at the end."""

    style: ViewStyle  # the child's FrameBuilder draws with it
    pages_synced: int
    viewers: int  # viewers that showed the last frame
    viewers_on_cpu: bool  # whether a viewer that showed the last frame renders on the CPU

    def begin(self, run: ViewRun, builder: FrameBuilder) -> None: ...

    def frame(self, update: FrameUpdate, snap: Snapshot, builder: FrameBuilder) -> float: ...

    def close(self) -> None: ...


@dataclass(frozen=True, kw_only=True)
class Pacing:
    """When the frame after one may be sent: each share kept to its duty, never sooner than
    ``min_interval_s``, nor than ``unwatched_interval_s`` after a frame no viewer showed.

    Args:
      min_interval_s: at most one frame per this (wall) time.
      unwatched_interval_s: at most one frame per this time while no viewer watches (the
        server keeps the scene for a page that opens later: it is at most this stale, and the
        frame after one that a page showed is paced as usual).
      duty: at most this fraction of wall time spent building and sending frames.
      viewer_duty: at most this fraction spent waiting for the viewers to show them.
      loop_duty: at most this fraction of the run loop's time lost to frames, as measured on
        its steps (``loop_loss``). 3 %, not 5 %: with a page on the CPU of a 2-vCPU machine,
        paired runs found up to three times what the meter saw (BENCHMARKS.md, 2026-12-17).
    """

    min_interval_s: float = 0.1
    unwatched_interval_s: float = 1.0
    duty: float = 0.05
    viewer_duty: float = 0.1
    loop_duty: float = 0.03

    def __post_init__(self) -> None:
        for name in ("min_interval_s", "unwatched_interval_s"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0 s, got {getattr(self, name)}")
        for name in ("duty", "viewer_duty", "loop_duty"):
            if not 0 < getattr(self, name) <= 1:
                raise ValueError(f"{name} must be in (0, 1], got {getattr(self, name)}")

    def wait_s(self, drawing_s: float, viewers_s: float, loss_s: float = 0.0,
               watched: bool = True) -> float:  # fmt: skip
        """The wait after a frame that took ``drawing_s`` to build and send, ``viewers_s`` to
        be shown, and cost the loop ``loss_s``, and that a viewer showed (``watched``) or
        none did: a share s of a duty d waits s (1 - d) / d."""
        least = self.min_interval_s if watched else max(self.min_interval_s,
                                                        self.unwatched_interval_s)  # fmt: skip
        return max(least, drawing_s * (1.0 - self.duty) / self.duty,
                   viewers_s * (1.0 - self.viewer_duty) / self.viewer_duty,
                   max(loss_s, 0.0) * (1.0 - self.loop_duty) / self.loop_duty)  # fmt: skip


DEFAULT_PACING = Pacing()

# s to wait for a child whose pipe has closed to be reaped, so that its exit code is known
EXIT_REAP_S = 2.0


class Outbox:
    """Messages to a child process, written to a pipe by a thread of their own, so that ``put``
    never blocks (a run's scene is megabytes: more than a pipe holds).

    A multiprocessing queue does the same with a feeder thread, but it also makes three named
    semaphores, which the resource tracker warns of ("leaked semaphore objects") if the process
    ends without their finalizers having run; a pipe has nothing to leak. The thread owns the
    connection from here on and closes it when it stops: once the outbox is closed, after the
    message it is writing, or at once if the child has gone (the pipe is broken).
    """

    def __init__(self, connection: Connection) -> None:
        self._connection = connection
        self._pending: deque[object] = deque()
        self._changed = threading.Condition()
        self._closed = False
        self._thread = threading.Thread(target=self._write, name="lpac-viewer-outbox",
                                        daemon=True)  # fmt: skip
        self._thread.start()

    def put(self, message: object) -> None:
        with self._changed:
            if self._closed:
                raise ValueError("the outbox is closed")
            self._pending.append(message)
            self._changed.notify()

    def close(self, wait_s: float = 1.0) -> None:
        """Drops what is not written yet (the child will never read it) and stops the thread,
        waiting up to ``wait_s`` for the message it may be writing. Idempotent."""
        with self._changed:
            self._closed = True
            self._pending.clear()
            self._changed.notify()
        self._thread.join(wait_s)

    def _write(self) -> None:
        try:
            while True:
                with self._changed:
                    while not self._pending and not self._closed:
                        self._changed.wait()
                    if self._closed:
                        return
                    message = self._pending.popleft()
                self._connection.send(message)
        except OSError:  # the child has gone: nothing more will be read
            pass
        finally:
            self._connection.close()


class DrawingProcess:
    """A live sink (``observer.LiveSink``): a ``ProcessSink`` in a drawing process of its own.

    The run loop's thread only copies a snapshot and queues it; building the frame (NumPy,
    msgpack) and sending it happen in the child, on another core, so the loop never waits for
    the interpreter lock a drawing thread would hold. A frame is offered only when the child
    has drawn the previous one and the throttle allows, so frames are dropped, never queued
    up (the last step's is always drawn). The child ignores Ctrl-C; ``close`` stops it.

    Frames are paced (``Pacing``) by three measured shares: the drawing process's time on a
    frame, the time its viewers (a browser) took to show it, and the run loop's time the frame
    cost, which ``loop_loss`` measures on the loop's steps. The last is what keeps a browser
    on this machine in check: the Meshcat server binds 127.0.0.1, and a page that renders WebGL
    on the CPU (SwiftShader, llvmpipe) shares the loop's cores while it draws. While no viewer
    watches, frames come at most every ``Pacing.unwatched_interval_s``.

    Args:
      make_sink: makes the sink, in the child (picklable: a top-level function or a partial).
      pacing: the frame pacing's interval and duties.
      clock: the run loop's clock (monotonic seconds), as the observer's that calls ``ready``.
    """

    live = True

    def __init__(
        self, make_sink: Callable[[], ProcessSink], pacing: Pacing = DEFAULT_PACING,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:  # fmt: skip
        self.pacing = pacing
        self.clock = clock
        self.next_due_s = 0.0
        self.frames = 0  # frames drawn
        self.frames_s = 0.0  # the drawing process's time building and sending them
        self.viewers_s = 0.0  # its time waiting for the viewers to show them
        self.frames_on_cpu = 0  # frames a viewer rendering on the CPU showed
        self.loop_loss = LoopLossMeter()  # the last run's loop time lost to its frames
        self.loop_lost_s = 0.0  # the runs' estimated losses, and the time of the runs that
        self.loop_metered_s = 0.0  # had an estimate (``loop_loss_fraction``)
        self._loss_s: float | None = None  # recent frames' loss, smoothed: paces the next
        self._estimates_seen = 0  # of the meter's
        # the last frame's: when seen drawn, drawing_s, viewers_s, whether a viewer showed it
        self._drawn = (0.0, 0.0, 0.0, True)
        self.pages_synced = 0  # pages that had drawn the last run's scene before it started
        self.error: str | None = None
        self._sent = 0
        self._started = False
        self._history_sent = 0  # history rows the child has
        context = multiprocessing.get_context("spawn")
        child_commands, commands = context.Pipe(duplex=False)
        self._acks, child_acks = context.Pipe(duplex=False)
        self._process = context.Process(
            target=_draw, args=(child_commands, child_acks, make_sink),
            name="lpac-viewer", daemon=True,
        )  # fmt: skip
        with sigint_blocked():
            self._process.start()
        child_commands.close()
        child_acks.close()
        self._commands = Outbox(commands)  # its thread writes: sending never blocks

    @property
    def pid(self) -> int | None:
        """The drawing process's id (None once closed)."""
        return None if self._process is None else self._process.pid

    def begin(self, run: ViewRun, start: Snapshot) -> None:
        """Sends the run's scene and its ``start`` frame and waits until both are drawn (and
        the watching pages synced): the loop's first frame is then due by the start frame's
        times, as any frame after another."""
        self._history_sent = 0
        self.next_due_s = 0.0
        self.loop_loss, self._loss_s, self._estimates_seen = LoopLossMeter(), None, 0
        self._started = False
        if self._put(("start", (run, start))):
            self._wait(lambda: self._started)

    def ready(self, step: int, steps: int, now_s: float) -> bool:
        """Whether to send the frame of ``step`` now (cheap: called on every step)."""
        self.loop_loss.step(now_s)
        if self.loop_loss.estimated != self._estimates_seen:
            self._paced_by_loss()
        waiting = self._sent != self.frames  # for a frame's answer: read it as soon as it comes
        if now_s < self.next_due_s and step != steps and not waiting:
            return False
        self._drain()  # the previous frame's answer sets when the next is due
        if self.error is not None:
            return False
        # the last step always; others once the meter has the loop's step time without a
        # frame to measure the next against (the start frame was drawn before the loop)
        clean = self.loop_loss.clean_steps >= MIN_CLEAN_STEPS
        return step == steps or (self._sent == self.frames and now_s >= self.next_due_s
                                 and clean)  # fmt: skip

    def frame(self, snap: Snapshot) -> None:
        """Queues a frame; the history rows the child lacks go with it."""
        first = self._history_sent
        rows = snap.history[first : snap.step + 1].copy()
        self._history_sent = snap.step + 1
        if self._put(("frame", (replace(snap, history=rows), first))):
            self._sent += 1
            self.loop_loss.sent()

    def end(self, result: ControllerResult) -> None:
        self.next_due_s = 0.0
        self.loop_loss.finish()
        if self.loop_loss.estimated:
            self.loop_lost_s += self.loop_loss.lost_s
            self.loop_metered_s += self.loop_loss.loop_s

    @property
    def loop_loss_fraction(self) -> float | None:
        """The loop time its frames cost, as a fraction of the loops' time, over the runs so
        far (``loop_loss``); None before any estimate."""
        return self.loop_lost_s / self.loop_metered_s if self.loop_metered_s > 0 else None

    def close(self, wait_s: float = 30.0) -> None:
        """Lets the child draw what is queued (up to ``wait_s``; 0: not at all), then stops it.
        Idempotent; ``error`` keeps what failed."""
        if self._process is None:
            return
        if wait_s > 0 and self._put(None):
            self._process.join(wait_s)
        stopped = self._process.is_alive()
        if stopped:
            self._process.terminate()
        self._process.join()
        # what the child left unread never will be: the outbox's thread, writing it to a
        # child that died (or was stopped) before reading it, stops on the broken pipe
        self._commands.close()
        self._drain(exiting=True)
        if not stopped and self._process.exitcode != 0:
            self._fail_exited()  # it died just before being told to stop: killed, not asked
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
                    self._count_drawn(*value)
                    self.loop_loss.drawn()
                elif kind == "started":
                    self.pages_synced, *start = value
                    self._count_drawn(*start)
                    self._sent += 1  # the start frame: drawn before the loop
                    self._started = True
                else:
                    self.error = self.error or value
        except (EOFError, OSError):
            if not exiting:
                self._fail_exited()

    def _count_drawn(self, drawing_s: float, viewers_s: float, on_cpu: bool,
                     viewers: int) -> None:  # fmt: skip
        self.frames += 1
        self.frames_s += drawing_s
        self.viewers_s += viewers_s
        self.frames_on_cpu += on_cpu
        self._drawn = (self.clock(), drawing_s, viewers_s, viewers > 0)
        self._pace()

    def _paced_by_loss(self) -> None:
        """A new estimate of a frame's loss: halfway from the earlier ones' to it, and the
        next frame due by it."""
        self._estimates_seen = self.loop_loss.estimated
        loss_s = self.loop_loss.last_loss_s
        assert loss_s is not None
        self._loss_s = 0.5 * ((loss_s if self._loss_s is None else self._loss_s) + loss_s)
        self._pace()

    def _pace(self) -> None:
        drawn_s, drawing_s, viewers_s, watched = self._drawn
        self.next_due_s = drawn_s + self.pacing.wait_s(drawing_s, viewers_s, self._loss_s or 0.0,
                                                       watched)  # fmt: skip

    def _fail_exited(self) -> None:
        if self.error is None:
            code = None
            if self._process is not None:
                # the pipe's end of file can come before the child is reaped
                self._process.join(timeout=EXIT_REAP_S)
                code = self._process.exitcode
            self.error = f"the drawing process exited (exit code {code})"


def _next_command(commands: Connection) -> Any:
    """The parent's next message; None (stop) at the pipe's end, when the parent has died."""
    try:
        return commands.recv()
    except EOFError:
        return None


def _draw(commands: Connection, acks: Connection, make_sink: Callable[[], ProcessSink]) -> None:
    """The drawing process: builds frames and hands them to its sink until told to stop, or
    until its parent has gone."""
    ignore_sigint()
    sink: ProcessSink | None = None
    try:
        sink = make_sink()
        builder: FrameBuilder | None = None
        history = np.zeros((1, 0, 3))
        while (message := _next_command(commands)) is not None:
            kind, payload = message
            start = time.monotonic()
            if kind == "start":
                run, start_snap = payload
                history = np.zeros((run.steps + 1, run.num_robots, 3))
                builder = FrameBuilder(run, sink.style)
                sink.begin(run, builder)
                pages = sink.pages_synced
                start = time.monotonic()
                viewers_s = sink.frame(builder.update(start_snap), start_snap, builder)
                acks.send(("started", (pages, time.monotonic() - start - viewers_s, viewers_s,
                                       sink.viewers_on_cpu, sink.viewers)))  # fmt: skip
            else:
                snap, first = payload
                history[first : first + len(snap.history)] = snap.history
                snap = replace(snap, history=history)
                viewers_s = sink.frame(builder.update(snap), snap, builder)
                acks.send(("drew", (time.monotonic() - start - viewers_s, viewers_s,
                                    sink.viewers_on_cpu, sink.viewers)))  # fmt: skip
    except Exception as error:  # reported by the parent's close(); the run goes on
        try:
            acks.send(("error", str(error) or type(error).__name__))
        except OSError:  # the parent has gone (the error was most likely the same)
            pass
    finally:
        if sink is not None:
            sink.close()
