"""What the robots have sensed so far: each robot's cumulative cell set and their union."""

from __future__ import annotations

import numpy as np

from lpac_physics.sensing.footprint import square_footprints
from lpac_physics.sensing.masks import RunMasks
from lpac_physics.world.field import ImportanceField


class SensedMaps:
    """Per-robot and union sensed cell sets on a field, updated from sensor footprints.

    The sensed importance map of robot i is ``field.values`` on ``robots.dense(i)`` and zero
    elsewhere (sensing is exact, as in the paper); ``union`` (a single mask) is what the whole team
    has seen.
    """

    def __init__(self, field: ImportanceField, num_robots: int) -> None:
        self.field = field
        self.robots = RunMasks(num_robots, field.shape)
        self.union = RunMasks(1, field.shape)
        self.blind = np.zeros(num_robots, dtype=bool)  # failed sensors: footprints dropped

    @property
    def num_robots(self) -> int:
        return self.robots.count

    def add_footprints(
        self, robots: np.ndarray, cols: np.ndarray, lo: np.ndarray, hi: np.ndarray
    ) -> None:
        """Add per-column row intervals [lo, hi) of ``cols`` to the sets of ``robots``; those of
        ``blind`` robots (a failed sensor) are dropped."""
        if self.blind.any():
            keep = ~self.blind[robots]
            robots, cols, lo, hi = robots[keep], cols[keep], lo[keep], hi[keep]
        self.robots.add_intervals(robots, cols, lo, hi)
        self.union.add_intervals(np.zeros_like(robots), cols, lo, hi)

    def sense_square(self, positions_m: np.ndarray, side_m: float) -> None:
        """Every robot senses the square of side ``side_m`` centred on it."""
        self.add_footprints(*square_footprints(positions_m, side_m, self.field.resolution_m))

    def observed_fraction(self) -> float:
        """Fraction of the world's cells seen by any robot."""
        return float(self.union.fraction()[0])

    def robot_importance(self, index: int) -> np.ndarray:
        """Robot ``index``'s sensed importance map, (W, H) float64 (zero where unsensed)."""
        return np.where(self.robots.dense(index), self.field.values, 0.0)

    def union_importance(self) -> np.ndarray:
        """The union sensed importance map, (W, H) float64."""
        return np.where(self.union.dense(0), self.field.values, 0.0)

    @property
    def nbytes(self) -> int:
        return self.robots.nbytes + self.union.nbytes
