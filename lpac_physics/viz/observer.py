"""The run loop's viewer hook: copy a little state on the loop's thread, draw on another.

``VizObserver`` is a ``sim.runner.StepObserver``. On every step it stores the drones' positions
in the run's history (one (N, 3) copy); only when a sink wants a frame does it copy the rest
(attitudes, the team's sensed runs, the links) into a ``Snapshot`` and queue it. A worker
thread builds the frames (``FrameBuilder``) and hands them to the sinks (the live viewer, a
replay recorder), so drawing never blocks the simulation; only the scene's setup (textures,
drone geometry) is done before the loop starts. The live viewer asks for a frame only
when the worker is idle and its throttle allows (it spends at most a fixed fraction of wall
time drawing), so frames are dropped, never queued up. A recorder asks for fixed steps; its
snapshots are kept and drawn after the loop (``on_end``), so recording costs the loop only
the copies.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Sequence
from typing import Protocol, runtime_checkable

import numpy as np

from lpac_physics.sim.runner import ControllerResult, RunStart, StepState
from lpac_physics.viz.frames import FrameBuilder, FrameUpdate, Snapshot, ViewStyle


class FrameSink(Protocol):
    """A consumer of frames. ``wants`` runs on the loop's thread (keep it trivial); the others
    on the worker thread, in order. A ``live`` sink is offered a frame only while the worker is
    idle (frames are dropped, never queued), and told how long each drawing took (``drew``)."""

    style: ViewStyle
    live: bool

    def wants(self, step: int, steps: int, now_s: float) -> bool: ...

    def begin(self, run: RunStart, builder: FrameBuilder) -> None: ...

    def frame(self, update: FrameUpdate, snap: Snapshot, builder: FrameBuilder) -> None: ...

    def end(self, result: ControllerResult) -> None: ...

    def drew(self, busy_s: float) -> None: ...


@runtime_checkable
class PosedBackend(Protocol):
    """A backend with full poses (the MuJoCo swarm); others are drawn level at an altitude."""

    @property
    def positions_3d_m(self) -> np.ndarray: ...

    @property
    def quaternions_wxyz(self) -> np.ndarray: ...


def drawn_positions(state: StepState, altitude_m: float) -> np.ndarray:
    """(N, 3) where the drones are drawn: their poses, or points lifted to ``altitude_m``."""
    backend = state.backend
    if isinstance(backend, PosedBackend):
        return backend.positions_3d_m
    xy = backend.true_positions_m
    return np.column_stack([xy, np.full(len(xy), altitude_m)])


def capture(state: StepState, positions_m: np.ndarray, history: np.ndarray) -> Snapshot:
    backend = state.backend
    if isinstance(backend, PosedBackend):
        quats = backend.quaternions_wxyz
    else:
        quats = np.tile([1.0, 0.0, 0.0, 0.0], (len(positions_m), 1))
    union = state.sensed.union
    edges = state.observation.graph.edges()
    return Snapshot(
        step=state.step, time_s=state.time_s, positions_m=positions_m, quats_wxyz=quats,
        active=np.asarray(backend.active, dtype=bool).copy(),
        union_runs=union.runs[0].copy(), union_counts=union.counts[0].copy(),
        edges=edges[edges[:, 0] < edges[:, 1]], history=history,
    )  # fmt: skip


class VizObserver:
    """Feeds ``sinks`` from a run loop (see the module docstring). Use as a context manager, or
    call ``close()``: it finishes the queued frames and re-raises the worker's first error.

    Args:
      sinks: frame consumers.
      altitude_m: drawing altitude of robots without poses; None: the scenario's cruise
        altitude (``physics.cruise_altitude_m``).
    """

    def __init__(self, sinks: Sequence[FrameSink], altitude_m: float | None = None) -> None:
        if not sinks:
            raise ValueError("VizObserver needs at least one sink (a live viewer or a recorder)")
        self.sinks = tuple(sinks)
        self.altitude_m = altitude_m
        self._queue: queue.Queue = queue.Queue()
        self._idle = threading.Event()
        self._idle.set()
        self._started = threading.Event()
        self._deferred: list[tuple] = []  # snapshots for the non-live sinks, drawn at on_end
        self._error: BaseException | None = None
        self._thread: threading.Thread | None = None
        self._history = np.zeros((1, 0, 3))
        self._steps = 0
        self._altitude = 0.0
        self.frames_drawn = 0
        self.busy_s = 0.0  # worker time spent drawing

    # --- the StepObserver interface (loop thread) ---------------------------------------------
    def on_start(self, run: RunStart) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=self._work, name="lpac-viewer", daemon=True)
            self._thread.start()
        n = run.backend.num_robots
        self._steps = run.steps
        self._history = np.zeros((run.steps + 1, n, 3))
        alt = self.altitude_m
        self._altitude = run.scenario.physics.cruise_altitude_m if alt is None else alt
        # the scene is built before the loop starts (textures, drone geometry: the costly,
        # one-off part), so it never competes with the simulation
        self._started.clear()
        self._deferred = []
        self._put(("start", run))
        while self._error is None and not self._started.wait(0.1):
            pass

    def on_step(self, state: StepState) -> None:
        p = drawn_positions(state, self._altitude)
        self._history[state.step] = p
        now = time.monotonic()
        free = self._idle.is_set() or state.step == self._steps
        live = tuple(s for s in self.sinks if s.live and free and s.wants(state.step,
                                                                            self._steps, now))
        later = tuple(s for s in self.sinks if not s.live and s.wants(state.step, self._steps,
                                                                      now))  # fmt: skip
        if not (live or later):
            return
        snap = capture(state, p, self._history)
        if live:
            self._idle.clear()
            self._put(("frame", snap, live))
        if later:
            self._deferred.append(("frame", snap, later))

    def on_end(self, result: ControllerResult) -> None:
        # recorded frames are drawn once the loop is over: a replay never slows the run
        for item in self._deferred:
            self._put(item)
        self._deferred = []
        self._put(("end", result))

    # --- lifetime -----------------------------------------------------------------------------
    def close(self) -> None:
        """Draw what is queued, stop the worker, re-raise its first error."""
        if self._thread is not None:
            self._queue.put(None)
            self._thread.join()
            self._thread = None
        if self._error is not None:
            error, self._error = self._error, None
            raise RuntimeError(f"the viewer failed: {error}") from error

    def __enter__(self) -> VizObserver:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _put(self, item: tuple) -> None:
        if self._error is None:  # a failed viewer stops drawing; the run goes on
            self._queue.put(item)

    # --- worker thread ------------------------------------------------------------------------
    def _work(self) -> None:
        builders: dict[int, FrameBuilder] = {}
        while (item := self._queue.get()) is not None:
            if self._error is not None:
                continue
            start = time.monotonic()
            try:
                if item[0] == "start":
                    run = item[1]
                    for k, sink in enumerate(self.sinks):
                        builders[k] = FrameBuilder(run, sink.style)
                        sink.begin(run, builders[k])
                    self._started.set()
                elif item[0] == "frame":
                    _, snap, wanted = item
                    for k, sink in enumerate(self.sinks):
                        if sink in wanted:
                            t = time.monotonic()
                            sink.frame(builders[k].update(snap), snap, builders[k])
                            sink.drew(time.monotonic() - t)  # its throttle: frames only
                    self.frames_drawn += 1
                else:
                    for sink in self.sinks:
                        sink.end(item[1])
            except BaseException as error:  # reported by close()
                self._error = error
            finally:
                self.busy_s += time.monotonic() - start
                if self._queue.empty():
                    self._idle.set()
