"""The run loop's viewer hook: copy a little state on the loop's thread, draw elsewhere.

``VizObserver`` is a ``sim.runner.StepObserver``. On every step it stores the drones' positions
in the run's history (one (N, 3) copy, a few microseconds: what kind of backend it reads is
decided once per run, as a protocol ``isinstance`` costs ~10 us); only when a sink wants a
frame does it copy the rest
(attitudes, the team's sensed runs, the links) into a ``Snapshot``. A live sink
(``meshcat_viewer.LiveViewer``) is handed the snapshot and draws it in a process of its own;
it asks for a frame only when it has drawn the previous one and its throttle allows, so
frames are dropped, never queued up. A recorder (``FrameSink``) asks for fixed steps; its
snapshots are kept and drawn once the loop is over (``on_end``), so recording costs the loop
only the copies. Nothing is drawn on the loop's thread while the loop runs, and no thread of
this process draws then either: a drawing thread would take the interpreter lock from the
loop for every frame.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

from lpac_physics.viz.frames import FrameBuilder, FrameUpdate, Snapshot, ViewRun, ViewStyle

if TYPE_CHECKING:
    from lpac_physics.control.backend import Backend
    from lpac_physics.sensing.masks import RunMasks
    from lpac_physics.sim.runner import ControllerResult, RunStart, StepState


class FrameSink(Protocol):
    """A consumer of frames drawn in this process once the run's loop is over (a replay
    recorder). ``wants`` runs on the loop's thread at every step (keep it trivial); ``begin``,
    ``frame`` and ``end`` run in order after the loop."""

    style: ViewStyle
    live: bool  # False

    def wants(self, step: int, steps: int, now_s: float) -> bool: ...

    def begin(self, run: ViewRun, builder: FrameBuilder) -> None: ...

    def frame(self, update: FrameUpdate, snap: Snapshot, builder: FrameBuilder) -> None: ...

    def end(self, result: ControllerResult) -> None: ...


class LiveSink(Protocol):
    """A consumer that draws while the loop runs, elsewhere (``meshcat_viewer.LiveViewer``).
    ``begin`` runs before the loop's clock starts: it may wait until the run's scene and its
    ``start`` (``start_snapshot``) are drawn. ``ready`` and ``frame`` run on the loop's thread:
    they must return at once. A failure is kept in ``error`` (the run goes on undrawn) and
    raised by the observer's ``close``."""

    live: bool  # True
    error: str | None

    def begin(self, run: ViewRun, start: Snapshot) -> None: ...

    def ready(self, step: int, steps: int, now_s: float) -> bool: ...

    def frame(self, snap: Snapshot) -> None: ...

    def end(self, result: ControllerResult) -> None: ...

    def close(self, wait_s: float = ...) -> None: ...


@runtime_checkable
class PosedBackend(Protocol):
    """A backend with full poses (the MuJoCo swarm); others are drawn level at an altitude."""

    @property
    def positions_3d_m(self) -> np.ndarray: ...

    @property
    def quaternions_wxyz(self) -> np.ndarray: ...


def drawn_positions(state: StepState, altitude_m: float) -> np.ndarray:
    """(N, 3) where the drones are drawn: their poses, or points lifted to ``altitude_m`` (the
    plain form of what ``VizObserver`` stores on every step)."""
    backend = state.backend
    if isinstance(backend, PosedBackend):
        return backend.positions_3d_m
    xy = backend.true_positions_m
    return np.column_stack([xy, np.full(len(xy), altitude_m)])


def start_snapshot(run: RunStart, positions_m: np.ndarray) -> Snapshot:
    """The run before its loop (and a MuJoCo swarm's takeoff): the drones where they start
    (``positions_m``, as drawn), nothing sensed, no links. Its history is its one row."""
    from lpac_physics.sensing.masks import RunMasks

    backend = run.backend
    return _snapshot(0, backend.time_s, backend, positions_m, RunMasks(1, run.field.shape),
                     np.zeros((0, 2), dtype=np.int64), positions_m[None].copy())  # fmt: skip


def capture(state: StepState, positions_m: np.ndarray, history: np.ndarray) -> Snapshot:
    edges = state.observation.graph.edges()
    return _snapshot(state.step, state.time_s, state.backend, positions_m, state.sensed.union,
                     edges[edges[:, 0] < edges[:, 1]], history)  # fmt: skip


def _snapshot(step: int, time_s: float, backend: Backend, positions_m: np.ndarray,
              union: RunMasks, edges: np.ndarray, history: np.ndarray) -> Snapshot:  # fmt: skip
    """A ``Snapshot`` with copies of the backend's attitudes and flags and the union's runs."""
    if isinstance(backend, PosedBackend):
        quats = backend.quaternions_wxyz
    else:
        quats = np.tile([1.0, 0.0, 0.0, 0.0], (len(positions_m), 1))
    return Snapshot(
        step=step, time_s=time_s, positions_m=positions_m, quats_wxyz=quats,
        active=np.asarray(backend.active, dtype=bool).copy(),
        union_runs=union.runs[0].copy(), union_counts=union.counts[0].copy(),
        edges=edges, history=history,
    )  # fmt: skip


class VizObserver:
    """Feeds ``sinks`` from a run loop (see the module docstring). Use as a context manager, or
    call ``close()``: it lets the live sinks finish and raises the first sink's error.

    Args:
      sinks: live sinks and recorders (their ``live`` attribute tells which).
      altitude_m: drawing altitude of robots without poses; None: the scenario's cruise
        altitude (``physics.cruise_altitude_m``).
      clock: monotonic seconds, read once per step and handed to the sinks as ``now_s``.

    Attributes:
      step_s: its own time on the loop's thread (``time.perf_counter``), summed over the runs'
        steps, less the steps that sent a live frame (a live sink measures those).
      loop_s: the runs' loop time, from each run's first step to its last (the same clock).
    """

    def __init__(
        self, sinks: Sequence[FrameSink | LiveSink], altitude_m: float | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:  # fmt: skip
        if not sinks:
            raise ValueError("VizObserver needs at least one sink (a live viewer or a recorder)")
        self.sinks = tuple(sinks)
        self._live: tuple[LiveSink, ...] = tuple(s for s in sinks if s.live)
        self._recorders: tuple[FrameSink, ...] = tuple(s for s in sinks if not s.live)
        self.altitude_m = altitude_m
        self.clock = clock
        self._run: ViewRun | None = None
        self._deferred: list[tuple[Snapshot, tuple[FrameSink, ...]]] = []
        self._error: BaseException | None = None
        self._history = np.zeros((1, 0, 3))
        self._steps = 0
        self._posed = False  # the backend has poses (``PosedBackend``)
        self._first_s: float | None = None  # this run's first and last steps (perf_counter)
        self._last_s = 0.0
        self.step_s = 0.0
        self.loop_s = 0.0
        self.frames_drawn = 0  # recorded frames drawn
        self.busy_s = 0.0  # time spent drawing recorded frames, after the loops

    # --- the StepObserver interface (loop thread) ---------------------------------------------
    def on_start(self, run: RunStart) -> None:
        self._run = ViewRun.of(run)
        self._steps = run.steps
        self._history = np.zeros((run.steps + 1, run.backend.num_robots, 3))
        self._posed = isinstance(run.backend, PosedBackend)
        alt = self.altitude_m
        if not self._posed:
            self._history[:, :, 2] = run.scenario.physics.cruise_altitude_m if alt is None else alt
        self._first_s = None
        self._deferred = []
        # the live scene is built, and the drones drawn where they start, before the loop
        # starts (textures, drone geometry, the overlays' first objects: the costly, one-off
        # part), so it never competes with the simulation
        if self._live:
            self._store_drawn(self._history[0], run.backend)  # step 0 writes its own again
            start = start_snapshot(run, self._history[0].copy())
            for sink in self._live:
                sink.begin(self._run, start)

    def on_step(self, state: StepState) -> None:
        entered = time.perf_counter()
        if self._first_s is None:
            self._first_s = entered
        self._last_s = entered
        p = self._history[state.step]
        self._store_drawn(p, state.backend)
        now = self.clock()
        step, steps = state.step, self._steps
        live = [s for s in self._live if s.ready(step, steps, now)]
        later = tuple(s for s in self._recorders if s.wants(step, steps, now))
        if live or later:
            snap = capture(state, p, self._history)
            for sink in live:
                sink.frame(snap)
            if later:
                self._deferred.append((snap, later))
        if not live:
            self.step_s += time.perf_counter() - entered

    def _store_drawn(self, row: np.ndarray, backend: Backend) -> None:
        """``drawn_positions``, into a history row: the poses, or the points' xy under the
        altitude ``on_start`` wrote."""
        if self._posed:
            row[:] = backend.positions_3d_m
        else:
            row[:, :2] = backend.true_positions_m

    @property
    def step_fraction(self) -> float | None:
        """``step_s`` as a fraction of ``loop_s``; None before a run has ended."""
        return self.step_s / self.loop_s if self.loop_s > 0 else None

    def on_end(self, result: ControllerResult) -> None:
        if self._first_s is not None:
            self.loop_s += self._last_s - self._first_s
        for sink in self._live:
            sink.end(result)
        # recorded frames are drawn once the loop is over: a replay never slows the run
        deferred, self._deferred = self._deferred, []
        if self._error is not None or not self._recorders or self._run is None:
            return
        start = time.monotonic()
        try:
            builders = {id(s): FrameBuilder(self._run, s.style) for s in self._recorders}
            for sink in self._recorders:
                sink.begin(self._run, builders[id(sink)])
            for snap, wanted in deferred:
                for sink in wanted:
                    builder = builders[id(sink)]
                    sink.frame(builder.update(snap), snap, builder)
                self.frames_drawn += 1
            for sink in self._recorders:
                sink.end(result)
        except Exception as error:  # reported by close(); the run's result stands
            self._error = error
        finally:
            self.busy_s += time.monotonic() - start

    # --- lifetime -----------------------------------------------------------------------------
    def close(self, wait_s: float = 30.0) -> None:
        """Stops the live sinks (letting them draw what they were sent, up to ``wait_s``) and
        raises the first sink's error."""
        for sink in self._live:
            sink.close(wait_s)
        error = self._error or next((s.error for s in self._live if s.error), None)
        self._error = None
        if isinstance(error, BaseException):
            raise RuntimeError(f"the viewer failed: {error}") from error
        if error is not None:
            raise RuntimeError(f"the viewer failed: {error}")

    def __enter__(self) -> VizObserver:
        return self

    def __exit__(self, exc_type: object, *exc: object) -> None:
        # interrupted or failed: stop drawing at once, and let the original error through
        self.close(wait_s=30.0 if exc_type is None else 0.0)
