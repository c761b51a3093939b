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
      mapped_positions_m: (N, 2) where each robot's images are mapped
        (``Backend.mapped_positions_m``): its fix, or its true position where images are
        mapped there (``physics.camera_mapped_at = "true"``, the reference's noise model,
        which crops its local and obstacle maps at the true position too). A robot's own
        map window is centred there (clipped to the world, as ``positions_m`` is), so it sits
        on its map as its images did. None: ``positions_m``. Only map windows use it, never a
        controller's geometry.
    """

    step: int
    positions_m: np.ndarray
    sensed: SensedMaps
    graph: Graph
    inbox: Inbox | None = None
    present: np.ndarray | None = None
    mapped_positions_m: np.ndarray | None = None

    @property
    def map_centres_m(self) -> np.ndarray:
        """(N, 2) where each robot's own map window is centred (``mapped_positions_m``)."""
        return self.positions_m if self.mapped_positions_m is None else self.mapped_positions_m

    @property
    def num_robots(self) -> int:
        return len(self.positions_m)
