"""Voronoi cells on the grid, the coverage cost and the CVT controllers."""
