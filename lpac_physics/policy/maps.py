"""The CNN's input maps: four ego-centric 32 x 32 channels per robot, built for all robots at once.

Channels (the paper's perception module), for a robot at cell c = round(p / resolution) (halves
up, as the sensor footprint):
  0. local importance: its sensed-importance map (the field on the cells it has sensed, 0
     elsewhere and outside the world) cropped to cells [c - w/2, c + w/2) on both axes
     (w = ``window_cells``, 256 in the paper) and resampled to S x S (S = 32) by an antialiased
     bilinear filter, exactly ``torch.nn.functional.interpolate(mode="bilinear",
     antialias=True, align_corners=False)`` on the dense crop;
  1. boundary: the same crop and resampling of the indicator "outside the world";
  2. neighbour x, 3. neighbour y: every neighbour j in the communication graph marks the pixel
     floor((p_j - p_i + R) / (2 R / S)) (clipped to the map) with (p_j - p_i) / R, R the
     communication range, x in channel 2 and y in channel 3; several in one pixel add up.
Axis order follows the grid: ``maps[n, ch, i, j]`` with i along x and j along y.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from lpac_physics.comm.graph import Graph
from lpac_physics.policy import _map_kernels
from lpac_physics.sensing.footprint import nearest_cell
from lpac_physics.sensing.sensed import SensedMaps

NUM_CHANNELS = 4
IMPORTANCE, BOUNDARY, NEIGHBOUR_X, NEIGHBOUR_Y = range(NUM_CHANNELS)


def antialias_weights(in_size: int, out_size: int) -> np.ndarray:
    """(out_size, in_size) resampling matrix of PyTorch's antialiased bilinear downsampling.

    Output pixel i is centred at (i + 0.5) * s in input pixels (s = in / out); input pixel x
    weighs max(0, 1 - |x + 0.5 - centre| / s) over the inputs torch's kernel visits, and each row
    is normalised to sum 1 (so rows at the edges renormalise over what lies inside).
    """
    if out_size > in_size:
        raise ValueError(f"antialias_weights only downsamples: {in_size} -> {out_size}")
    scale = in_size / out_size
    weights = np.zeros((out_size, in_size))
    for i in range(out_size):
        centre = scale * (i + 0.5)
        lo = max(int(centre - scale + 0.5), 0)
        hi = min(int(centre + scale + 0.5), in_size)
        x = np.arange(lo, hi)
        w = np.clip(1.0 - np.abs((x - centre + 0.5) / scale), 0.0, None)
        weights[i, lo:hi] = w / w.sum()
    return weights


def _taps(weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per input index, the output indices it feeds and their weights, padded with -1 / 0."""
    nz = weights != 0.0
    per_input = int(nz.sum(axis=0).max())
    out_idx = np.full((weights.shape[1], per_input), -1, dtype=np.int64)
    out_w = np.zeros((weights.shape[1], per_input))
    for x in range(weights.shape[1]):
        rows = np.flatnonzero(nz[:, x])
        out_idx[x, : len(rows)] = rows
        out_w[x, : len(rows)] = weights[rows, x]
    return out_idx, out_w


@dataclass(frozen=True)
class MapSpec:
    """Geometry of the perception maps.

    Attributes:
      window_cells: side of the local crop in grid cells (paper: 256).
      size_px: side of the CNN input (paper: 32).
      comm_range_m: communication range R (the scenario's ``comm.range_m``); sets the
        neighbour maps' extent (2R) and scale. Keyword-only, and no default: it is the run's.
    """

    window_cells: int = 256
    size_px: int = 32
    comm_range_m: float = field(kw_only=True)

    def __post_init__(self) -> None:
        if self.window_cells < self.size_px or self.window_cells % 2:
            raise ValueError(
                f"map window_cells must be even and >= size_px ({self.size_px}), "
                f"got {self.window_cells}"
            )
        if self.size_px < 1:
            raise ValueError(f"map size_px must be >= 1, got {self.size_px}")
        if not self.comm_range_m > 0:
            raise ValueError(f"map comm_range_m must be > 0, got {self.comm_range_m}")


class MapBuilder:
    """Builds (N, 4, S, S) float32 CNN inputs from the sensed maps, positions and graph.

    Args:
      spec: map geometry.
      world_cells: (W, H) of the grid.
      resolution_m: cell side in metres.
    """

    def __init__(self, spec: MapSpec, world_cells: tuple[int, int], resolution_m: float) -> None:
        self.spec = spec
        self.world_cells = (int(world_cells[0]), int(world_cells[1]))
        self.resolution_m = float(resolution_m)
        self.weights = antialias_weights(spec.window_cells, spec.size_px)
        self._tap_out, self._tap_w = _taps(self.weights)

    def __repr__(self) -> str:
        return (
            f"MapBuilder(window_cells={self.spec.window_cells}, size_px={self.spec.size_px}, "
            f"comm_range_m={self.spec.comm_range_m}, world_cells={self.world_cells})"
        )

    def crop_origins(self, positions_m: np.ndarray) -> np.ndarray:
        """(N, 2) int64 cell index of every crop's first cell."""
        return nearest_cell(positions_m, self.resolution_m) - self.spec.window_cells // 2

    def build(
        self, sensed: SensedMaps, positions_m: np.ndarray, graph: Graph,
        neighbour_positions_m: np.ndarray | None = None,
        centres_m: np.ndarray | None = None,
    ) -> np.ndarray:  # fmt: skip
        """All four channels for every robot. ``neighbour_positions_m`` (E, 2), aligned with
        ``graph.idx``: where each robot believes each neighbour is (a received message); default
        their positions in ``positions_m``. ``graph`` may then be directed. ``centres_m``
        (N, 2): where the importance and boundary windows are centred (``Observation``'s
        ``map_centres_m``); default ``positions_m``. The neighbour offsets are always taken
        from ``positions_m``."""
        p = np.asarray(positions_m, dtype=np.float64)
        centres = p if centres_m is None else np.asarray(centres_m, dtype=np.float64)
        maps = np.zeros((len(p), NUM_CHANNELS, self.spec.size_px, self.spec.size_px), np.float32)
        maps[:, IMPORTANCE] = self.importance(sensed, centres)
        self.add_context(maps, p, graph.edges(), neighbour_positions_m, centres)
        return maps

    def importance(self, sensed: SensedMaps, positions_m: np.ndarray) -> np.ndarray:
        """Channel 0 for every robot, (N, S, S) float64."""
        p = np.asarray(positions_m, dtype=np.float64)
        if p.shape != (sensed.num_robots, 2):
            raise ValueError(
                f"positions must have shape ({sensed.num_robots}, 2), got {p.shape}"
            )
        if sensed.field.shape != self.world_cells:
            raise ValueError(
                f"sensed maps are on a {sensed.field.shape} grid, the builder on {self.world_cells}"
            )
        size = self.spec.size_px
        local = np.empty((len(p), size, size))
        masks = sensed.robots
        _map_kernels.local_importance_maps(
            sensed.field.values, masks.runs, masks.counts, self.crop_origins(p),
            self.spec.window_cells, self._tap_out, self._tap_w, local,
        )  # fmt: skip
        return local

    def add_context(
        self, maps: np.ndarray, positions_m: np.ndarray, pairs: np.ndarray,
        neighbour_positions_m: np.ndarray | None = None, centres_m: np.ndarray | None = None,
    ) -> None:  # fmt: skip
        """Fills channels 1-3 of ``maps`` (N, 4, S, S) in place from positions and the directed
        neighbour pairs (E, 2) (i, j) (``add_neighbours``); channel 0 is left alone. The
        boundary window is centred on ``centres_m`` (default ``positions_m``)."""
        if centres_m is not None and np.shape(centres_m) != np.shape(positions_m):
            raise ValueError(f"centres_m must have the positions' shape {np.shape(positions_m)}, "
                             f"got {np.shape(centres_m)}")  # fmt: skip
        maps[:, BOUNDARY] = self.boundary(
            self.crop_origins(positions_m if centres_m is None else centres_m))
        maps[:, NEIGHBOUR_X:] = 0.0
        self.add_neighbours(maps, positions_m, pairs, neighbour_positions_m)

    def boundary(self, origins: np.ndarray) -> np.ndarray:
        """(N, S, S) resampled "outside the world" indicator: 1 - (W in_x)(W in_y)^T."""
        t = np.arange(self.spec.window_cells)
        inside = []
        for axis in range(2):
            cells = origins[:, axis, None] + t
            inside.append(((cells >= 0) & (cells < self.world_cells[axis])) @ self.weights.T)
        return 1.0 - inside[0][:, :, None] * inside[1][:, None, :]

    def add_neighbours(
        self, maps: np.ndarray, positions_m: np.ndarray, pairs: np.ndarray,
        neighbour_positions_m: np.ndarray | None = None,
    ) -> None:  # fmt: skip
        """Adds channels 2 and 3 (neighbour offsets / R) in place; pairs (E, 2) are (i, j): i's
        maps mark j, at ``positions_m[j]`` or at ``neighbour_positions_m`` (E, 2) when given."""
        pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
        if len(pairs) == 0:
            return
        i, j = pairs[:, 0], pairs[:, 1]
        r = self.spec.comm_range_m
        size = self.spec.size_px
        seen = positions_m[j] if neighbour_positions_m is None else neighbour_positions_m
        rel = seen - positions_m[i]
        pix = np.clip(np.floor((rel + r) / (2.0 * r / size)), 0, size - 1).astype(np.int64)
        np.add.at(maps, (i, NEIGHBOUR_X, pix[:, 0], pix[:, 1]), (rel[:, 0] / r).astype(np.float32))
        np.add.at(maps, (i, NEIGHBOUR_Y, pix[:, 0], pix[:, 1]), (rel[:, 1] / r).astype(np.float32))
