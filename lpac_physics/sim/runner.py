"""The run loop: one controller on one world from given starts, on the scenario's backend."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from lpac_physics.comm.graph import disk_graph
from lpac_physics.config import Scenario
from lpac_physics.control.backend import Backend
from lpac_physics.control.controller import Controller
from lpac_physics.control.observation import Observation
from lpac_physics.coverage.voronoi import coverage_cost
from lpac_physics.progress import Progress
from lpac_physics.sensing.sensed import SensedMaps
from lpac_physics.sim.swarms import make_backend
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
      events: robots lost to the run (flip, crash, left_world), as JSON objects.
      backend: "kinematic" or "mujoco".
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
    """The run after ``step`` control steps (0: after takeoff, before the first command).

    ``backend`` and ``sensed`` are live objects the loop keeps mutating: an observer copies what
    it needs before returning. ``observation`` is what the controller sees next (GPS positions,
    the communication graph)."""

    step: int
    time_s: float
    backend: Backend
    sensed: SensedMaps
    observation: Observation


class StepObserver(Protocol):
    """Watches a run without owning it (e.g. the Meshcat viewer): called on the loop's thread,
    so it must return quickly and must not change the state it is shown."""

    def on_start(self, run: RunStart) -> None: ...

    def on_step(self, state: StepState) -> None: ...

    def on_end(self, result: ControllerResult) -> None: ...


def run_controller(
    controller: Controller,
    scenario: Scenario,
    field: ImportanceField,
    positions_m: np.ndarray,
    steps: int,
    progress: bool | None = False,
    observer: StepObserver | None = None,
) -> ControllerResult:
    """Run ``controller`` for ``steps`` control steps from ``positions_m`` on the scenario's
    backend (``run.backend``).

    The robots take off first (MuJoCo; nothing for points). Sensing happens then and after every
    move (each robot's footprint where it truly is). Controllers get the measured positions
    (GPS on MuJoCo), clipped to the world they know. The cost is scored on the true positions of
    the robots still in the run: a robot lost to an event (``events``) stops counting, while its
    teammates' controllers keep seeing its last position (with no robot left, the last
    positions of all are scored). ``observer`` (optional) is shown the start, every step from
    step 0 and the result.
    """
    positions_m = field.check_positions(positions_m, "initial positions")
    backend = make_backend(scenario, field, positions_m)
    sensed = SensedMaps(field, backend.num_robots)
    fov = scenario.sensor.fov_m
    comm_range = scenario.comm.range_m
    size = np.array(field.size_m, dtype=np.float64)

    def observe(step: int) -> Observation:
        p = np.clip(backend.measured_positions_m, 0.0, size)
        return Observation(step, p, sensed, disk_graph(p, comm_range))

    def cost() -> float:
        return coverage_cost(field, scored_positions(backend, size))

    if observer is not None:
        observer.on_start(RunStart(controller.name, scenario, field, steps, backend))
    start = time.perf_counter()
    backend.takeoff()
    backend.sense(sensed, fov)
    j0 = cost()
    costs = np.empty(steps + 1)
    observed = np.empty(steps + 1)
    costs[0] = 1.0
    observed[0] = sensed.observed_fraction()
    converged_step = None
    obs = observe(0)
    controller.reset(obs)
    if observer is not None:
        observer.on_step(StepState(0, backend.time_s, backend, sensed, obs))
    with Progress(steps, controller.name, enabled=progress) as bar:
        for t in range(steps):
            backend.step(controller.actions(obs))
            if converged_step is None and controller.converged:
                converged_step = t
            backend.sense(sensed, fov)
            costs[t + 1] = cost() / j0 if j0 > 0 else 1.0
            observed[t + 1] = sensed.observed_fraction()
            obs = observe(t + 1)
            if observer is not None:
                observer.on_step(StepState(t + 1, backend.time_s, backend, sensed, obs))
            bar.advance()
    wall = time.perf_counter() - start
    result = ControllerResult(
        name=controller.name,
        normalized_cost=costs,
        observed_fraction=observed,
        final_positions_m=backend.true_positions_m,
        initial_cost=j0,
        converged_step=converged_step,
        wall_time_s=wall,
        real_time_factor=backend.time_s / wall if wall > 0 else float("nan"),
        collisions=int(backend.collisions),
        events=tuple(e.to_json() for e in backend.events),
        backend=scenario.run.backend,
    )
    if observer is not None:
        observer.on_end(result)
    return result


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
