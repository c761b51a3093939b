"""A whole scenario: build the world once, run every named controller from the same starts."""

from __future__ import annotations

from lpac_physics.config import Scenario
from lpac_physics.sim.registry import make_controller
from lpac_physics.sim.runner import ControllerResult, run_controller
from lpac_physics.world.build import build_field, initial_positions, scenario_rngs


def run_scenario(scenario: Scenario, progress: bool | None = False) -> list[ControllerResult]:
    world_rng, robots_rng = scenario_rngs(scenario.seed)
    field = build_field(scenario, world_rng)
    starts = initial_positions(scenario, field, robots_rng)
    results = []
    for name in scenario.run.controllers:
        controller = make_controller(name, scenario, field)
        steps = scenario.run.steps
        results.append(run_controller(controller, scenario, field, starts, steps, progress))
    return results
