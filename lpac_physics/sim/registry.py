"""Controller names -> controller objects."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from lpac_physics.config import (
    CONTROLLER_NAMES,
    POLICY_NAMES,
    POLICY_PREFIX,
    Scenario,
    position_noise_m,
)
from lpac_physics.control.control_law import GoalSeekingLaw
from lpac_physics.control.controller import Controller
from lpac_physics.control.cvt import CentralizedCVT, ClairvoyantCVT, DecentralizedCVT
from lpac_physics.world.field import ImportanceField

ASSETS = Path(__file__).resolve().parents[1] / "assets"


def shipped_policy(name: str) -> Path:
    """The policy file of a name in ``POLICY_NAMES`` (its card is the folder's README.md)."""
    if name not in POLICY_NAMES:
        raise ValueError(f"{name!r} is not a shipped policy; choose from {', '.join(POLICY_NAMES)}")
    return ASSETS / ("lpac-k3" if name == "lpac" else name) / "policy.pt"


# The main shipped policy (lpac_physics/assets/lpac-k3/README.md).
SHIPPED_POLICY = shipped_policy("lpac")


def _law(s: Scenario, noisy_freeze: bool = False) -> GoalSeekingLaw:
    """The CVT law; ``noisy_freeze`` (D-CVT) gives it the positions' noise, so its freeze works
    on GPS fixes too (``GoalSeekingLaw`` docstring: measured, it hurts Clairvoyant and C-CVT)."""
    c = s.control
    noise = position_noise_m(s) if noisy_freeze else 0.0
    return GoalSeekingLaw(
        c.max_speed_mps, c.dt_s, c.freeze_oscillating, noise, reference_history=c.reference_compat
    )


def lpac_controller(path: str | Path, scenario: Scenario, name: str = "lpac") -> Controller:
    """An LPAC controller from a policy file (torch is imported only here)."""
    from lpac_physics.policy.lpac_controller import LPACController
    from lpac_physics.policy.policy_file import load_policy

    path = Path(path)
    if not path.is_file():
        hint = (
            " (the shipped policy is missing from this checkout; train one with "
            "`lpac-physics train` and pass --controller lpac:PATH)"
            if path.parent.parent == ASSETS
            else ""
        )
        raise FileNotFoundError(f"policy file not found: {path}{hint}")
    policy = load_policy(path)
    return LPACController(policy, scenario.comm.range_m, scenario.control.max_speed_mps, name)


_FACTORIES: dict[str, Callable[[Scenario, ImportanceField], Controller]] = {
    "clairvoyant": lambda s, f: ClairvoyantCVT(f, _law(s), s.control.reference_compat),
    "centralized-cvt": lambda s, f: CentralizedCVT(_law(s), s.control.reference_compat),
    "decentralized-cvt": lambda s, f: DecentralizedCVT(
        _law(s, True), s.control.local_window_m, s.control.reference_compat
    ),
    "lpac": lambda s, f: lpac_controller(s.run.policy_file or SHIPPED_POLICY, s),
    **{name: (lambda s, f, name=name: lpac_controller(shipped_policy(name), s, name))
       for name in POLICY_NAMES[1:]},
}
assert tuple(_FACTORIES) == CONTROLLER_NAMES


def make_controller(name: str, scenario: Scenario, field: ImportanceField) -> Controller:
    """A fresh controller by name (see ``CONTROLLER_NAMES``), or ``lpac:PATH``."""
    if name.startswith(POLICY_PREFIX) and len(name) > len(POLICY_PREFIX):
        return lpac_controller(name[len(POLICY_PREFIX) :], scenario, name)
    try:
        factory = _FACTORIES[name]
    except KeyError:
        raise ValueError(
            f"unknown controller {name!r}; choose from {', '.join(CONTROLLER_NAMES)} "
            f"or {POLICY_PREFIX}PATH"
        ) from None
    return factory(scenario, field)
