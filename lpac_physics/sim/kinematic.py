"""The paper's kinematic world: single integrators at the control rate, clamped to the world."""

from __future__ import annotations

import numpy as np

from lpac_physics.control.commands import checked_commands
from lpac_physics.physics.camera import MAPPED_AT
from lpac_physics.physics.gps import GpsReceivers
from lpac_physics.sensing.footprint import square_footprints
from lpac_physics.sensing.sensed import SensedMaps

# The reference keeps robots this far inside the world's edges.
EDGE_MARGIN_M = 1e-4


class KinematicSwarm:
    """N point robots, p <- p + v dt with |v| <= max speed, kept inside [0, W] x [0, H].

    Positions are measured exactly, or by ``gps`` (``physics.GpsReceivers``: the first fix at
    the starts, then ``gps_fixes_per_step`` fixes after every move); with a GPS, each robot's
    sensed square is centred on its fix (``mapped_at = "gps"``, as a real vehicle maps its
    image) or on its true position ("true"). ``step`` rejects non-finite or wrongly shaped
    commands (nothing moves in that case). Points never collide, crash or leave the world:
    ``collisions`` stays 0 and ``events`` empty (the ``control.backend.Backend`` interface).
    A removed robot (``remove``) stays where it was, senses nothing and ignores commands.
    """

    name = "kinematic"
    collisions = 0

    def __init__(
        self,
        positions_m: np.ndarray,
        world_size_m: tuple[float, float],
        dt_s: float,
        max_speed_mps: float,
        gps: GpsReceivers | None = None,
        gps_fixes_per_step: int = 1,
        mapped_at: str = "gps",
    ) -> None:
        if mapped_at not in MAPPED_AT:
            raise ValueError(f"mapped_at must be one of {', '.join(MAPPED_AT)}, got {mapped_at!r}")
        if gps_fixes_per_step < 1:
            raise ValueError(f"gps_fixes_per_step must be >= 1, got {gps_fixes_per_step}")
        self.world_size_m = (float(world_size_m[0]), float(world_size_m[1]))
        self.dt_s = float(dt_s)
        self.max_speed_mps = float(max_speed_mps)
        self._positions = self._clamp(np.array(positions_m, dtype=np.float64))
        self.gps = gps
        self.name = "kinematic" if gps is None else "kinematic-gps"
        self.gps_fixes_per_step = int(gps_fixes_per_step)
        self.mapped_at = mapped_at
        self._measured = self._positions if gps is None else gps.fix(self._positions)
        self.time_s = 0.0
        self.steps = 0
        self.events: list = []
        self._active = np.ones(len(self._positions), dtype=bool)

    def __repr__(self) -> str:
        return (
            f"KinematicSwarm(num_robots={self.num_robots}, world_size_m={self.world_size_m}, "
            f"dt_s={self.dt_s}, max_speed_mps={self.max_speed_mps}, "
            f"gps={'exact' if self.gps is None else self.gps.params})"
        )

    @property
    def num_robots(self) -> int:
        return len(self._positions)

    @property
    def true_positions_m(self) -> np.ndarray:
        return self._positions.copy()

    @property
    def measured_positions_m(self) -> np.ndarray:
        return self._measured.copy()

    @property
    def mapped_positions_m(self) -> np.ndarray:
        """(N, 2) where ``sense`` centres each robot's square: its fix or its true position."""
        return self._mapping_positions().copy()

    @property
    def active(self) -> np.ndarray:
        """(N,) which robots are still in the run: all but the removed."""
        return self._active.copy()

    def remove(self, robots: np.ndarray) -> None:
        """Take ``robots`` out of the run (a fault: ``vanish``)."""
        self._active[np.asarray(robots, dtype=np.int64)] = False

    def fail_motors(self, robots: np.ndarray) -> None:
        raise ValueError("points have no motors: a motor fault needs the mujoco backend")

    def takeoff(self) -> None:
        """Nothing to do: points start where they cover."""

    def sense(self, sensed: SensedMaps, fov_m: float) -> None:
        """Every robot senses the ``fov_m`` square centred on it (on its fix: see the class)."""
        p = self._mapping_positions()
        if self._active.all():
            sensed.sense_square(p, fov_m)
            return
        robots, cols, lo, hi = square_footprints(p, fov_m, sensed.field.resolution_m)
        keep = self._active[robots]
        sensed.add_footprints(robots[keep], cols[keep], lo[keep], hi[keep])

    def _mapping_positions(self) -> np.ndarray:
        at_fix = self.gps is not None and self.mapped_at == "gps"
        return self._measured if at_fix else self._positions

    def _clamp(self, p: np.ndarray) -> np.ndarray:
        sx, sy = self.world_size_m
        lo = EDGE_MARGIN_M
        np.clip(p[:, 0], lo, sx - lo, out=p[:, 0])
        np.clip(p[:, 1], lo, sy - lo, out=p[:, 1])
        return p

    def step(self, velocities_mps: np.ndarray) -> None:
        v = checked_commands(velocities_mps, self.num_robots, self.max_speed_mps)
        v = np.where(self._active[:, None], v, 0.0)
        self._positions = self._clamp(self._positions + v * self.dt_s)
        if self.gps is None:
            self._measured = self._positions
        else:
            for _ in range(self.gps_fixes_per_step):
                self._measured = self.gps.fix(self._positions)
        self.time_s += self.dt_s
        self.steps += 1
