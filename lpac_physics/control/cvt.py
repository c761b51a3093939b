"""The paper's three CVT baselines (Lloyd-type controllers that go to their cell's centroid).

| controller | Voronoi sites | importance used for the centroid |
| --- | --- | --- |
| ClairvoyantCVT | all robots | the whole true field |
| CentralizedCVT | all robots | union of everything any robot has sensed so far |
| DecentralizedCVT | itself + graph neighbours | its own sensed cells in its local window |
"""

from __future__ import annotations

import numpy as np

from lpac_physics.control.control_law import GoalSeekingLaw
from lpac_physics.control.observation import Observation
from lpac_physics.coverage.voronoi import VoronoiCells, local_voronoi_cells, voronoi_cells
from lpac_physics.world.field import ImportanceField


class _CentroidSeeking:
    """Common part: goals = centroids of some Voronoi cells, actions from the control law."""

    name = ""

    def __init__(self, law: GoalSeekingLaw) -> None:
        self.law = law
        self.cells: VoronoiCells | None = None

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.law!r})"

    def cells_for(self, observation: Observation) -> VoronoiCells:
        raise NotImplementedError

    def reset(self, observation: Observation) -> None:
        self.law.reset(observation.num_robots)
        self.cells = None

    def actions(self, observation: Observation) -> np.ndarray:
        self.cells = self.cells_for(observation)
        return self.law(observation.positions_m, self.cells.centroid_m)

    @property
    def goals_m(self) -> np.ndarray | None:
        return None if self.cells is None else self.cells.centroid_m

    @property
    def converged(self) -> bool:
        return not bool(self.law.moving.any())


class ClairvoyantCVT(_CentroidSeeking):
    """Knows the whole true field and every position: the expert the policy imitates."""

    name = "clairvoyant"

    def __init__(self, field: ImportanceField, law: GoalSeekingLaw) -> None:
        super().__init__(law)
        self.field = field

    def cells_for(self, observation: Observation) -> VoronoiCells:
        return voronoi_cells(self.field, observation.positions_m)


class CentralizedCVT(_CentroidSeeking):
    """Every position and the union of all robots' sensed cells."""

    name = "centralized-cvt"

    def cells_for(self, observation: Observation) -> VoronoiCells:
        sensed = observation.sensed
        return voronoi_cells(sensed.field, observation.positions_m, sensed.union, 0)


class DecentralizedCVT(_CentroidSeeking):
    """Each robot: itself and its neighbours as sites, its own sensed cells in its local window."""

    name = "decentralized-cvt"

    def __init__(self, law: GoalSeekingLaw, window_m: float) -> None:
        super().__init__(law)
        self.window_m = float(window_m)

    def __repr__(self) -> str:
        return f"DecentralizedCVT({self.law!r}, window_m={self.window_m})"

    def cells_for(self, observation: Observation) -> VoronoiCells:
        sensed = observation.sensed
        return local_voronoi_cells(
            sensed.field, observation.positions_m, observation.graph, sensed.robots, self.window_m
        )
