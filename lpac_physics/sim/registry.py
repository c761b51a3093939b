"""Controller names -> controller objects."""

from __future__ import annotations

from collections.abc import Callable

from lpac_physics.config import CONTROLLER_NAMES, Scenario
from lpac_physics.coverage.control_law import GoalSeekingLaw
from lpac_physics.coverage.cvt import CentralizedCVT, ClairvoyantCVT, DecentralizedCVT
from lpac_physics.sim.controller import Controller
from lpac_physics.world.field import ImportanceField


def _law(s: Scenario) -> GoalSeekingLaw:
    c = s.control
    return GoalSeekingLaw(c.max_speed_mps, c.dt_s, c.freeze_oscillating)


_FACTORIES: dict[str, Callable[[Scenario, ImportanceField], Controller]] = {
    "clairvoyant": lambda s, f: ClairvoyantCVT(f, _law(s)),
    "centralized-cvt": lambda s, f: CentralizedCVT(_law(s)),
    "decentralized-cvt": lambda s, f: DecentralizedCVT(_law(s), s.control.local_window_m),
}
assert tuple(_FACTORIES) == CONTROLLER_NAMES


def make_controller(name: str, scenario: Scenario, field: ImportanceField) -> Controller:
    """A fresh controller by name (see ``CONTROLLER_NAMES``)."""
    try:
        factory = _FACTORIES[name]
    except KeyError:
        raise ValueError(
            f"unknown controller {name!r}; choose from {', '.join(CONTROLLER_NAMES)}"
        ) from None
    return factory(scenario, field)
