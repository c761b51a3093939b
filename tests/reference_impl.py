"""Plain dense NumPy reference implementations that the Numba kernels must equal.

Everything here works cell by cell on full (W, H) grids, in metres, with no cleverness: it is
meant to be obviously correct, not fast. Conventions (as in the package): ``values[i, j]`` covers
x in [i, i+1) * res and y in [j, j+1) * res; a cell is represented by its centre
((i + 0.5) * res, (j + 0.5) * res).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import ndtr

# Same threshold as ``lpac_physics.coverage.voronoi.ZERO_MASS`` (restated, not imported, so that the
# reference does not silently follow a change in the library).
ZERO_MASS = 1e-10

# Columns per chunk in the dense owner computation: bounds memory to N x CHUNK x H floats.
CHUNK = 64


def cell_centres(shape: tuple[int, int], res: float) -> tuple[np.ndarray, np.ndarray]:
    """Cell-centre coordinates along x (W,) and y (H,) in metres."""
    return (np.arange(shape[0]) + 0.5) * res, (np.arange(shape[1]) + 0.5) * res


def owner_map(
    shape: tuple[int, int], res: float, positions: np.ndarray, ties: str = "index"
) -> np.ndarray:
    """(W, H) int64: for every cell centre the index of the nearest robot (squared distance).

    ``ties="index"``: exact ties go to the lowest index (plain argmin).
    ``ties="documented"``: exact ties go to the robot with the larger y, then the lower index (the
    rule ``voronoi_cells`` documents).
    """
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
    if ties == "index":
        order = np.arange(len(p))
    elif ties == "documented":
        order = np.lexsort((np.arange(len(p)), -p[:, 1]))  # larger y first, then lower index
    else:
        raise ValueError(ties)
    q = p[order]
    xs, ys = cell_centres(shape, res)
    out = np.empty(shape, dtype=np.int64)
    dy2 = (ys[None, :] - q[:, 1:2]) ** 2  # (N, H)
    for c0 in range(0, shape[0], CHUNK):
        c1 = min(shape[0], c0 + CHUNK)
        dx2 = (xs[None, c0:c1] - q[:, 0:1]) ** 2  # (N, C)
        d2 = dx2[:, :, None] + dy2[:, None, :]  # (N, C, H)
        out[c0:c1] = order[np.argmin(d2, axis=0)]
    return out


@dataclass
class Moments:
    """Dense per-robot quantities with the meaning of ``VoronoiCells``' attributes."""

    mass: np.ndarray
    centroid_m: np.ndarray
    area_m2: np.ndarray
    geometric_centroid_m: np.ndarray
    cost: np.ndarray
    inertia: np.ndarray


def moments_of_cells(
    values: np.ndarray,
    res: float,
    positions: np.ndarray,
    cells: list[np.ndarray],
    weights: list[np.ndarray],
) -> Moments:
    """Moments of robot k's cell ``cells[k]`` ((W, H) bool, the whole cell) with the weighted
    moments over ``cells[k] & weights[k]``.

    mass = sum Phi; centroid = sum Phi c / mass, or the geometric centroid if mass <= ZERO_MASS;
    area = #cells * res^2; geometric centroid = mean of the cell centres (the site if the cell is
    empty); cost = sum Phi |c - p|^2 * res^2; inertia = sum Phi |c - centroid|^2 * res^2.
    """
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
    n = len(p)
    xs, ys = cell_centres(values.shape, res)
    cx = np.broadcast_to(xs[:, None], values.shape)
    cy = np.broadcast_to(ys[None, :], values.shape)
    out = Moments(
        mass=np.zeros(n),
        centroid_m=np.zeros((n, 2)),
        area_m2=np.zeros(n),
        geometric_centroid_m=np.zeros((n, 2)),
        cost=np.zeros(n),
        inertia=np.zeros(n),
    )
    for k in range(n):
        cell = cells[k]
        used = cell & weights[k]
        phi = values[used]
        x, y = cx[used], cy[used]
        count = int(cell.sum())
        out.area_m2[k] = count * res * res
        if count > 0:
            geo = np.array([cx[cell].mean(), cy[cell].mean()])
        else:
            geo = p[k].copy()
        out.geometric_centroid_m[k] = geo
        mass = phi.sum()
        out.mass[k] = mass
        if mass > ZERO_MASS:
            centroid = np.array([(phi * x).sum() / mass, (phi * y).sum() / mass])
        else:
            centroid = geo
        out.centroid_m[k] = centroid
        out.cost[k] = (phi * ((x - p[k, 0]) ** 2 + (y - p[k, 1]) ** 2)).sum() * res * res
        out.inertia[k] = (phi * ((x - centroid[0]) ** 2 + (y - centroid[1]) ** 2)).sum() * res * res
    return out


def dense_moments(
    values: np.ndarray,
    res: float,
    positions: np.ndarray,
    mask: np.ndarray | None = None,
    ties: str = "index",
) -> Moments:
    """Voronoi moments of every robot over the whole field, or weighted by ``mask`` ((W, H) bool:
    mass, centroid, cost and inertia over the masked cells; area and geometric centroid of the
    whole cell)."""
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
    owner = owner_map(values.shape, res, p, ties=ties)
    weight = np.ones(values.shape, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
    cells = [owner == k for k in range(len(p))]
    return moments_of_cells(values, res, p, cells, [weight] * len(p))


def window_cells(shape: tuple[int, int], res: float, position: np.ndarray, window_m: float):
    """(W, H) bool: the local window [round(p/res) - w/2, round(p/res) + w/2) in x and y, clipped
    to the grid; w = round(window_m / res) cells, round(p/res) with halves up."""
    half = round(window_m / res) // 2
    c = np.floor(np.asarray(position, dtype=np.float64) / res + 0.5).astype(np.int64)
    i = np.arange(shape[0])
    j = np.arange(shape[1])
    in_x = (i >= c[0] - half) & (i < c[0] + half)
    in_y = (j >= c[1] - half) & (j < c[1] + half)
    return in_x[:, None] & in_y[None, :]


def dense_local_moments(
    values: np.ndarray,
    res: float,
    positions: np.ndarray,
    neighbours: list[np.ndarray],
    observed_masks: np.ndarray,
    window_m: float,
) -> Moments:
    """Each robot's own cell among itself and its neighbours: cell centre c belongs to robot k if
    |c - p_k|^2 <= |c - p_j|^2 for every neighbour j (ties shared), restricted to k's local window
    and weighted by ``observed_masks[k]``."""
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
    xs, ys = cell_centres(values.shape, res)
    cells = []
    for k in range(len(p)):
        dk = (xs[:, None] - p[k, 0]) ** 2 + (ys[None, :] - p[k, 1]) ** 2
        cell = window_cells(values.shape, res, p[k], window_m)
        for j in neighbours[k]:
            dj = (xs[:, None] - p[j, 0]) ** 2 + (ys[None, :] - p[j, 1]) ** 2
            cell &= dk <= dj
        cells.append(cell)
    return moments_of_cells(values, res, p, cells, list(np.asarray(observed_masks, dtype=bool)))


def rasterize_reference(
    means: np.ndarray,
    sigmas: np.ndarray,
    scales: np.ndarray,
    shape: tuple[int, int],
    res: float,
    truncation: float,
    normalize: bool = True,
) -> np.ndarray:
    """sum_k scale_k * (outer product of the 1-D normal CDF differences over the cell edges),
    counted where the cell midpoint is within truncation * sigma_k of the mean; then / max."""
    means = np.asarray(means, dtype=np.float64).reshape(-1, 2)
    out = np.zeros(shape, dtype=np.float64)
    x_edges = np.arange(shape[0] + 1) * res
    y_edges = np.arange(shape[1] + 1) * res
    xm, ym = cell_centres(shape, res)
    for (mx, my), sigma, scale in zip(means, sigmas, scales, strict=True):
        ex = scale * np.diff(ndtr((x_edges - mx) / sigma))
        ey = np.diff(ndtr((y_edges - my) / sigma))
        reach = truncation * sigma
        inside = (xm[:, None] - mx) ** 2 + (ym[None, :] - my) ** 2 <= reach * reach
        out += np.where(inside, np.outer(ex, ey), 0.0)
    if normalize and out.max() > 0:
        out /= out.max()
    return out


def dense_square_footprint(
    shape: tuple[int, int], res: float, positions: np.ndarray, side_m: float
) -> np.ndarray:
    """(N, W, H) bool: robot k's square field of view, cells [c - s//2, c - s//2 + s) in x and y
    with c = round(p / res) (halves up) and s = round(side / res), clipped to the grid."""
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
    s = round(side_m / res)
    i = np.arange(shape[0])
    j = np.arange(shape[1])
    out = np.zeros((len(p), *shape), dtype=bool)
    for k in range(len(p)):
        c = np.floor(p[k] / res + 0.5).astype(np.int64)
        lo = c - s // 2
        in_x = (i >= lo[0]) & (i < lo[0] + s)
        in_y = (j >= lo[1]) & (j < lo[1] + s)
        out[k] = in_x[:, None] & in_y[None, :]
    return out


def dense_intervals(
    count: int,
    shape: tuple[int, int],
    masks: np.ndarray,
    cols: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """(count, W, H) bool: rows [lo, hi) of column cols of mask masks, one entry at a time, with
    everything outside the grid dropped."""
    if out is None:
        out = np.zeros((count, *shape), dtype=bool)
    for m, c, a, b in zip(masks, cols, lo, hi, strict=True):
        if 0 <= c < shape[0]:
            a = min(max(int(a), 0), shape[1])
            b = min(max(int(b), 0), shape[1])
            out[m, c, a:b] = True
    return out


def rectangle_intervals(
    rng: np.random.Generator, count: int, shape: tuple[int, int], per_mask: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Random axis-aligned rectangles (some reaching past the grid) as per-column intervals."""
    masks, cols, lo, hi = [], [], [], []
    w, h = shape
    for m in range(count):
        for _ in range(per_mask):
            x0 = int(rng.integers(-w // 4, w))
            y0 = int(rng.integers(-h // 4, h))
            dx = int(rng.integers(1, max(2, w // 3)))
            dy = int(rng.integers(1, max(2, h // 3)))
            for c in range(x0, x0 + dx):
                masks.append(m)
                cols.append(c)
                lo.append(y0)
                hi.append(y0 + dy)
    return (np.array(masks, dtype=np.int64), np.array(cols, dtype=np.int64),
            np.array(lo, dtype=np.int64), np.array(hi, dtype=np.int64))  # fmt: skip
