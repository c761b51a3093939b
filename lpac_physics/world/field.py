"""The importance density field (IDF) on a grid, with the column prefix sums every query reads.

Conventions (see ARCHITECTURE.md): ``values[i, j]`` covers x in [i, i+1) * resolution and
y in [j, j+1) * resolution, in metres; the first index is x. A cell is represented by its centre
((i + 0.5), (j + 0.5)) * resolution.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from lpac_physics import _kernels


@dataclass(frozen=True)
class ColumnMoments:
    """Per-column prefix sums of Phi * (1, y, y^2), y the cell-centre row coordinate in cells.

    ``prefix[i, j, :] = sum over j' < j of Phi[i, j'] * (1, y, y^2)`` with y = j' + 0.5; shape
    (W, H + 1, 3), float64, the three moments side by side so one read fetches all of them. The
    moments of any run of rows [a, b) in column i are ``prefix[i, b] - prefix[i, a]``, so a convex
    region is summed in time proportional to its width, not its area.
    """

    prefix: np.ndarray

    @classmethod
    def of(cls, values: np.ndarray) -> ColumnMoments:
        width, height = values.shape
        prefix = np.empty((width, height + 1, 3), dtype=np.float64)
        _kernels.column_prefix_sums(values, prefix)
        prefix.setflags(write=False)
        return cls(prefix)

    @property
    def nbytes(self) -> int:
        return self.prefix.nbytes


@dataclass(frozen=True)
class ImportanceField:
    """A non-negative importance density on a W x H grid of square cells.

    Attributes:
      values: (W, H) float64, non-negative and finite; read-only.
      resolution_m: side of one cell in metres.
      moments: column prefix sums of ``values`` (built once, on construction).
    """

    values: np.ndarray
    resolution_m: float = 1.0
    moments: ColumnMoments = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        values = np.array(self.values, dtype=np.float64, copy=True)
        if values.ndim != 2 or min(values.shape) < 1:
            raise ValueError(
                f"importance field must be a non-empty 2-D grid, got shape {values.shape}"
            )
        if not np.all(np.isfinite(values)):
            bad = np.argwhere(~np.isfinite(values))[0]
            raise ValueError(
                f"importance field has a non-finite value at cell {tuple(int(v) for v in bad)}; "
                "replace NaN/inf cells (e.g. with 0) before loading"
            )
        if values.min() < 0:
            bad = np.unravel_index(np.argmin(values), values.shape)
            raise ValueError(
                f"importance field must be non-negative; cell {tuple(int(v) for v in bad)} is "
                f"{values[bad]:.6g}"
            )
        if not (np.isfinite(self.resolution_m) and self.resolution_m > 0):
            raise ValueError(f"resolution_m must be a positive number, got {self.resolution_m!r}")
        values.setflags(write=False)
        object.__setattr__(self, "values", values)
        object.__setattr__(self, "resolution_m", float(self.resolution_m))
        object.__setattr__(self, "moments", ColumnMoments.of(values))

    @property
    def shape(self) -> tuple[int, int]:
        return self.values.shape  # type: ignore[return-value]

    @property
    def size_m(self) -> tuple[float, float]:
        """World extent (x, y) in metres."""
        return (self.shape[0] * self.resolution_m, self.shape[1] * self.resolution_m)

    @property
    def total_mass(self) -> float:
        return float(self.moments.prefix[:, -1, 0].sum())

    def cell_centres_m(self) -> tuple[np.ndarray, np.ndarray]:
        """Cell-centre coordinates along x (W,) and y (H,) in metres."""
        r = self.resolution_m
        return (
            (np.arange(self.shape[0]) + 0.5) * r,
            (np.arange(self.shape[1]) + 0.5) * r,
        )

    def check_positions(self, positions_m: np.ndarray, what: str = "positions") -> np.ndarray:
        """``positions_m`` as (N, 2) float64; raises if any is non-finite or outside the world."""
        p = np.asarray(positions_m, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 2 or p.shape[0] < 1:
            raise ValueError(f"{what} must have shape (N, 2) with N >= 1, got {p.shape}")
        finite = np.isfinite(p).all(axis=1)
        if not finite.all():
            k = int(np.argmin(finite))
            raise ValueError(f"{what}[{k}] = {p[k].tolist()} is not finite")
        sx, sy = self.size_m
        inside = (p[:, 0] >= 0) & (p[:, 0] <= sx) & (p[:, 1] >= 0) & (p[:, 1] <= sy)
        if not inside.all():
            k = int(np.argmin(inside))
            raise ValueError(
                f"{what}[{k}] = {p[k].tolist()} is outside the world [0, {sx:g}] x [0, {sy:g}] m"
            )
        return p
