"""What a controller is given each control step."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lpac_physics.comm.graph import Graph
from lpac_physics.sensing.sensed import SensedMaps


@dataclass(frozen=True)
class Observation:
    """The team's information at one control step.

    Attributes:
      step: control step index (0 at the start).
      positions_m: (N, 2) measured positions (exact on the kinematic backend).
      sensed: every robot's cumulative sensed cells and their union.
      graph: communication graph on the measured positions.
    """

    step: int
    positions_m: np.ndarray
    sensed: SensedMaps
    graph: Graph

    @property
    def num_robots(self) -> int:
        return len(self.positions_m)
