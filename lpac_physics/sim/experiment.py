"""A whole scenario: build the world once, run every named controller from the same starts."""

from __future__ import annotations

from collections.abc import Iterator

from lpac_physics.config import Scenario
from lpac_physics.sim.registry import make_controller
from lpac_physics.sim.runner import ControllerResult, StepObserver, run_controller
from lpac_physics.sim.worlds import build_field, initial_positions, scenario_rngs


def iter_scenario(
    scenario: Scenario, progress: bool | None = False, observer: StepObserver | None = None,
    interruptible: bool = False,
) -> Iterator[ControllerResult]:
    """Each controller's result as soon as it is done, so a caller can save it before the next.
    ``observer`` (e.g. the viewer) watches every controller's run in turn. ``interruptible``:
    Ctrl-C ends the current controller's run, which is yielded with the steps done
    (``ControllerResult.interrupted``), and no other runs."""
    world_rng, robots_rng = scenario_rngs(scenario.seed)
    field = build_field(scenario, world_rng)
    starts = initial_positions(scenario, field, robots_rng)
    # all made first, so a bad policy file fails before the first run, not after it
    controllers = [make_controller(name, scenario, field) for name in scenario.run.controllers]
    for controller in controllers:
        steps = scenario.run.steps
        observers = () if observer is None else (observer,)
        result = run_controller(controller, scenario, field, starts, steps, progress, observers,
                                interruptible=interruptible)  # fmt: skip
        yield result
        if result.interrupted:
            return


def run_scenario(
    scenario: Scenario, progress: bool | None = False, observer: StepObserver | None = None
) -> list[ControllerResult]:
    return list(iter_scenario(scenario, progress, observer))
