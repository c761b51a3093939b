"""RunMasks (run-length cell sets) and SensedMaps against dense boolean references.

Everything here is integer bookkeeping: every comparison is exact.
"""

from __future__ import annotations

import numpy as np
import pytest
from reference_impl import dense_intervals, dense_square_footprint

from lpac_physics.sensing.footprint import nearest_cell, square_footprints
from lpac_physics.sensing.masks import RunMasks
from lpac_physics.sensing.sensed import SensedMaps
from lpac_physics.world.field import ImportanceField


def check_invariants(rm: RunMasks) -> None:
    """Runs per column are sorted, non-empty, disjoint and non-touching, inside [0, H]."""
    m, w = rm.counts.shape
    assert rm.runs.shape[:2] == (m, w)
    assert np.all(rm.counts >= 0) and np.all(rm.counts <= rm.runs.shape[2])
    for k in range(m):
        for c in range(w):
            r = rm.runs[k, c, : rm.counts[k, c]].astype(np.int64)
            if len(r) == 0:
                continue
            assert np.all(r[:, 0] < r[:, 1]), (k, c, r)
            assert r[0, 0] >= 0 and r[-1, 1] <= rm.shape[1], (k, c, r)
            assert np.all(r[1:, 0] > r[:-1, 1]), (k, c, r)  # strictly apart: touching merges


def check_against(rm: RunMasks, ref: np.ndarray) -> None:
    check_invariants(rm)
    for k in range(rm.count):
        np.testing.assert_array_equal(rm.dense(k), ref[k], err_msg=f"mask {k}")
    np.testing.assert_array_equal(rm.cells, ref.reshape(rm.count, -1).sum(axis=1))
    np.testing.assert_array_equal(rm.fraction(), ref.reshape(rm.count, -1).mean(axis=1))


def random_intervals(rng, count, shape, n, existing=None):
    """n intervals: random columns (some outside the grid), random lengths (some empty or
    negative), some snapped to touch or nest inside what is already there."""
    w, h = shape
    masks = rng.integers(0, count, n)
    cols = rng.integers(-3, w + 3, n)
    lo = rng.integers(-6, h + 6, n)
    length = rng.integers(-3, max(4, h // 2), n)
    hi = lo + length
    if existing is not None:
        # snap some intervals to start or end exactly at an existing run boundary (touching), or
        # to lie strictly inside an existing run (nested)
        for e in np.flatnonzero(rng.random(n) < 0.4):
            m, c = masks[e], cols[e]
            if not (0 <= c < w):
                continue
            rows = np.flatnonzero(existing[m, c])
            if len(rows) == 0:
                continue
            r = rows[rng.integers(len(rows))]
            choice = rng.integers(3)
            if choice == 0:  # touch from above: starts where a run ends
                end = r
                while end < h and existing[m, c, end]:
                    end += 1
                lo[e], hi[e] = end, end + rng.integers(1, 5)
            elif choice == 1:  # touch from below: ends where a run starts
                start = r
                while start > 0 and existing[m, c, start - 1]:
                    start -= 1
                lo[e], hi[e] = start - rng.integers(1, 5), start
            else:  # nested
                lo[e], hi[e] = r, r + 1
    return masks, cols, lo, hi


@pytest.mark.parametrize("capacity", [1, 4])
@pytest.mark.parametrize("shape", [(7, 40), (25, 13), (1, 64)])
def test_add_intervals_matches_dense(capacity, shape):
    rng = np.random.default_rng(capacity * 1000 + shape[0] * 31 + shape[1])
    count = 3
    rm = RunMasks(count, shape, capacity=capacity)
    ref = np.zeros((count, *shape), dtype=bool)
    total = 0
    for batch in range(250):
        n = int(rng.choice([1, 2, 5, 40]))
        masks, cols, lo, hi = random_intervals(rng, count, shape, n, existing=ref)
        before = ref.reshape(count, -1).sum(axis=1)
        added = rm.add_intervals(masks, cols, lo, hi)
        dense_intervals(count, shape, masks, cols, lo, hi, out=ref)
        np.testing.assert_array_equal(added, ref.reshape(count, -1).sum(axis=1) - before)
        total += n
        if batch % 10 == 0:
            check_against(rm, ref)
    check_against(rm, ref)
    assert total > 2000


def test_growth_many_disjoint_rows_in_one_column():
    shape = (3, 400)
    rm = RunMasks(2, shape)  # capacity 4
    ref = np.zeros((2, *shape), dtype=bool)
    rows = np.arange(0, 400, 2)  # 200 disjoint 1-row runs
    # all in one batch, in shuffled order: forces repeated growth mid-batch and resume
    order = np.random.default_rng(3).permutation(len(rows))
    added = rm.add_intervals(np.ones(len(rows)), np.full(len(rows), 1), rows[order],
                             rows[order] + 1)  # fmt: skip
    np.testing.assert_array_equal(added, [0, 200])
    ref[1, 1, rows] = True
    assert rm.runs.shape[2] >= 200
    assert rm.counts[1, 1] == 200
    check_against(rm, ref)
    # one by one into the other mask, other column
    for r in rows[::-1]:
        rm.add_intervals([0], [2], [r], [r + 1])
    ref[0, 2, rows] = True
    check_against(rm, ref)
    # filling the gaps merges everything back into one run per column
    gaps = rows + 1
    added = rm.add_intervals(np.zeros(len(gaps)), np.full(len(gaps), 2), gaps, gaps + 1)
    assert added[0] == 200
    ref[0, 2, :] = True
    check_against(rm, ref)
    assert rm.counts[0, 2] == 1
    np.testing.assert_array_equal(rm.runs[0, 2, 0], [0, 400])


def test_touching_nested_and_overlapping_by_hand():
    rm = RunMasks(1, (1, 30))
    steps = [
        ((5, 10), 5, [[5, 10]]),
        ((10, 12), 2, [[5, 12]]),  # touching above merges
        ((3, 5), 2, [[3, 12]]),  # touching below merges
        ((6, 8), 0, [[3, 12]]),  # nested adds nothing
        ((20, 25), 5, [[3, 12], [20, 25]]),
        ((14, 16), 2, [[3, 12], [14, 16], [20, 25]]),
        ((0, 1), 1, [[0, 1], [3, 12], [14, 16], [20, 25]]),
        ((11, 21), 6, [[0, 1], [3, 25]]),  # spans two runs and two gaps
        ((-5, 2), 1, [[0, 2], [3, 25]]),  # clipped below
        ((28, 99), 2, [[0, 2], [3, 25], [28, 30]]),  # clipped above
        ((2, 3), 1, [[0, 25], [28, 30]]),  # fills a 1-row gap
        ((7, 7), 0, [[0, 25], [28, 30]]),  # empty
        ((9, 4), 0, [[0, 25], [28, 30]]),  # reversed: empty
        ((-10, 100), 3, [[0, 30]]),
    ]
    for (a, b), added, runs in steps:
        got = rm.add_intervals([0], [0], [a], [b])
        assert got[0] == added, (a, b)
        np.testing.assert_array_equal(rm.runs[0, 0, : rm.counts[0, 0]], runs, err_msg=str((a, b)))
    assert rm.cells[0] == 30


def test_out_of_grid_columns_ignored_and_bad_mask_index():
    rm = RunMasks(2, (4, 5))
    added = rm.add_intervals([0, 1, 1], [-1, 4, 100], [0, 0, 0], [5, 5, 5])
    np.testing.assert_array_equal(added, [0, 0])
    assert rm.cells.sum() == 0 and not rm.dense(0).any() and not rm.dense(1).any()
    with pytest.raises(IndexError, match=r"mask index out of range \[0, 2\)"):
        rm.add_intervals([2], [0], [0], [1])
    with pytest.raises(IndexError, match=r"mask index out of range"):
        rm.add_intervals([-1], [0], [0], [1])
    with pytest.raises(ValueError, match=r"RunMasks needs at least one mask, got 0"):
        RunMasks(0, (4, 5))
    # an empty call is fine
    np.testing.assert_array_equal(rm.add_intervals([], [], [], []), [0, 0])


# ----------------------------------------------------------------------------------------------
# footprints and sensed maps


def test_nearest_cell_rounds_halves_up():
    p = np.array([[0.0, 0.49], [0.5, 1.5], [2.5, 2.4999], [1023.5, 1024.0]])
    np.testing.assert_array_equal(nearest_cell(p, 1.0), [[0, 0], [1, 2], [3, 2], [1024, 1024]])
    np.testing.assert_array_equal(nearest_cell(p, 0.5), [[0, 1], [1, 3], [5, 5], [2047, 2048]])


def test_square_footprints_layout():
    robots, cols, lo, hi = square_footprints(np.array([[10.2, 3.0], [0.0, 0.0]]), 4.0, 1.0)
    np.testing.assert_array_equal(robots, [0, 0, 0, 0, 1, 1, 1, 1])
    np.testing.assert_array_equal(cols, [8, 9, 10, 11, -2, -1, 0, 1])
    np.testing.assert_array_equal(lo, [1] * 4 + [-2] * 4)
    np.testing.assert_array_equal(hi, [5] * 4 + [2] * 4)


@pytest.mark.parametrize("res", [1.0, 0.5, 2.0])
@pytest.mark.parametrize("side_cells", [1, 4, 7, 16, 64])
def test_sense_square_matches_dense(res, side_cells):
    rng = np.random.default_rng(int(res * 4) * 100 + side_cells)
    shape = (48, 40)
    w, h = shape[0] * res, shape[1] * res
    values = rng.random(shape)
    field = ImportanceField(values, res)
    n = 6
    sensed = SensedMaps(field, n)
    ref = np.zeros((n, *shape), dtype=bool)
    side_m = side_cells * res
    for step in range(12):
        p = rng.uniform((0, 0), (w, h), size=(n, 2))
        if step % 3 == 0:  # robots on / near the edges and corners
            p[0] = [0.0, 0.0]
            p[1] = [w, h]
            p[2] = [rng.uniform(0, w), 0.0]
            p[3] = [w, rng.uniform(0, h)]
            p[4] = [rng.uniform(0, 1.5 * res), rng.uniform(h - 1.5 * res, h)]
        sensed.sense_square(p, side_m)
        ref |= dense_square_footprint(shape, res, p, side_m)
        for k in range(n):
            np.testing.assert_array_equal(sensed.robots.dense(k), ref[k], err_msg=f"robot {k}")
            np.testing.assert_array_equal(sensed.robot_importance(k), np.where(ref[k], values, 0))
        union = ref.any(axis=0)
        np.testing.assert_array_equal(sensed.union.dense(0), union)
        np.testing.assert_array_equal(sensed.union_importance(), np.where(union, values, 0))
        np.testing.assert_array_equal(sensed.robots.cells, ref.reshape(n, -1).sum(axis=1))
        assert sensed.observed_fraction() == union.mean()
        check_invariants(sensed.robots)
        check_invariants(sensed.union)


def test_sense_square_footprint_at_centre_is_exact_square():
    field = ImportanceField(np.ones((20, 20)), 1.0)
    sensed = SensedMaps(field, 1)
    sensed.sense_square(np.array([[10.0, 10.0]]), 4.0)
    expect = np.zeros((20, 20), dtype=bool)
    expect[8:12, 8:12] = True
    np.testing.assert_array_equal(sensed.robots.dense(0), expect)
    assert sensed.observed_fraction() == 16 / 400
    # a robot at the corner sees a quarter of its square
    sensed.sense_square(np.array([[0.0, 0.0]]), 4.0)
    assert sensed.robots.cells[0] == 16 + 4
    # sensing the same place again adds nothing
    sensed.sense_square(np.array([[10.4, 9.6]]), 4.0)
    assert sensed.robots.cells[0] == 20
    assert sensed.num_robots == 1


def test_observed_fraction_whole_world():
    field = ImportanceField(np.ones((10, 6)), 0.5)
    sensed = SensedMaps(field, 2)
    assert sensed.observed_fraction() == 0.0
    sensed.sense_square(np.array([[1.0, 1.0], [4.0, 2.0]]), 100.0)
    assert sensed.observed_fraction() == 1.0
    np.testing.assert_array_equal(sensed.robots.fraction(), [1.0, 1.0])
