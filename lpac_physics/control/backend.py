"""The robots a run loop drives: one interface for the kinematic points and the MuJoCo swarm.

The run loop (``sim.runner``) only uses what ``Backend`` declares, so every controller runs on
either; ``sim.swarms.make_backend`` picks one from the scenario.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

from lpac_physics.sensing.sensed import SensedMaps


class Event(Protocol):
    """Something that happened to one robot (a flip, a crash, leaving the world)."""

    def to_json(self) -> dict[str, Any]: ...


@runtime_checkable
class Backend(Protocol):
    """N robots driven by horizontal velocity commands at the control period ``dt_s``.

    ``true_positions_m`` (N, 2) drive the cost; ``measured_positions_m`` (N, 2) are what
    controllers get (GPS on the physics backend). ``sense`` adds what the robots see to their
    sensed maps (the physics backend maps each camera image at the GPS fix by default), and
    ``mapped_positions_m`` (N, 2) says where the backend maps each robot's images now.
    ``active`` (N,) marks robots still in the run; a robot lost to an event (``events``) keeps
    its last position and ignores commands.
    ``time_s`` is simulated time, takeoff included; ``collisions`` counts robot-robot contacts.
    A command u means what it means to the kinematic points, p <- p + u dt: the MuJoCo drones
    fly it as that motion from where they are (``physics.lowlevel``), so the same controllers
    run unchanged on both.
    """

    name: str  # "kinematic", "mujoco", "mavlink": ``ControllerResult.backend``
    dt_s: float
    time_s: float
    collisions: int
    events: list[Any]

    @property
    def num_robots(self) -> int: ...

    @property
    def true_positions_m(self) -> np.ndarray: ...

    @property
    def measured_positions_m(self) -> np.ndarray: ...

    @property
    def mapped_positions_m(self) -> np.ndarray: ...

    @property
    def active(self) -> np.ndarray: ...

    def takeoff(self) -> None:
        """Bring the robots to where they cover (a no-op for points)."""

    def step(self, velocities_mps: np.ndarray) -> None:
        """One control period; rejects non-finite or wrongly shaped commands."""

    def sense(self, sensed: SensedMaps, fov_m: float) -> None:
        """Add what each active robot's sensor sees now to ``sensed``."""

    def remove(self, robots: np.ndarray) -> None:
        """Take ``robots`` out of the run (a ``vanish`` fault): inactive from now, no event."""

    def fail_motors(self, robots: np.ndarray) -> None:
        """Stop the motors of ``robots`` (a ``motor`` fault; ValueError where there are none)."""
