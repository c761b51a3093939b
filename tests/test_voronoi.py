"""Voronoi cells, masked and local cells and the coverage cost against dense NumPy references.

Tolerances (chosen, not guessed): the kernels sum column prefix sums and expand
|c - p|^2 = dx^2 + (y^2 - 2 p y + p^2), the reference sums cell by cell, so they differ by
rounding only. On these grids (side <= 100 cells, values <= 1) the observed differences are below
1e-15 relative to the field's total mass / cost; we allow ``REL = 1e-10`` of the relevant total
(mass, cost, world side) as an absolute tolerance, which any real error (one cell mis-assigned
moves mass by >= min(Phi) ~ 1e-4 of the total here) exceeds by orders of magnitude. Areas are
integer cell counts times res^2 (res a power of two), so they must match exactly.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from golden import REFERENCE_SEED0
from reference_impl import (
    Moments,
    dense_intervals,
    dense_local_moments,
    dense_moments,
    rectangle_intervals,
)

from lpac_physics.comm.graph import disk_graph
from lpac_physics.coverage.voronoi import coverage_cost, local_voronoi_cells, voronoi_cells
from lpac_physics.sensing.masks import RunMasks
from lpac_physics.world.field import ImportanceField

REL = 1e-10
INSTANCE = REFERENCE_SEED0

SHAPES = [(64, 48), (100, 100)]
RESOLUTIONS = [1.0, 0.5]
ROBOTS = [1, 2, 5, 32]


def seed_of(shape, res, n) -> int:
    return shape[0] * 1_000_003 + shape[1] * 1009 + int(res * 16) * 97 + n


def random_field(rng: np.random.Generator, shape: tuple[int, int], kind: str) -> np.ndarray:
    if kind == "uniform":
        return rng.random(shape)
    if kind == "sparse":  # mostly exact zeros: exercises zero-mass cells and the fallback
        return rng.random(shape) * (rng.random(shape) < 0.02)
    if kind == "smooth":  # a couple of bumps, values spanning many orders of magnitude
        x = np.arange(shape[0])[:, None]
        y = np.arange(shape[1])[None, :]
        out = np.zeros(shape)
        for _ in range(3):
            cx, cy = rng.uniform(0, shape[0]), rng.uniform(0, shape[1])
            s = rng.uniform(2, 10)
            out += np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / (2 * s * s))
        return out
    raise ValueError(kind)


def random_positions(rng: np.random.Generator, n: int, shape, res: float) -> np.ndarray:
    return rng.uniform((0.0, 0.0), (shape[0] * res, shape[1] * res), size=(n, 2))


def assert_cells_match(got, ref: Moments, values: np.ndarray, res: float, exact_area=True) -> None:
    """Compare a VoronoiCells with a dense Moments using the module-level tolerances."""
    mass_tol = REL * max(values.sum(), 1.0)
    side = max(values.shape) * res
    cost_tol = REL * max(values.sum() * side**2 * res**2, 1.0)
    for name in ("mass", "centroid_m", "area_m2", "geometric_centroid_m", "cost", "inertia"):
        g = getattr(got, name)
        assert g.shape == getattr(ref, name).shape, name
        assert np.all(np.isfinite(g)), f"{name} has non-finite entries: {g}"
    if exact_area:
        np.testing.assert_array_equal(got.area_m2, ref.area_m2)
    else:
        np.testing.assert_allclose(got.area_m2, ref.area_m2, rtol=0, atol=1e-9)
    np.testing.assert_allclose(got.mass, ref.mass, rtol=0, atol=mass_tol)
    np.testing.assert_allclose(got.geometric_centroid_m, ref.geometric_centroid_m, atol=REL * side)
    # centroid: M1 / mass; its absolute error grows like (error of M1) / mass, so scale with the
    # total over the cell's own mass (robots with tiny mass are compared loosely, as they must be).
    heavy = ref.mass > 1e-6
    np.testing.assert_allclose(
        got.centroid_m[heavy], ref.centroid_m[heavy], rtol=0, atol=1e-8 * side
    )
    light = ~heavy
    np.testing.assert_allclose(
        got.centroid_m[light & (ref.mass <= 1e-10)], ref.centroid_m[light & (ref.mass <= 1e-10)],
        rtol=0, atol=REL * side,
    )  # fmt: skip
    np.testing.assert_allclose(got.cost, ref.cost, rtol=0, atol=cost_tol)
    np.testing.assert_allclose(got.inertia, ref.inertia, rtol=0, atol=cost_tol)


# ----------------------------------------------------------------------------------------------
# whole field and masked, random worlds


@pytest.mark.parametrize("shape", SHAPES)
@pytest.mark.parametrize("res", RESOLUTIONS)
@pytest.mark.parametrize("n", ROBOTS)
def test_voronoi_cells_match_dense(shape, res, n):
    rng = np.random.default_rng(seed_of(shape, res, n))
    for trial, kind in enumerate(["uniform", "sparse", "smooth", "uniform", "sparse", "smooth"]):
        values = random_field(rng, shape, kind)
        field = ImportanceField(values, res)
        p = random_positions(rng, n, shape, res)
        got = voronoi_cells(field, p)
        ref = dense_moments(values, res, p)
        assert_cells_match(got, ref, values, res)
        assert got.area_m2.sum() == shape[0] * shape[1] * res * res, trial
        np.testing.assert_allclose(got.mass.sum(), values.sum(), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(
            coverage_cost(field, p), ref.cost.sum(), rtol=1e-12, atol=REL * ref.cost.sum()
        )


@pytest.mark.parametrize("shape", SHAPES)
@pytest.mark.parametrize("res", RESOLUTIONS)
@pytest.mark.parametrize("n", ROBOTS)
def test_masked_voronoi_cells_match_dense(shape, res, n):
    rng = np.random.default_rng(1 + seed_of(shape, res, n))
    for trial in range(6):
        values = random_field(rng, shape, ["uniform", "sparse", "smooth"][trial % 3])
        field = ImportanceField(values, res)
        p = random_positions(rng, n, shape, res)
        count = 3
        masks = RunMasks(count, shape)
        intervals = rectangle_intervals(rng, count, shape, per_mask=int(rng.integers(0, 8)))
        masks.add_intervals(*intervals)
        dense = dense_intervals(count, shape, *intervals)
        for index in range(count):
            got = voronoi_cells(field, p, masks, mask_index=index)
            ref = dense_moments(values, res, p, mask=dense[index])
            assert_cells_match(got, ref, values, res)
            # the area moments are those of the whole cell, whatever the mask
            np.testing.assert_array_equal(got.area_m2, voronoi_cells(field, p).area_m2)
            # every masked cell is counted once
            np.testing.assert_allclose(got.mass.sum(), values[dense[index]].sum(), atol=1e-9)


def test_full_mask_equals_unmasked():
    rng = np.random.default_rng(7)
    shape, res = (37, 53), 0.5
    values = rng.random(shape)
    field = ImportanceField(values, res)
    mask = RunMasks(1, shape)
    mask.add_intervals(np.zeros(shape[0]), np.arange(shape[0]), np.zeros(shape[0]),
                       np.full(shape[0], shape[1]))  # fmt: skip
    p = random_positions(rng, 9, shape, res)
    a, b = voronoi_cells(field, p), voronoi_cells(field, p, mask)
    for name in ("mass", "centroid_m", "area_m2", "geometric_centroid_m", "cost", "inertia"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=1e-13, atol=1e-12)


def test_empty_mask_gives_zero_mass_and_geometric_centroids():
    rng = np.random.default_rng(8)
    shape, res = (30, 20), 1.0
    values = rng.random(shape)
    field = ImportanceField(values, res)
    p = random_positions(rng, 4, shape, res)
    got = voronoi_cells(field, p, RunMasks(1, shape))
    np.testing.assert_array_equal(got.mass, 0.0)
    np.testing.assert_array_equal(got.cost, 0.0)
    np.testing.assert_array_equal(got.inertia, 0.0)
    np.testing.assert_array_equal(got.centroid_m, got.geometric_centroid_m)
    ref = dense_moments(values, res, p)
    np.testing.assert_allclose(got.geometric_centroid_m, ref.geometric_centroid_m, atol=1e-12)


# ----------------------------------------------------------------------------------------------
# ties: robots on the half-cell lattice, duplicates included


@pytest.mark.parametrize("res", [1.0, 0.5, 2.0])
@pytest.mark.parametrize("shape", [(16, 12), (15, 15), (9, 20)])
def test_lattice_positions_with_ties(res, shape):
    rng = np.random.default_rng(int(res * 8) + 100 * shape[0] + shape[1])
    for trial in range(30):
        n = int(rng.integers(1, 9))
        # positions k/2 cells: cell centres are then often exactly equidistant from two robots
        half_cells = rng.integers(0, 2 * np.array(shape) + 1, size=(n, 2))
        if n > 1 and trial % 3 == 0:
            half_cells[-1] = half_cells[0]  # a duplicate robot
        p = half_cells * 0.5 * res
        values = rng.random(shape) if trial % 2 else np.ones(shape)
        field = ImportanceField(values, res)
        got = voronoi_cells(field, p)
        # tie-invariant: totals, and every cell counted exactly once
        ref = dense_moments(values, res, p, ties="index")
        assert got.area_m2.sum() == shape[0] * shape[1] * res * res
        np.testing.assert_allclose(got.mass.sum(), values.sum(), rtol=1e-12)
        np.testing.assert_allclose(got.cost.sum(), ref.cost.sum(), rtol=1e-12)
        # per robot, with the documented rule (larger y, then lower index); all arithmetic on
        # this lattice is exact, so the partitions must be identical
        doc = dense_moments(values, res, p, ties="documented")
        assert_cells_match(got, doc, values, res)


def test_robot_on_cell_centre_grid_symmetric_ties():
    """Four robots at the corners of a square centred on a cell centre: the centre cell and the
    cells on the two mid lines are ties."""
    shape, res = (11, 11), 1.0
    values = np.ones(shape)
    field = ImportanceField(values, res)
    p = np.array([[3.5, 3.5], [7.5, 3.5], [3.5, 7.5], [7.5, 7.5]])
    got = voronoi_cells(field, p)
    doc = dense_moments(values, res, p, ties="documented")
    np.testing.assert_array_equal(got.area_m2, doc.area_m2)
    assert got.area_m2.sum() == 121
    # larger y wins the middle row, lower index wins the middle column: robot 2 gets 6 x 6
    # tie column x = 5.5 (same y): lower index; tie row y = 5.5: larger y; centre cell: robot 2
    np.testing.assert_array_equal(got.area_m2, [30.0, 25.0, 36.0, 30.0])


# ----------------------------------------------------------------------------------------------
# analytic cases


def uniform_cost_closed_form(w: int, h: int, res: float, px: float, py: float) -> float:
    """sum over cells of |c - p|^2 * res^2 for Phi = 1, p in cells: sum_i (i + 1/2 - px)^2 =
    w (w^2 - 1) / 12 + w (w/2 - px)^2, and the same in y."""
    sx = w * (w * w - 1) / 12 + w * (w / 2 - px) ** 2
    sy = h * (h * h - 1) / 12 + h * (h / 2 - py) ** 2
    return (h * sx + w * sy) * res**4


@pytest.mark.parametrize("shape", [(64, 48), (101, 33), (1, 1), (1, 7)])
@pytest.mark.parametrize("res", [1.0, 0.5, 0.25])
def test_uniform_one_robot_closed_form(shape, res):
    w, h = shape
    field = ImportanceField(np.full(shape, 3.0), res)
    centre = np.array([[w * res / 2, h * res / 2]])
    got = voronoi_cells(field, centre)
    np.testing.assert_allclose(got.centroid_m, centre, rtol=0, atol=1e-12)
    np.testing.assert_allclose(got.geometric_centroid_m, centre, rtol=0, atol=1e-12)
    assert got.mass[0] == pytest.approx(3.0 * w * h, rel=1e-14)
    assert got.area_m2[0] == w * h * res * res
    expect = 3.0 * uniform_cost_closed_form(w, h, res, w / 2, h / 2)
    assert got.cost[0] == pytest.approx(expect, rel=1e-12, abs=1e-12)
    # about the centroid the inertia is the same number
    assert got.inertia[0] == pytest.approx(expect, rel=1e-12, abs=1e-12)
    # off centre: cost grows by mass * offset^2 (parallel axes), inertia does not change
    off = np.array([[0.3 * w * res, 0.9 * h * res]])
    moved = voronoi_cells(field, off)
    expect_off = 3.0 * uniform_cost_closed_form(w, h, res, 0.3 * w, 0.9 * h)
    assert moved.cost[0] == pytest.approx(expect_off, rel=1e-12, abs=1e-12)
    assert moved.inertia[0] == pytest.approx(expect, rel=1e-10, abs=1e-10)
    assert coverage_cost(field, off) == pytest.approx(expect_off, rel=1e-12, abs=1e-12)


def test_two_robots_mirrored_about_centre_line():
    rng = np.random.default_rng(11)
    for shape, res in [((64, 48), 1.0), ((100, 100), 0.5), ((20, 31), 2.0)]:
        w = shape[0] * res
        base = rng.random(shape)
        values = base + base[::-1, :]  # symmetric about x = w / 2
        field = ImportanceField(values, res)
        for _ in range(10):
            a = rng.uniform(0, w / 2 - 1e-3)
            b = rng.uniform(0, shape[1] * res)
            p = np.array([[a, b], [w - a, b]])
            got = voronoi_cells(field, p)
            # the cell of robot 1 is the mirror image of robot 0's (W even: no tie column)
            assert got.area_m2[0] == got.area_m2[1] == shape[0] * shape[1] * res * res / 2
            tol = REL * values.sum() * (w**2) * res**2
            np.testing.assert_allclose(got.mass[0], got.mass[1], rtol=1e-12)
            np.testing.assert_allclose(got.centroid_m[1, 0], w - got.centroid_m[0, 0], atol=1e-9)
            np.testing.assert_allclose(got.centroid_m[1, 1], got.centroid_m[0, 1], atol=1e-9)
            np.testing.assert_allclose(got.cost[0], got.cost[1], rtol=0, atol=tol)
            np.testing.assert_allclose(got.inertia[0], got.inertia[1], rtol=0, atol=tol)


def test_four_robots_symmetric_layout():
    rng = np.random.default_rng(12)
    shape, res = (40, 24), 0.5
    w, h = shape[0] * res, shape[1] * res
    base = rng.random(shape)
    values = base + base[::-1] + base[:, ::-1] + base[::-1, ::-1]
    field = ImportanceField(values, res)
    for _ in range(20):
        a, b = rng.uniform(0.1, w / 2 - 0.1), rng.uniform(0.1, h / 2 - 0.1)
        p = np.array([[a, b], [w - a, b], [a, h - b], [w - a, h - b]])
        got = voronoi_cells(field, p)
        np.testing.assert_array_equal(got.area_m2, w * h / 4)
        np.testing.assert_allclose(got.mass, values.sum() / 4, rtol=1e-12)
        c = got.centroid_m
        np.testing.assert_allclose(c[1], [w - c[0, 0], c[0, 1]], atol=1e-9)
        np.testing.assert_allclose(c[2], [c[0, 0], h - c[0, 1]], atol=1e-9)
        np.testing.assert_allclose(c[3], [w - c[0, 0], h - c[0, 1]], atol=1e-9)
        np.testing.assert_allclose(got.cost, got.cost[0], rtol=1e-10)
        np.testing.assert_allclose(got.inertia, got.inertia[0], rtol=1e-10)
        assert_cells_match(got, dense_moments(values, res, p), values, res)


@pytest.mark.parametrize("res", [1.0, 0.5])
def test_all_zero_field(res):
    rng = np.random.default_rng(13)
    shape = (50, 30)
    values = np.zeros(shape)
    field = ImportanceField(values, res)
    p = random_positions(rng, 6, shape, res)
    got = voronoi_cells(field, p)
    np.testing.assert_array_equal(got.mass, 0.0)
    np.testing.assert_array_equal(got.cost, 0.0)
    np.testing.assert_array_equal(got.inertia, 0.0)
    np.testing.assert_array_equal(got.centroid_m, got.geometric_centroid_m)
    assert np.all(np.isfinite(got.centroid_m))
    assert_cells_match(got, dense_moments(values, res, p), values, res)
    assert coverage_cost(field, p) == 0.0


def test_identical_positions_no_nan():
    rng = np.random.default_rng(14)
    shape, res = (30, 40), 0.5
    values = rng.random(shape)
    field = ImportanceField(values, res)
    for p in (
        np.array([[7.3, 4.1]] * 5),
        np.array([[7.3, 4.1], [1.0, 1.0], [7.3, 4.1], [7.3, 4.1]]),
        np.array([[0.0, 0.0]] * 3),
        np.array([[15.0, 20.0]] * 2),
    ):
        got = voronoi_cells(field, p)
        for name in ("mass", "centroid_m", "area_m2", "geometric_centroid_m", "cost", "inertia"):
            assert np.all(np.isfinite(getattr(got, name))), name
        assert got.area_m2.sum() == shape[0] * shape[1] * res * res
        np.testing.assert_allclose(got.mass.sum(), values.sum(), rtol=1e-12)
        # documented: the lower index owns the shared cell; the others are empty and sit at
        # their own position
        doc = dense_moments(values, res, p, ties="documented")
        assert_cells_match(got, doc, values, res)
        empty = got.area_m2 == 0
        np.testing.assert_array_equal(got.centroid_m[empty], p[empty])
        np.testing.assert_array_equal(got.geometric_centroid_m[empty], p[empty])


def test_single_robot_owns_everything():
    rng = np.random.default_rng(15)
    for shape, res in [((64, 48), 1.0), ((100, 100), 0.5)]:
        values = rng.random(shape)
        field = ImportanceField(values, res)
        for _ in range(10):
            p = random_positions(rng, 1, shape, res)
            got = voronoi_cells(field, p)
            assert got.area_m2[0] == shape[0] * shape[1] * res * res
            np.testing.assert_allclose(got.mass[0], values.sum(), rtol=1e-12)
            assert_cells_match(got, dense_moments(values, res, p), values, res)


def test_positions_on_the_world_boundary_accepted():
    rng = np.random.default_rng(16)
    shape, res = (64, 48), 0.5
    w, h = shape[0] * res, shape[1] * res
    values = rng.random(shape)
    field = ImportanceField(values, res)
    p = np.array([[0.0, 0.0], [w, 0.0], [0.0, h], [w, h], [0.0, 7.3], [w, 11.1], [5.5, h]])
    for sel in ([0], [3], [1, 2], list(range(len(p)))):
        got = voronoi_cells(field, p[sel])
        assert_cells_match(got, dense_moments(values, res, p[sel]), values, res)
        assert got.area_m2.sum() == w * h


@pytest.mark.parametrize(
    ("bad", "message"),
    [
        (
            [[-0.01, 3.0]],
            r"positions\[0\] = \[-0.01, 3.0\] is outside the world \[0, 32\] x \[0, 24\]",
        ),
        ([[1.0, 1.0], [32.0001, 3.0]], r"positions\[1\] .* is outside the world"),
        ([[1.0, 24.5]], r"outside the world"),
        ([[1.0, 1.0], [np.nan, 3.0]], r"positions\[1\] = \[nan, 3.0\] is not finite"),
        ([[np.inf, 3.0]], r"positions\[0\] .* is not finite"),
        ([1.0, 2.0], r"positions must have shape \(N, 2\) with N >= 1, got \(2,\)"),
        (np.zeros((0, 2)), r"shape \(N, 2\) with N >= 1, got \(0, 2\)"),
        (np.zeros((3, 3)), r"got \(3, 3\)"),
    ],
)
def test_bad_positions_raise(bad, message):
    field = ImportanceField(np.ones((64, 48)), 0.5)
    with pytest.raises(ValueError, match=message):
        voronoi_cells(field, np.array(bad, dtype=float))
    with pytest.raises(ValueError, match=message):
        coverage_cost(field, np.array(bad, dtype=float))


def test_mask_shape_mismatch_raises():
    field = ImportanceField(np.ones((10, 8)))
    with pytest.raises(ValueError, match=r"mask shape \(8, 10\) != field shape \(10, 8\)"):
        voronoi_cells(field, [[1.0, 1.0]], RunMasks(1, (8, 10)))


def test_nearly_equal_y_far_apart_in_x():
    """Two robots whose y differ by one rounding error (0.1 * 3 vs 0.3) and are far apart in x:
    the envelope breakpoint in a column is ~1e22 cells away, which must clip to the grid, not
    wrap around in an integer conversion."""
    shape, res = (1024, 8), 1.0
    values = np.ones(shape)
    field = ImportanceField(values, res)
    p = np.array([[10.0, 0.3], [1000.0, 0.1 * 3]])
    assert p[0, 1] != p[1, 1]
    got = voronoi_cells(field, p)
    ref = dense_moments(values, res, p)
    # robot 0 owns columns 0..504 (505 x 8 cells), robot 1 the rest
    np.testing.assert_array_equal(ref.area_m2, [505 * 8, 519 * 8])
    np.testing.assert_array_equal(got.area_m2, ref.area_m2)
    assert_cells_match(got, ref, values, res)


# ----------------------------------------------------------------------------------------------
# local cells (decentralised)


def neighbour_lists(p: np.ndarray, range_m: float) -> list[np.ndarray]:
    d2 = ((p[:, None, :] - p[None, :, :]) ** 2).sum(-1)
    n = len(p)
    return [np.array([j for j in range(n) if j != i and d2[i, j] <= range_m**2]) for i in range(n)]


@pytest.mark.parametrize("shape", SHAPES)
@pytest.mark.parametrize("res", RESOLUTIONS)
@pytest.mark.parametrize("n", ROBOTS)
def test_local_voronoi_cells_match_dense(shape, res, n):
    rng = np.random.default_rng(2 + seed_of(shape, res, n))
    for trial in range(5):
        values = random_field(rng, shape, ["uniform", "sparse", "smooth"][trial % 3])
        field = ImportanceField(values, res)
        p = random_positions(rng, n, shape, res)
        range_m = rng.uniform(0.1, 0.8) * max(shape) * res
        graph = disk_graph(p, range_m)
        nbrs = neighbour_lists(p, range_m)
        for i in range(n):
            np.testing.assert_array_equal(np.sort(graph.neighbours(i)), nbrs[i])
        window_m = [8, 16, 17, 32, 400][trial] * res
        masks = RunMasks(n, shape)
        intervals = rectangle_intervals(rng, n, shape, per_mask=int(rng.integers(0, 6)))
        masks.add_intervals(*intervals)
        dense = dense_intervals(n, shape, *intervals)
        if trial == 0:  # one trial fully observed
            dense[:] = True
            masks.add_intervals(
                np.repeat(np.arange(n), shape[0]), np.tile(np.arange(shape[0]), n),
                np.zeros(n * shape[0]), np.full(n * shape[0], shape[1]),
            )  # fmt: skip
        got = local_voronoi_cells(field, p, graph, masks, window_m)
        ref = dense_local_moments(values, res, p, nbrs, dense, window_m)
        assert_cells_match(got, ref, values, res)


def test_local_with_everyone_connected_and_huge_window_equals_global():
    """With a complete graph, a window covering the world and full masks, local cells are the
    global Voronoi cells (random positions: no ties)."""
    rng = np.random.default_rng(21)
    shape, res = (64, 48), 0.5
    values = rng.random(shape)
    field = ImportanceField(values, res)
    n = 12
    p = random_positions(rng, n, shape, res)
    graph = disk_graph(p, 1e6)
    masks = RunMasks(n, shape)
    masks.add_intervals(np.repeat(np.arange(n), shape[0]), np.tile(np.arange(shape[0]), n),
                        np.zeros(n * shape[0]), np.full(n * shape[0], shape[1]))  # fmt: skip
    loc = local_voronoi_cells(field, p, graph, masks, 4 * max(shape) * res)
    glob = voronoi_cells(field, p)
    for name in ("mass", "centroid_m", "area_m2", "geometric_centroid_m", "cost", "inertia"):
        np.testing.assert_allclose(getattr(loc, name), getattr(glob, name), rtol=1e-10, atol=1e-9)


def test_local_isolated_robot_sees_its_window():
    shape, res = (40, 40), 1.0
    values = np.ones(shape)
    field = ImportanceField(values, res)
    p = np.array([[20.2, 19.7], [2.0, 38.4]])  # far apart: no edge at range 5
    graph = disk_graph(p, 5.0)
    assert graph.num_edges == 0
    masks = RunMasks(2, shape)
    masks.add_intervals(np.repeat([0, 1], 40), np.tile(np.arange(40), 2), np.zeros(80),
                        np.full(80, 40))  # fmt: skip
    got = local_voronoi_cells(field, p, graph, masks, 10.0)
    # robot 0: round -> (20, 20), window [15, 25)^2; robot 1: round (2, 38): [0, 7) x [33, 40)
    np.testing.assert_array_equal(got.area_m2, [100.0, 49.0])
    np.testing.assert_allclose(got.geometric_centroid_m, [[20.0, 20.0], [3.5, 36.5]], atol=1e-12)


def test_local_ties_shared_as_documented():
    """A cell centre equidistant from k and a neighbour belongs to both local cells (the kernel's
    docstring: |c - p_k|^2 <= |c - p_j|^2 for every neighbour j), whichever way the pair lies."""
    shape, res = (8, 8), 1.0
    values = np.ones(shape)
    field = ImportanceField(values, res)
    full = np.ones((2, *shape), dtype=bool)
    masks = RunMasks(2, shape)
    masks.add_intervals(np.repeat([0, 1], 8), np.tile(np.arange(8), 2), np.zeros(16),
                        np.full(16, 8))  # fmt: skip
    for p in (
        np.array([[2.5, 4.5], [6.5, 4.5]]),  # same y: tie column x = 4.5
        np.array([[4.5, 2.5], [4.5, 6.5]]),  # same x: tie row y = 4.5
        np.array([[2.5, 2.5], [6.5, 6.5]]),  # diagonal: tie cells on the anti-diagonal
    ):
        graph = disk_graph(p, 100.0)
        ref = dense_local_moments(values, res, p, neighbour_lists(p, 100.0), full, 100.0)
        got = local_voronoi_cells(field, p, graph, masks, 100.0)
        np.testing.assert_array_equal(got.area_m2, ref.area_m2, err_msg=f"positions {p.tolist()}")
        assert_cells_match(got, ref, values, res)


def test_local_nearly_equal_y_far_apart_in_x():
    """As test_nearly_equal_y_far_apart_in_x, for the local cells (complete graph, whole world)."""
    shape, res = (1024, 8), 1.0
    values = np.ones(shape)
    field = ImportanceField(values, res)
    p = np.array([[10.0, 0.3], [1000.0, 0.1 * 3]])
    graph = disk_graph(p, 2000.0)
    masks = RunMasks(2, shape)
    masks.add_intervals(np.repeat([0, 1], shape[0]), np.tile(np.arange(shape[0]), 2),
                        np.zeros(2 * shape[0]), np.full(2 * shape[0], shape[1]))  # fmt: skip
    got = local_voronoi_cells(field, p, graph, masks, 4096.0)
    ref = dense_local_moments(values, res, p, neighbour_lists(p, 2000.0),
                              np.ones((2, *shape), dtype=bool), 4096.0)  # fmt: skip
    np.testing.assert_array_equal(ref.area_m2, [505 * 8, 519 * 8])
    np.testing.assert_array_equal(got.area_m2, ref.area_m2)


def test_local_argument_checks():
    field = ImportanceField(np.ones((10, 10)))
    p = np.array([[1.0, 1.0], [5.0, 5.0]])
    with pytest.raises(ValueError, match=r"need one mask per robot: 3 masks, 2 robots"):
        local_voronoi_cells(field, p, disk_graph(p, 3.0), RunMasks(3, (10, 10)), 4.0)
    with pytest.raises(ValueError, match=r"graph has 3 nodes for 2 robots"):
        local_voronoi_cells(field, p, disk_graph(np.zeros((3, 2)), 3.0), RunMasks(2, (10, 10)), 4.0)
    with pytest.raises(ValueError, match=r"positions\[1\] .* outside the world"):
        local_voronoi_cells(field, [[1.0, 1.0], [11.0, 1.0]], disk_graph(p, 3.0),
                            RunMasks(2, (10, 10)), 4.0)  # fmt: skip


# ----------------------------------------------------------------------------------------------
# golden data from the paper's reference implementation


def _golden():
    inst = json.loads((INSTANCE / "instance.json").read_text())
    world = np.load(INSTANCE / "world_map.npz")["world_map"].astype(np.float64)
    return inst, world


def test_golden_initial_cost():
    """J0 of the reference instance; the reference sums the same cells in float64 (observed
    agreement 3e-15 relative), so 1e-9 relative."""
    inst, world = _golden()
    field = ImportanceField(world, inst["resolution"])
    j0 = coverage_cost(field, np.array(inst["robots"]))
    assert j0 == pytest.approx(inst["J0"], rel=1e-9)


@pytest.mark.parametrize("controller", ["ClairvoyantCVT", "CentralizedCVT", "DecentralizedCVT"])
def test_golden_final_cost(controller):
    """Scoring final_pos_*.csv reproduces the curves' last values to ~1e-6 (README); 1e-6 rel."""
    inst, world = _golden()
    field = ImportanceField(world, inst["resolution"])
    final = np.loadtxt(INSTANCE / f"final_pos_{controller}.csv", delimiter=",").reshape(-1, 2)
    curve = np.loadtxt(INSTANCE / f"curve_{controller}.csv")
    assert coverage_cost(field, final) / inst["J0"] == pytest.approx(curve[-1], rel=1e-6)
