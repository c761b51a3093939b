"""What a controller is given each control step."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lpac_physics.comm.channel import Inbox
from lpac_physics.comm.graph import Graph
from lpac_physics.sensing.sensed import SensedMaps


@dataclass(frozen=True)
class Observation:
    """The team's information at one control step.

    Attributes:
      step: control step index (0 at the start).
      positions_m: (N, 2) measured positions (exact on the kinematic backend).
      sensed: every robot's cumulative sensed cells and their union.
      graph: communication graph on the measured positions (who is in range).
      inbox: what each robot holds from the robots in range (``comm.channel``), for the
        controllers that talk to their neighbours; None: the perfect channel, every robot in
        range heard at this step.
      present: (N,) bool, the robots the team knows to be in the run (a removed robot's
        cells go to the others); None: all of them.
    """

    step: int
    positions_m: np.ndarray
    sensed: SensedMaps
    graph: Graph
    inbox: Inbox | None = None
    present: np.ndarray | None = None

    @property
    def num_robots(self) -> int:
        return len(self.positions_m)
