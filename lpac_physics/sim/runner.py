"""The run loop: one controller on one world from given starts, on the kinematic backend."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from lpac_physics.comm.graph import disk_graph
from lpac_physics.config import Scenario
from lpac_physics.coverage.voronoi import coverage_cost
from lpac_physics.progress import Progress
from lpac_physics.sensing.sensed import SensedMaps
from lpac_physics.sim.controller import Controller
from lpac_physics.sim.kinematic import KinematicSwarm
from lpac_physics.sim.observation import Observation
from lpac_physics.world.field import ImportanceField


@dataclass(frozen=True)
class ControllerResult:
    """What one controller did.

    Attributes:
      normalized_cost: (steps + 1,) J_t / J_0, step 0 included (1.0 throughout if J_0 = 0).
      observed_fraction: (steps + 1,) fraction of the world any robot has sensed.
      final_positions_m: (N, 2).
      initial_cost: J_0.
      converged_step: first step after which the controller asked no robot to move, or None.
      wall_time_s: time spent in the loop (controller, sensing, cost).
    """

    name: str
    normalized_cost: np.ndarray
    observed_fraction: np.ndarray
    final_positions_m: np.ndarray
    initial_cost: float
    converged_step: int | None
    wall_time_s: float

    def to_json(self) -> dict:
        return {
            "normalized_cost": [float(v) for v in self.normalized_cost],
            "observed_fraction": [float(v) for v in self.observed_fraction],
            "final_positions": self.final_positions_m.tolist(),
            "wall_time_s": self.wall_time_s,
            "initial_cost": self.initial_cost,
            "converged_step": self.converged_step,
        }


def run_controller(
    controller: Controller,
    scenario: Scenario,
    field: ImportanceField,
    positions_m: np.ndarray,
    steps: int,
    progress: bool | None = False,
) -> ControllerResult:
    """Run ``controller`` for ``steps`` control steps from ``positions_m``.

    Sensing happens at the start and after every move (the robot's footprint at its new position),
    the cost is scored on the true positions.
    """
    positions_m = field.check_positions(positions_m, "initial positions")
    c = scenario.control
    swarm = KinematicSwarm(positions_m, field.size_m, c.dt_s, c.max_speed_mps)
    sensed = SensedMaps(field, swarm.num_robots)
    fov = scenario.sensor.fov_m
    comm_range = scenario.comm.range_m

    def observe(step: int) -> Observation:
        p = swarm.measured_positions_m
        return Observation(step, p, sensed, disk_graph(p, comm_range))

    start = time.perf_counter()
    sensed.sense_square(swarm.true_positions_m, fov)
    j0 = coverage_cost(field, swarm.true_positions_m)
    costs = np.empty(steps + 1)
    observed = np.empty(steps + 1)
    costs[0] = 1.0
    observed[0] = sensed.observed_fraction()
    converged_step = None
    obs = observe(0)
    controller.reset(obs)
    with Progress(steps, controller.name, enabled=progress) as bar:
        for t in range(steps):
            swarm.step(controller.actions(obs))
            if converged_step is None and controller.converged:
                converged_step = t
            sensed.sense_square(swarm.true_positions_m, fov)
            costs[t + 1] = coverage_cost(field, swarm.true_positions_m) / j0 if j0 > 0 else 1.0
            observed[t + 1] = sensed.observed_fraction()
            obs = observe(t + 1)
            bar.advance()
    return ControllerResult(
        name=controller.name,
        normalized_cost=costs,
        observed_fraction=observed,
        final_positions_m=swarm.true_positions_m,
        initial_cost=j0,
        converged_step=converged_step,
        wall_time_s=time.perf_counter() - start,
    )
