"""Sensor footprints as per-column row intervals (the form RunMasks takes)."""

from __future__ import annotations

import numpy as np


def nearest_cell(positions_m: np.ndarray, resolution_m: float) -> np.ndarray:
    """Grid corner nearest to each position, (N, 2) int64: round(p / resolution), halves away
    from zero (the reference's std::round on non-negative coordinates)."""
    return np.floor(np.asarray(positions_m) / resolution_m + 0.5).astype(np.int64)


def square_footprints(
    positions_m: np.ndarray, side_m: float, resolution_m: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Square fields of view centred on each robot: (robot, column, row_lo, row_hi) per column.

    The footprint of a robot at p covers cells [c - s // 2, c - s // 2 + s) in x and in y, with
    c = round(p / resolution) and s = round(side / resolution) cells (halves up). Columns and rows
    outside the grid are left for the caller (RunMasks.add_intervals) to clip.
    """
    side = int(np.floor(side_m / resolution_m + 0.5))
    corner = nearest_cell(positions_m, resolution_m) - side // 2
    n = len(corner)
    offsets = np.arange(side, dtype=np.int64)
    robots = np.repeat(np.arange(n, dtype=np.int64), side)
    cols = (corner[:, 0:1] + offsets).ravel()
    lo = np.repeat(corner[:, 1], side)
    return robots, cols, lo, lo + side
