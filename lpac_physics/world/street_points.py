"""Traffic-light-like feature locations: a documented generator of clustered points.

The paper's real-world worlds put a feature at every traffic signal of a 1024 m square of 50
US cities (OpenStreetMap). That data cannot be fetched from a package registry, so this module
makes stand-ins with the structure the paper names: signals sit at street intersections, on a
grid of blocks, densest downtown and thinning out with distance from it.

A city of ``count`` signals in a ``size_m`` square:

1. a street grid: block sides ``a, b ~ U[block_m]``, each at most ``size_m / sqrt(2 count)``
   (so that the square holds about twice ``count`` intersections: a city with many signals has
   a dense grid), turned by ``theta ~ U[0, pi/2)`` about a random origin; its intersections
   ``o + i a u + j b v`` (u, v the grid's unit axes) inside the square are the candidate sites
   (both sides shrunk by 20 % until there are at least ``count``);
2. downtown: a centre ``c ~ U[0.2, 0.8]^2 x size_m`` and a radius
   ``r ~ U[downtown_fraction] x size_m``; intersection k is weighted ``exp(-|x_k - c|^2 / 2r^2)``;
3. ``count`` distinct intersections drawn without replacement with probability proportional to
   their weight, each moved by ``N(0, jitter_m^2)`` per axis (signals stand at a corner, not
   the centre line) and clipped into the square.

Every draw comes from the ``rng`` passed in, so a seed gives the same city.
"""

from __future__ import annotations

import numpy as np

BLOCK_M = (70.0, 140.0)  # m; block sides (US grids: Portland 61 m, Manhattan 80 x 274 m)
DOWNTOWN_FRACTION = (0.12, 0.3)  # radius of the dense centre, as a fraction of the side
JITTER_M = 6.0  # m; a signal's offset from the intersection's centre, per axis


def street_grid_points(
    rng: np.random.Generator,
    count: int,
    size_m: float,
    block_m: tuple[float, float] = BLOCK_M,
    downtown_fraction: tuple[float, float] = DOWNTOWN_FRACTION,
    jitter_m: float = JITTER_M,
) -> np.ndarray:
    """(count, 2) signal positions in metres inside ``[0, size_m]^2`` (module docstring).

    Raises ValueError if a parameter is out of range.
    """
    if count < 1:
        raise ValueError(f"count = {count}: need at least one point")
    if not size_m > 0:
        raise ValueError(f"size_m = {size_m}: must be > 0")
    if not 0 < block_m[0] <= block_m[1]:
        raise ValueError(f"block_m = {block_m}: need 0 < low <= high")
    if not 0 < downtown_fraction[0] <= downtown_fraction[1]:
        raise ValueError(f"downtown_fraction = {downtown_fraction}: need 0 < low <= high")
    if jitter_m < 0:
        raise ValueError(f"jitter_m = {jitter_m}: must be >= 0")
    a, b = np.minimum(rng.uniform(*block_m, size=2), size_m / np.sqrt(2.0 * count))
    theta = rng.uniform(0.0, np.pi / 2)
    u = np.array([np.cos(theta), np.sin(theta)])
    v = np.array([-np.sin(theta), np.cos(theta)])
    origin = rng.uniform(0.0, size_m, size=2)
    while len(sites := _intersections(origin, a * u, b * v, size_m)) < count:
        a, b = 0.8 * a, 0.8 * b
    centre = rng.uniform(0.2, 0.8, size=2) * size_m
    radius = rng.uniform(*downtown_fraction) * size_m
    weight = np.exp(-((sites - centre) ** 2).sum(axis=1) / (2.0 * radius**2))
    weight = np.maximum(weight, 1e-12)  # every intersection stays possible
    chosen = rng.choice(len(sites), size=count, replace=False, p=weight / weight.sum())
    points = sites[chosen] + rng.normal(0.0, jitter_m, size=(count, 2))
    return np.clip(points, 0.0, size_m)


def _intersections(origin: np.ndarray, step_u: np.ndarray, step_v: np.ndarray,
                   size_m: float) -> np.ndarray:  # fmt: skip
    """The grid points ``origin + i step_u + j step_v`` inside ``[0, size_m]^2``."""
    reach = int(np.ceil(np.sqrt(2.0) * size_m / min(np.hypot(*step_u), np.hypot(*step_v)))) + 1
    i, j = np.meshgrid(np.arange(-reach, reach + 1), np.arange(-reach, reach + 1), indexing="ij")
    sites = origin + i.reshape(-1, 1) * step_u + j.reshape(-1, 1) * step_v
    return sites[((sites >= 0.0) & (sites <= size_m)).all(axis=1)]
