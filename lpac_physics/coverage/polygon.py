"""Exact (continuous) Voronoi cells as convex polygons, for the reference's empty-cell goal.

The coverage itself is computed on the grid (``coverage.voronoi``); this module is only needed
where the reference implementation uses the exact cell: a robot whose cell holds no importance
(mass below ``ZERO_MASS``) heads for the mean of its exact cell's vertices, the cell clipped to
a box (the world, or D-CVT's local window). The mean of the vertices is not the area centroid:
it is what the reference computes (``docs/ARCHITECTURE.md``, "Reference conventions").
"""

from __future__ import annotations

import numpy as np

# Vertices closer than this (relative to the box side) are one vertex: a clipping line through
# an existing vertex would otherwise count it twice.
_SAME_VERTEX = 1e-12


def box_polygon(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    """The box [x0, x1] x [y0, y1] as a counter-clockwise polygon, (4, 2)."""
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)


def clip_half_plane(polygon: np.ndarray, normal: np.ndarray, offset: float) -> np.ndarray:
    """The part of a convex polygon (M, 2) where ``x . normal <= offset`` (Sutherland-Hodgman
    for one edge); vertices in order, possibly (0, 2)."""
    if len(polygon) == 0:
        return polygon
    side = polygon @ normal - offset
    out: list[np.ndarray] = []
    for k in range(len(polygon)):
        a, b = polygon[k], polygon[(k + 1) % len(polygon)]
        sa, sb = side[k], side[(k + 1) % len(polygon)]
        if sa <= 0:
            out.append(a)
        if (sa < 0 < sb) or (sb < 0 < sa):
            out.append(a + (b - a) * (sa / (sa - sb)))
    return np.array(out, dtype=float).reshape(-1, 2)


def voronoi_polygon(site: np.ndarray, others: np.ndarray, box: np.ndarray) -> np.ndarray:
    """The exact Voronoi cell of ``site`` (2,) among ``others`` (K, 2), clipped to the convex
    polygon ``box``: the points at least as close to ``site`` as to every other site. Returns
    its vertices (M, 2) counter-clockwise, without repeats. Other sites at ``site`` itself
    impose nothing."""
    polygon = np.asarray(box, dtype=float)
    for other in np.asarray(others, dtype=float).reshape(-1, 2):
        direction = other - site
        if not direction.any():
            continue
        # |x - site|^2 <= |x - other|^2  <=>  x . (other - site) <= (|other|^2 - |site|^2) / 2
        polygon = clip_half_plane(polygon, direction, 0.5 * (other @ other - site @ site))
    return _without_repeats(polygon, float(np.ptp(np.asarray(box), axis=0).max()))


def _without_repeats(polygon: np.ndarray, scale: float) -> np.ndarray:
    if len(polygon) < 2:
        return polygon
    step = np.linalg.norm(polygon - np.roll(polygon, 1, axis=0), axis=1)
    keep = step > _SAME_VERTEX * max(scale, 1.0)
    return polygon[keep] if keep.any() else polygon[:1]


def vertex_mean(polygon: np.ndarray) -> np.ndarray:
    """The arithmetic mean of a polygon's vertices, (2,)."""
    return np.asarray(polygon, dtype=float).mean(axis=0)
