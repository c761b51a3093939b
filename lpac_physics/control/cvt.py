"""The paper's three CVT baselines (Lloyd-type controllers that go to their cell's centroid).

| controller | Voronoi sites | importance used for the centroid |
| --- | --- | --- |
| ClairvoyantCVT | all robots | the whole true field |
| CentralizedCVT | all robots | union of everything any robot has sensed so far |
| DecentralizedCVT | itself + graph neighbours | its own sensed cells in its local window |

With ``reference_compat`` a robot whose cell holds no importance heads for the mean of its exact
cell's vertices (the reference implementation's rule) instead of its grid cell's area centroid;
give them a law with ``reference_history`` too for the reference's freeze timing.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from lpac_physics.comm.channel import MessageLog
from lpac_physics.comm.graph import Graph
from lpac_physics.control.control_law import GoalSeekingLaw
from lpac_physics.control.observation import Observation
from lpac_physics.coverage.polygon import box_polygon, vertex_mean, voronoi_polygon
from lpac_physics.coverage.voronoi import (
    ZERO_MASS,
    VoronoiCells,
    local_voronoi_cells,
    voronoi_cells,
)
from lpac_physics.world.field import ImportanceField


class _CentroidSeeking:
    """Common part: goals = centroids of some Voronoi cells, actions from the control law."""

    name = ""
    message_floats = 0  # centralised: no messages between robots

    def __init__(self, law: GoalSeekingLaw, reference_compat: bool = False) -> None:
        self.law = law
        self.reference_compat = reference_compat
        self.cells: VoronoiCells | None = None
        self._goals: np.ndarray | None = None

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.law!r}{self._repr_options()})"

    def _repr_options(self) -> str:
        return ", reference_compat=True" if self.reference_compat else ""

    def cells_for(self, observation: Observation) -> VoronoiCells:
        raise NotImplementedError

    def exact_cell(self, observation: Observation, robot: int) -> np.ndarray:
        """Robot ``robot``'s exact Voronoi polygon among the sites this controller uses."""
        raise NotImplementedError

    def reset(self, observation: Observation) -> None:
        self.law.reset(observation.num_robots)
        self.cells = None
        self._goals = None

    def actions(self, observation: Observation) -> np.ndarray:
        self.cells = self.cells_for(observation)
        goals = self.cells.centroid_m
        if self.reference_compat:
            empty = self.cells.mass < ZERO_MASS
            if observation.present is not None:  # a robot that is gone stays where it was
                empty &= observation.present
            empty = np.flatnonzero(empty)
            if len(empty):
                goals = goals.copy()
                for robot in empty:
                    goals[robot] = vertex_mean(self.exact_cell(observation, int(robot)))
        self._goals = goals
        return self.law(observation.positions_m, goals)

    @property
    def goals_m(self) -> np.ndarray | None:
        return self._goals

    @property
    def converged(self) -> bool:
        return not bool(self.law.moving.any())


class ClairvoyantCVT(_CentroidSeeking):
    """Knows the whole true field and every position: the expert the policy imitates."""

    name = "clairvoyant"

    def __init__(
        self, field: ImportanceField, law: GoalSeekingLaw, reference_compat: bool = False
    ) -> None:
        super().__init__(law, reference_compat)
        self.field = field

    def cells_for(self, observation: Observation) -> VoronoiCells:
        return _among_present(observation, lambda p: voronoi_cells(self.field, p))

    def exact_cell(self, observation: Observation, robot: int) -> np.ndarray:
        return _world_cell(observation, robot)


class CentralizedCVT(_CentroidSeeking):
    """Every position and the union of all robots' sensed cells."""

    name = "centralized-cvt"

    def cells_for(self, observation: Observation) -> VoronoiCells:
        sensed = observation.sensed
        return _among_present(
            observation, lambda p: voronoi_cells(sensed.field, p, sensed.union, 0)
        )

    def exact_cell(self, observation: Observation, robot: int) -> np.ndarray:
        return _world_cell(observation, robot)


class DecentralizedCVT(_CentroidSeeking):
    """Each robot: itself and the neighbours it hears as sites (where their last message put
    them, ``Observation.inbox``), its own sensed cells in its local window. Its message is its
    position, 2 floats."""

    name = "decentralized-cvt"
    message_floats = 2

    def __init__(
        self, law: GoalSeekingLaw, window_m: float, reference_compat: bool = False
    ) -> None:
        super().__init__(law, reference_compat)
        self.window_m = float(window_m)
        self._sent: MessageLog | None = None  # its past positions, on a lossy channel
        self._heard: Graph | None = None
        self._neighbours_m: np.ndarray | None = None  # where each heard one is believed to be

    def __repr__(self) -> str:
        return f"DecentralizedCVT({self.law!r}, window_m={self.window_m}{self._repr_options()})"

    def reset(self, observation: Observation) -> None:
        super().reset(observation)
        self._sent = None

    def cells_for(self, observation: Observation) -> VoronoiCells:
        sensed = observation.sensed
        inbox = observation.inbox
        if inbox is None:  # the perfect channel: every neighbour in range, where it is now
            self._heard, self._neighbours_m = observation.graph, None
        else:
            if self._sent is None:
                self._sent = MessageLog.for_inbox(inbox, observation.num_robots, 2)
            self._sent.write(observation.step, observation.positions_m)
            self._heard, self._neighbours_m = inbox.heard, self._sent.read(inbox)
        return local_voronoi_cells(sensed.field, observation.positions_m, self._heard,
                                   sensed.robots, self.window_m, self._neighbours_m)  # fmt: skip

    def exact_cell(self, observation: Observation, robot: int) -> np.ndarray:
        """Among itself and its graph neighbours (wherever they are), clipped to its local
        window: the cells [round(p) - w/2, round(p) + w/2) of ``local_voronoi_cells``."""
        field = observation.sensed.field
        r = field.resolution_m
        half = int(np.floor(self.window_m / r + 0.5)) // 2
        positions = observation.positions_m
        centre = np.floor(positions[robot] / r + 0.5).astype(int)
        lo = np.maximum(centre - half, 0) * r
        hi = np.minimum(centre + half, field.shape) * r
        heard = self._heard
        assert heard is not None, "exact_cell follows cells_for"
        if self._neighbours_m is None:
            neighbours = positions[heard.neighbours(robot)]
        else:
            neighbours = self._neighbours_m[heard.ptr[robot] : heard.ptr[robot + 1]]
        return voronoi_polygon(positions[robot], neighbours, box_polygon(*lo, *hi))


def _among_present(
    observation: Observation, cells: Callable[[np.ndarray], VoronoiCells]
) -> VoronoiCells:
    """``cells`` of the robots the team knows to be in the run, as rows of all robots (one
    that is gone: an empty cell where it was)."""
    present = observation.present
    if present is None:
        return cells(observation.positions_m)
    rows = np.flatnonzero(present)
    p = observation.positions_m
    if not len(rows):  # everyone is gone: nobody moves
        none = np.zeros(len(p))
        return VoronoiCells(none, p.copy(), none, p.copy(), none, none.copy())
    return cells(p[rows]).scattered(rows, p)


def _world_cell(observation: Observation, robot: int) -> np.ndarray:
    field = observation.sensed.field
    width, height = np.asarray(field.shape) * field.resolution_m
    positions = observation.positions_m
    others = np.ones(len(positions), dtype=bool)
    others[robot] = False
    if observation.present is not None:
        others &= observation.present
    others = positions[others]
    return voronoi_polygon(positions[robot], others, box_polygon(0.0, 0.0, width, height))
