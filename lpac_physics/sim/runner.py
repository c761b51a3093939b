"""The run loop: one controller on one world, on the scenario's backend or a given one.

``Episode`` is the only code that steps robots: ``run_controller`` drives it with a controller
for ``run`` and ``eval``, expert-data generation (an ``ExpertMix`` controller and a recording
observer), ``bench`` and ``fly`` (the MAVLink fleet as the backend), and the PettingZoo
environment (``lpac_physics.envs``) with agents' actions; observers watch each step,
``stop_when`` ends a run early.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from lpac_physics.comm.channel import Channel, CommCounts
from lpac_physics.comm.graph import disk_graph
from lpac_physics.config import Scenario, channel_error
from lpac_physics.control.backend import Backend
from lpac_physics.control.controller import Controller
from lpac_physics.control.observation import Observation
from lpac_physics.coverage.voronoi import voronoi_cells
from lpac_physics.interrupts import is_interrupt
from lpac_physics.progress import Progress
from lpac_physics.sensing.sensed import SensedMaps
from lpac_physics.sim.swarms import make_backend
from lpac_physics.sim.worlds import comm_rng
from lpac_physics.world.field import ImportanceField


@dataclass(frozen=True)
class ControllerResult:
    """What one controller did.

    Attributes:
      normalized_cost: (steps + 1,) J_t / J_0, step 0 included (1.0 throughout if J_0 = 0).
      observed_fraction: (steps + 1,) fraction of the world any robot has sensed.
      final_positions_m: (N, 2) true positions.
      initial_cost: J_0.
      converged_step: first step after which the controller asked no robot to move, or None.
      wall_time_s: time spent in the loop (takeoff, controller, backend, sensing, cost; not
        building the backend).
      real_time_factor: simulated seconds (takeoff included) per second of ``wall_time_s``.
      collisions: robot-robot collisions (always 0 on the kinematic backend).
      events: robots lost to the run (flip, crash, left_world, link_lost), as JSON objects.
      backend: "kinematic", "mujoco" or "mavlink" (``Backend.name``).
      interrupted: the run was ended by Ctrl-C; the arrays hold the steps done.
      comm: the messages its robots exchanged (``comm.channel.CommCounts``); None for a
        centralised controller.
      faults: the scenario's faults as they happened ({robot, step, kind, time_s}).
    """

    name: str
    normalized_cost: np.ndarray
    observed_fraction: np.ndarray
    final_positions_m: np.ndarray
    initial_cost: float
    converged_step: int | None
    wall_time_s: float
    real_time_factor: float = float("nan")
    collisions: int = 0
    events: tuple[dict[str, Any], ...] = ()
    backend: str = "kinematic"
    interrupted: bool = False
    comm: CommCounts | None = None
    faults: tuple[dict[str, Any], ...] = ()

    def to_json(self) -> dict:
        return {
            "normalized_cost": [float(v) for v in self.normalized_cost],
            "observed_fraction": [float(v) for v in self.observed_fraction],
            "final_positions": self.final_positions_m.tolist(),
            "wall_time_s": self.wall_time_s,
            "initial_cost": self.initial_cost,
            "converged_step": self.converged_step,
            "backend": self.backend,
            "real_time_factor": self.real_time_factor,
            "collisions": self.collisions,
            "events": list(self.events),
            "interrupted": self.interrupted,
            "comm": None if self.comm is None else self.comm.to_json(),
            "faults": list(self.faults),
        }


@dataclass(frozen=True)
class RunStart:
    """What an observer learns when a controller's run begins (before takeoff)."""

    controller: str
    scenario: Scenario
    field: ImportanceField
    steps: int
    backend: Backend


@dataclass(frozen=True)
class StepState:
    """The run after ``step`` control steps (0: after takeoff, before the first move).

    ``backend`` and ``sensed`` are live objects the loop keeps mutating: an observer copies what
    it needs before returning. ``observation`` is what the controller saw at this step (GPS
    positions, the communication graph) and ``commands`` (N, 2) what it answered, the velocities
    the next move executes but for robots a fault stopped (None at the last step, where the run
    ends)."""

    step: int
    time_s: float
    backend: Backend
    sensed: SensedMaps
    observation: Observation
    commands: np.ndarray | None


class StepObserver(Protocol):
    """Watches a run without owning it (the Meshcat viewer, the expert-data recorder): called on
    the loop's thread, so it must return quickly and must not change the state it is shown."""

    def on_start(self, run: RunStart) -> None: ...

    def on_step(self, state: StepState) -> None: ...

    def on_end(self, result: ControllerResult) -> None: ...


def run_controller(
    controller: Controller,
    scenario: Scenario,
    field: ImportanceField,
    positions_m: np.ndarray | None,
    steps: int,
    progress: bool | None = False,
    observers: Sequence[StepObserver] = (),
    backend: Backend | None = None,
    stop_when: Callable[[StepState], bool] | None = None,
    scored: bool = True,
    interruptible: bool = False,
) -> ControllerResult:
    """Run ``controller`` for ``steps`` control steps on the scenario's backend (``run.backend``)
    built with the robots at ``positions_m``, or on a given ``backend`` (then ``positions_m`` is
    None: the robots are where the backend has them).

    The robots take off first (MuJoCo; nothing for points). Sensing happens then and after every
    move (MuJoCo: each camera footprint mapped at the drone's GPS fix by default, see
    ``MujocoSwarm.footprints``). Controllers get the measured positions (GPS on MuJoCo), clipped
    to the world they know. The cost is scored on the true positions of the robots still in the
    run: a robot lost to an event (``events``) stops counting, while its teammates' controllers
    keep seeing its last position (with no robot left, the last positions of all are scored).
    ``observers`` are shown the start, every step from step 0 (with the controller's answer to
    it) and the result. ``stop_when`` (optional) is asked after
    every step's observers; true ends the run there, with shorter cost arrays. ``scored=False``
    skips the coverage cost (``normalized_cost`` and ``initial_cost`` are then NaN), for loops
    that only record. ``interruptible``: Ctrl-C ends the run with the steps done
    (``interrupted``) instead of raising.
    """
    if (positions_m is None) == (backend is None):
        raise ValueError("give run_controller either positions_m or a backend, not both")
    if backend is None:
        assert positions_m is not None
        backend = make_backend(scenario, field, field.check_positions(positions_m,
                                                                      "initial positions"))
    start_info = RunStart(controller.name, scenario, field, steps, backend)
    for observer in observers:
        observer.on_start(start_info)
    start = time.perf_counter()
    episode = Episode(scenario, field, backend, steps, scored, controller.message_floats)
    obs = episode.observation
    controller.reset(obs)
    converged_step = None
    interrupted = False
    with Progress(steps, controller.name, enabled=progress) as bar:
        try:
            for t in range(steps + 1):
                commands = controller.actions(obs) if t < steps else None
                if commands is not None and converged_step is None and controller.converged:
                    converged_step = t
                state = StepState(t, backend.time_s, backend, episode.sensed, obs, commands)
                for observer in observers:
                    observer.on_step(state)
                if commands is None or (stop_when is not None and stop_when(state)):
                    break
                obs = episode.step(commands)
                bar.advance()
        except (KeyboardInterrupt, SystemError) as err:
            if not (interruptible and is_interrupt(err)):
                raise
            interrupted = True
    wall = time.perf_counter() - start
    result = ControllerResult(
        name=controller.name,
        normalized_cost=episode.normalized_cost,
        observed_fraction=episode.observed_fraction,
        final_positions_m=backend.true_positions_m,
        initial_cost=episode.initial_cost,
        converged_step=converged_step,
        wall_time_s=wall,
        real_time_factor=backend.time_s / wall if wall > 0 else float("nan"),
        collisions=int(backend.collisions),
        events=tuple(e.to_json() for e in backend.events),
        backend=backend.name,
        interrupted=interrupted,
        comm=episode.comm_counts,
        faults=tuple(episode.faults_done),
    )
    for observer in observers:
        observer.on_end(result)
    return result


class Episode:
    """One run's state, stepped by commands: the backend, what the robots have sensed, the
    cost and observed-area curves. ``run_controller`` drives it with a controller; an agent
    loop (``lpac_physics.envs``) drives it with actions.

    Made, the robots have taken off (MuJoCo; nothing for points) and sensed, J_0 is scored and
    ``observation`` is step 0's. Each ``step(commands)`` moves them (commands (N, 2) in m/s),
    senses, scores and returns the next observation. Controllers get the measured positions
    (GPS on MuJoCo) clipped to the world they know; the cost is scored on the true positions
    of the robots still in the run (``scored_positions``). ``scored=False`` skips the cost
    (NaN), for loops that only record. ``message_floats`` > 0 (a controller that talks to its
    neighbours, ``Controller.message_floats``): the robots' messages go through the scenario's
    channel (``comm.channel``), and ``observation.inbox`` says what each robot holds.

    The scenario's faults take effect at their step, before that step's sensing (those of
    step 0 before J_0 is scored, so J_0 is the cost of the robots in the run then): a stopped
    robot's commands are zero and it has no links; a vanished one is taken out of the run
    (``Backend.remove``: no longer scored, no links, and ``observation.present`` tells the
    centralised controllers); a failed sensor senses nothing more; failed motors are the
    backend's (``Backend.fail_motors``: the drone falls). ``faults_done`` lists them. A robot
    lost to an event (a crash, after a motor fault too) stops counting, but its teammates are
    not told: they keep its last position, as they would a silent robot they cannot see fall.
    """

    def __init__(
        self,
        scenario: Scenario,
        field: ImportanceField,
        backend: Backend,
        steps: int,
        scored: bool = True,
        message_floats: int = 0,
    ) -> None:
        self.field = field
        self.backend = backend
        self.steps = int(steps)
        self.scored = scored
        self.sensed = SensedMaps(field, backend.num_robots)
        self._fov_m = scenario.sensor.fov_m
        self._comm_range_m = scenario.comm.range_m
        self._size_m = np.array(field.size_m, dtype=np.float64)
        self.cell_costs = np.zeros(0)
        self.channel: Channel | None = None
        if message_floats > 0:
            try:
                self.channel = Channel(scenario.comm.channel(), backend.num_robots,
                                       message_floats, comm_rng(scenario.seed))  # fmt: skip
            except ValueError as err:
                raise channel_error(err) from None
        n = backend.num_robots
        self._faults = sorted(scenario.faults, key=lambda f: f.step)
        self.faults_done: list[dict[str, Any]] = []
        self.stopped = np.zeros(n, dtype=bool)
        self.silent = np.zeros(n, dtype=bool)
        self.vanished = np.zeros(n, dtype=bool)
        backend.takeoff()
        self._fail(0)
        backend.sense(self.sensed, self._fov_m)
        self.initial_cost = self.cost()
        self._costs = np.full(self.steps + 1, math.nan)
        self._observed = np.empty(self.steps + 1)
        self._costs[0] = 1.0 if scored else math.nan
        self._observed[0] = self.sensed.observed_fraction()
        self.t = 0
        self.observation = self._observe(0)

    def _observe(self, step: int) -> Observation:
        p = np.clip(self.backend.measured_positions_m, 0.0, self._size_m)
        graph = disk_graph(p, self._comm_range_m).without(self.silent)
        inbox = None if self.channel is None else self.channel.exchange(step, graph)
        present = ~self.vanished if self.vanished.any() else None
        mapped = np.clip(self.backend.mapped_positions_m, 0.0, self._size_m)
        return Observation(step, p, self.sensed, graph, inbox, present, mapped)

    def _fail(self, step: int) -> None:
        """The faults of ``step``."""
        while self._faults and self._faults[0].step == step:
            fault = self._faults.pop(0)
            k = fault.robot
            if fault.kind == "stop":
                self.stopped[k] = self.silent[k] = True
            elif fault.kind == "vanish":
                self.vanished[k] = self.silent[k] = True
                self.backend.remove(np.array([k]))
            elif fault.kind == "sensor":
                self.sensed.blind[k] = True
            else:
                self.backend.fail_motors(np.array([k]))
            self.faults_done.append({"robot": k, "step": step, "kind": fault.kind,
                                     "time_s": self.backend.time_s})  # fmt: skip

    @property
    def failed(self) -> np.ndarray:
        """(N,) robots out of the run (lost to an event, vanished) or stopped by a fault."""
        return ~self.backend.active | self.stopped

    @property
    def comm_counts(self) -> CommCounts | None:
        """What the robots' messages have done so far (None: no controller messages)."""
        return None if self.channel is None else dataclasses.replace(self.channel.counts)

    def cost(self) -> float:
        """J of the robots' true positions now (NaN when not scored); ``cell_costs`` keeps
        each scored robot's share of it."""
        if not self.scored:
            return math.nan
        positions = scored_positions(self.backend, self._size_m)
        self.cell_costs = voronoi_cells(self.field, positions).cost
        return float(self.cell_costs.sum())

    def step(self, commands: np.ndarray) -> Observation:
        """Moves the robots by ``commands`` for one control period; the next observation."""
        if self.t >= self.steps:
            raise RuntimeError(f"the episode has run its {self.steps} steps")
        if self.stopped.any():
            commands = np.where(self.stopped[:, None], 0.0, commands)
        self.backend.step(commands)
        t = self.t + 1  # counted done only once its figures are written (Ctrl-C in between)
        self._fail(t)
        self.backend.sense(self.sensed, self._fov_m)
        if self.scored:
            j0 = self.initial_cost
            self._costs[t] = self.cost() / j0 if j0 > 0 else 1.0
        self._observed[t] = self.sensed.observed_fraction()
        self.observation = self._observe(t)
        self.t = t
        return self.observation

    @property
    def latest_normalized_cost(self) -> float:
        """J / J_0 after the steps done (NaN when not scored)."""
        return float(self._costs[self.t])

    @property
    def normalized_cost(self) -> np.ndarray:
        """(t + 1,) J / J_0 of the steps done, step 0 included (1.0 throughout if J_0 = 0)."""
        return self._costs[: self.t + 1].copy()

    @property
    def observed_fraction(self) -> np.ndarray:
        """(t + 1,) fraction of the world any robot has sensed, step by step."""
        return self._observed[: self.t + 1].copy()


def scored_positions(backend: Backend, size_m: np.ndarray) -> np.ndarray:
    """True positions of the active robots (all robots' last positions, inside the world, if
    none is active): what the coverage cost is scored on."""
    active = backend.active
    p = backend.true_positions_m
    if active.all():
        return p
    if active.any():
        return p[active]
    return np.clip(p, 0.0, size_m)
