"""Compiled inner loops of the perception maps (Numba). Each has a dense reference in tests."""

from __future__ import annotations

import numpy as np
from numba import njit, prange


@njit(cache=True, parallel=True)
def local_importance_maps(
    values: np.ndarray,
    runs: np.ndarray,
    counts: np.ndarray,
    origins: np.ndarray,
    window: int,
    tap_out: np.ndarray,
    tap_w: np.ndarray,
    out: np.ndarray,
) -> None:
    """Downsampled crops of every robot's sensed importance map, straight from its row runs.

    Robot n's crop covers cells [origins[n, 0], + window) x [origins[n, 1], + window); cells
    outside the grid or unsensed are 0. Input row (or column) t of the crop adds
    ``tap_w[t, k] * value`` to output row ``tap_out[t, k]`` (-1 = unused tap): the separable
    resampling filter. ``out`` (N, S, S) is overwritten.
    """
    width = runs.shape[1]
    size = out.shape[1]
    taps = tap_out.shape[1]
    for n in prange(len(origins)):
        ox = origins[n, 0]
        oy = origins[n, 1]
        rows_done = np.zeros((window, size), dtype=np.float64)
        for c in range(window):
            col = ox + c
            if col < 0 or col >= width:
                continue
            for r in range(counts[n, col]):
                a = max(runs[n, col, r, 0], oy)
                b = min(runs[n, col, r, 1], oy + window)
                for y in range(a, b):
                    v = values[col, y]
                    t = y - oy
                    for k in range(taps):
                        o = tap_out[t, k]
                        if o >= 0:
                            rows_done[c, o] += tap_w[t, k] * v
        for i in range(size):
            for j in range(size):
                out[n, i, j] = 0.0
        for c in range(window):
            for k in range(taps):
                i = tap_out[c, k]
                if i >= 0:
                    w = tap_w[c, k]
                    for j in range(size):
                        out[n, i, j] += w * rows_done[c, j]
