"""Voronoi cells on the grid: per-robot mass, centroid, inertia and coverage cost.

A cell of the grid belongs to the robot nearest to its centre (the discrete Voronoi partition that
the coverage cost uses). Everything is read off column prefix sums of the field (``ColumnMoments``),
so the cost of a query grows with robots x world side, not with the world's area.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lpac_physics import _kernels as K
from lpac_physics.comm.graph import Graph
from lpac_physics.sensing.masks import RunMasks
from lpac_physics.world.field import ImportanceField

# Mass below this counts as empty: the cell's geometric centroid is used instead (the reference's
# kEps for the same decision).
ZERO_MASS = 1e-10


@dataclass(frozen=True)
class VoronoiCells:
    """Per-robot moments of Voronoi cells, (N,) or (N, 2), in metres and field units.

    Attributes:
      mass: sum of Phi over the cell's (observed) cells.
      centroid_m: Phi-weighted centroid; the geometric centroid of the cell where mass <= ZERO_MASS.
      area_m2: area of the whole cell (observed or not).
      geometric_centroid_m: unweighted centroid of the cell's grid cells.
      cost: sum over the cell's (observed) cells of Phi(c) |c - p|^2 * cell area (m^2 per m^2 cell).
      inertia: sum of Phi(c) |c - centroid|^2 * cell area: the polar moment about the centroid.
    """

    mass: np.ndarray
    centroid_m: np.ndarray
    area_m2: np.ndarray
    geometric_centroid_m: np.ndarray
    cost: np.ndarray
    inertia: np.ndarray

    @classmethod
    def from_moments(
        cls, moments: np.ndarray, sites_cells: np.ndarray, resolution_m: float
    ) -> VoronoiCells:
        r = resolution_m
        mass = moments[:, K.MASS]
        area = moments[:, K.AREA]
        safe_area = np.where(area > 0, area, 1.0)
        geometric = np.where(
            (area > 0)[:, None],
            moments[:, [K.AREA_X, K.AREA_Y]] / safe_area[:, None],
            sites_cells,
        )
        heavy = mass > ZERO_MASS
        safe_mass = np.where(heavy, mass, 1.0)
        centroid = np.where(
            heavy[:, None], moments[:, [K.MASS_X, K.MASS_Y]] / safe_mass[:, None], geometric
        )
        cost = moments[:, K.COST]
        offset2 = ((centroid - sites_cells) ** 2).sum(axis=1)
        inertia = np.maximum(cost - mass * offset2, 0.0)
        area_m2 = r * r
        return cls(
            mass=mass,
            centroid_m=centroid * r,
            area_m2=area * area_m2,
            geometric_centroid_m=geometric * r,
            cost=cost * area_m2 * area_m2,
            inertia=inertia * area_m2 * area_m2,
        )


    def scattered(self, rows: np.ndarray, positions_m: np.ndarray) -> VoronoiCells:
        """These cells (of the robots ``rows``) as rows of all N robots at ``positions_m``
        (N, 2): the others get an empty cell at their own position."""
        n = len(positions_m)

        def spread(values: np.ndarray, fill: np.ndarray | float) -> np.ndarray:
            out = np.array(np.broadcast_to(fill, (n, *values.shape[1:])), dtype=np.float64)
            out[rows] = values
            return out

        p = np.asarray(positions_m, dtype=np.float64)
        return VoronoiCells(
            mass=spread(self.mass, 0.0), centroid_m=spread(self.centroid_m, p),
            area_m2=spread(self.area_m2, 0.0),
            geometric_centroid_m=spread(self.geometric_centroid_m, p),
            cost=spread(self.cost, 0.0), inertia=spread(self.inertia, 0.0),
        )  # fmt: skip


_NO_RUNS = np.zeros((1, 1, 2), dtype=np.int32)
_NO_COUNTS = np.zeros(1, dtype=np.int32)


def _sites(field: ImportanceField, positions_m: np.ndarray) -> np.ndarray:
    return field.check_positions(positions_m) / field.resolution_m


def voronoi_cells(
    field: ImportanceField,
    positions_m: np.ndarray,
    observed: RunMasks | None = None,
    mask_index: int = 0,
) -> VoronoiCells:
    """Voronoi cells of all robots over the whole field, or over ``observed.dense(mask_index)``.

    Ties: a cell centre equidistant from two robots goes to the one with the larger y, then to the
    lower index; robots at the same position share nothing (the lower index owns the cell).
    """
    sites = _sites(field, positions_m)
    px = np.ascontiguousarray(sites[:, 0])
    py = np.ascontiguousarray(sites[:, 1])
    order = np.argsort(py, kind="stable")
    out = np.empty((len(px), K.N_MOMENTS))
    m = field.moments
    if observed is None:
        K.voronoi_moments(px, py, order, m.prefix, _NO_RUNS, _NO_COUNTS, False, out)
    else:
        if observed.shape != field.shape:
            raise ValueError(f"mask shape {observed.shape} != field shape {field.shape}")
        runs, counts = observed.runs[mask_index], observed.counts[mask_index]
        K.voronoi_moments(px, py, order, m.prefix, runs, counts, True, out)
    return VoronoiCells.from_moments(out, sites, field.resolution_m)


def local_voronoi_cells(
    field: ImportanceField,
    positions_m: np.ndarray,
    graph: Graph,
    observed: RunMasks,
    window_m: float,
    neighbour_positions_m: np.ndarray | None = None,
) -> VoronoiCells:
    """Each robot's own cell among itself and its graph neighbours, inside its square local window
    of side ``window_m`` (cells [round(p) - w/2, round(p) + w/2)), weighted by its own mask
    ``observed`` (one mask per robot).

    ``neighbour_positions_m`` (E, 2), aligned with ``graph.idx``: where each robot believes each
    of its neighbours is (a message it received, ``comm.channel``); default their positions in
    ``positions_m``. ``graph`` may then be directed (robot i's row: those it heard)."""
    sites = _sites(field, positions_m)
    if observed.count != len(sites):
        raise ValueError(f"need one mask per robot: {observed.count} masks, {len(sites)} robots")
    if graph.num_nodes != len(sites):
        raise ValueError(f"graph has {graph.num_nodes} nodes for {len(sites)} robots")
    if neighbour_positions_m is None:
        neighbours = sites[graph.idx]
    else:
        neighbours = np.asarray(neighbour_positions_m, dtype=np.float64) / field.resolution_m
        if neighbours.shape != (len(graph.idx), 2):
            raise ValueError(f"neighbour_positions_m must have shape ({len(graph.idx)}, 2), "
                             f"got {neighbours.shape}")  # fmt: skip
    half = int(np.floor(window_m / field.resolution_m + 0.5)) // 2
    out = np.empty((len(sites), K.N_MOMENTS))
    m = field.moments
    K.local_voronoi_moments(
        np.ascontiguousarray(sites[:, 0]), np.ascontiguousarray(sites[:, 1]), graph.ptr,
        np.ascontiguousarray(neighbours[:, 0]), np.ascontiguousarray(neighbours[:, 1]), half,
        m.prefix, observed.runs, observed.counts, out,
    )  # fmt: skip
    return VoronoiCells.from_moments(out, sites, field.resolution_m)


def coverage_cost(field: ImportanceField, positions_m: np.ndarray) -> float:
    """J = sum over cells c of Phi(c) |c - p_nearest(c)|^2 (times the cell area, 1 at 1 m cells)."""
    return float(voronoi_cells(field, positions_m).cost.sum())
