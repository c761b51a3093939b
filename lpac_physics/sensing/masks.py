"""Sets of grid cells stored as sorted row runs per column (run-length masks).

A sensed map is the importance field restricted to a set of cells; because sensing is exact, the
set is all we store. Per column we keep sorted, disjoint [start, end) runs of rows. A sensor
footprint is convex, so it adds one interval per column it spans, and any convex query region (a
Voronoi cell) sums over a sensed set with two prefix-sum reads per run: no per-cell work anywhere.

Memory: M masks x W columns x R runs x 8 bytes (R grows on demand, starting at 4). 32 robots on a
1024 x 1024 world with R = 4 take 1 MiB, against 32 MiB for 32 dense boolean maps.
"""

from __future__ import annotations

import numpy as np

from lpac_physics import _kernels


class RunMasks:
    """M cell sets on a W x H grid.

    Args:
      count: number of masks M (one per robot, or 1 for a union).
      shape: grid (W, H).
      capacity: initial runs per column; doubled automatically when a column needs more.
    """

    def __init__(self, count: int, shape: tuple[int, int], capacity: int = 4) -> None:
        if count < 1:
            raise ValueError(f"RunMasks needs at least one mask, got {count}")
        self.shape = (int(shape[0]), int(shape[1]))
        self.runs = np.zeros((count, self.shape[0], capacity, 2), dtype=np.int32)
        self.counts = np.zeros((count, self.shape[0]), dtype=np.int32)
        self.cells = np.zeros(count, dtype=np.int64)

    @property
    def count(self) -> int:
        return self.runs.shape[0]

    @property
    def nbytes(self) -> int:
        return self.runs.nbytes + self.counts.nbytes + self.cells.nbytes

    def add_intervals(
        self, masks: np.ndarray, cols: np.ndarray, lo: np.ndarray, hi: np.ndarray
    ) -> np.ndarray:
        """Add rows [lo[e], hi[e]) of column cols[e] to mask masks[e]; returns new cells per mask.

        Intervals are clipped to the grid; empty ones are ignored.
        """
        masks = np.ascontiguousarray(masks, dtype=np.int64).ravel()
        cols = np.ascontiguousarray(cols, dtype=np.int64).ravel()
        lo = np.ascontiguousarray(lo, dtype=np.int64).ravel()
        hi = np.ascontiguousarray(hi, dtype=np.int64).ravel()
        if not (len(masks) == len(cols) == len(lo) == len(hi)):
            raise ValueError("masks, cols, lo and hi must have the same length")
        if len(masks) and (masks.min() < 0 or masks.max() >= self.count):
            raise IndexError(f"mask index out of range [0, {self.count})")
        added = np.zeros(self.count, dtype=np.int64)
        start = 0
        while True:
            start = _kernels.insert_runs(
                self.runs, self.counts, masks, cols, lo, hi, added, self.shape[1], start
            )
            if start == len(cols):
                break
            self._grow()
        self.cells += added
        return added

    def _grow(self) -> None:
        m, w, r, _ = self.runs.shape
        grown = np.zeros((m, w, 2 * r, 2), dtype=np.int32)
        grown[:, :, :r] = self.runs
        self.runs = grown

    def dense(self, index: int) -> np.ndarray:
        """Mask ``index`` as a (W, H) boolean array."""
        out = np.zeros(self.shape, dtype=bool)
        counts = self.counts[index]
        for col in np.flatnonzero(counts):
            for a, b in self.runs[index, col, : counts[col]]:
                out[col, a:b] = True
        return out

    def fraction(self) -> np.ndarray:
        """Fraction of the grid's cells in each mask, (M,)."""
        return self.cells / float(self.shape[0] * self.shape[1])
