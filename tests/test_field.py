"""ImportanceField, ColumnMoments and the Gaussian rasteriser against NumPy references and the
paper's golden world map."""

from __future__ import annotations

import json

import numpy as np
import pytest
from golden import REFERENCE_SEED0
from reference_impl import rasterize_reference

from lpac_physics.world.field import ColumnMoments, ImportanceField
from lpac_physics.world.gaussian import GaussianFeatures, random_features, rasterize

INSTANCE = REFERENCE_SEED0

# ----------------------------------------------------------------------------------------------
# ImportanceField validation


@pytest.mark.parametrize(
    ("values", "message"),
    [
        ([[0.0, np.nan], [1.0, 2.0]], r"non-finite value at cell \(0, 1\).*replace NaN/inf"),
        ([[0.0, 1.0], [np.inf, 2.0]], r"non-finite value at cell \(1, 0\)"),
        ([[0.0, 1.0], [2.0, -np.inf]], r"non-finite value at cell \(1, 1\)"),
        ([[0.0, 1.0, 2.0], [3.0, 4.0, -0.5]], r"must be non-negative; cell \(1, 2\) is -0.5"),
        ([1.0, 2.0, 3.0], r"non-empty 2-D grid, got shape \(3,\)"),
        (np.ones((2, 3, 4)), r"non-empty 2-D grid, got shape \(2, 3, 4\)"),
        (np.ones((0, 5)), r"non-empty 2-D grid, got shape \(0, 5\)"),
        (np.ones((5, 0)), r"non-empty 2-D grid, got shape \(5, 0\)"),
        (5.0, r"non-empty 2-D grid, got shape \(\)"),
    ],
)
def test_field_rejects_bad_values(values, message):
    with pytest.raises(ValueError, match=message):
        ImportanceField(np.array(values, dtype=float))


@pytest.mark.parametrize("res", [0.0, -1.0, np.nan, np.inf, -np.inf])
def test_field_rejects_bad_resolution(res):
    with pytest.raises(ValueError, match=r"resolution_m must be a positive number, got"):
        ImportanceField(np.ones((3, 3)), res)


def test_field_copies_and_freezes():
    src = np.arange(12, dtype=np.float32).reshape(3, 4)
    f = ImportanceField(src, 0.5)
    src[0, 0] = 99.0
    assert f.values[0, 0] == 0.0
    assert f.values.dtype == np.float64
    assert not f.values.flags.writeable
    assert not f.moments.prefix.flags.writeable
    with pytest.raises(ValueError):
        f.values[0, 0] = 1.0
    assert f.shape == (3, 4)
    assert f.size_m == (1.5, 2.0)
    assert isinstance(f.resolution_m, float)
    assert f.total_mass == pytest.approx(66.0, rel=1e-15)
    xs, ys = f.cell_centres_m()
    np.testing.assert_array_equal(xs, [0.25, 0.75, 1.25])
    np.testing.assert_array_equal(ys, [0.25, 0.75, 1.25, 1.75])


def test_check_positions():
    f = ImportanceField(np.ones((4, 2)), 2.0)
    p = f.check_positions([[0, 0], [8, 4], [3.3, 1.1]])
    assert p.dtype == np.float64 and p.shape == (3, 2)
    with pytest.raises(ValueError, match=r"robots\[1\] = \[8.5, 0.0\] is outside the world "
                                         r"\[0, 8\] x \[0, 4\] m"):  # fmt: skip
        f.check_positions([[1, 1], [8.5, 0.0]], what="robots")
    with pytest.raises(ValueError, match=r"positions\[0\] = \[1.0, nan\] is not finite"):
        f.check_positions([[1, np.nan]])
    with pytest.raises(ValueError, match=r"must have shape \(N, 2\)"):
        f.check_positions([[1, 2, 3]])


# ----------------------------------------------------------------------------------------------
# ColumnMoments


@pytest.mark.parametrize("shape", [(1, 1), (5, 1), (1, 9), (37, 53), (64, 64)])
def test_column_moments_equal_cumsum(shape):
    rng = np.random.default_rng(shape[0] * 100 + shape[1])
    values = rng.random(shape) * (rng.random(shape) < 0.7)
    prefix = ColumnMoments.of(values).prefix
    assert prefix.shape == (shape[0], shape[1] + 1, 3)
    assert prefix.dtype == np.float64
    y = np.arange(shape[1]) + 0.5
    zero = np.zeros((shape[0], 1))
    for q in range(3):
        expect = np.concatenate([zero, np.cumsum(values * y**q, axis=1)], axis=1)
        # same summation order (left to right); rounding of y^q products only: 1e-13 relative
        np.testing.assert_allclose(prefix[:, :, q], expect, rtol=1e-13, atol=0)
    np.testing.assert_array_equal(prefix[:, 0, :], 0.0)
    f = ImportanceField(values)
    np.testing.assert_allclose(f.total_mass, values.sum(), rtol=1e-13)
    assert f.moments.nbytes == prefix.nbytes


# ----------------------------------------------------------------------------------------------
# rasterisation

# The kernel and the reference evaluate the same formula (the kernel with 0.5 erfc(-z/sqrt 2), the
# reference with scipy's ndtr), so cells agree to rounding. Tails, where a CDF difference is taken
# between two numbers close to 1, lose relative precision in both, so the tolerance is 1e-12
# relative to the map's peak (and 1e-12 relative per cell on top).
RTOL = 1e-12


def assert_maps_close(got, ref):
    assert got.shape == ref.shape and got.dtype == np.float64
    peak = max(np.abs(ref).max(), np.finfo(float).tiny)
    np.testing.assert_allclose(got, ref, rtol=RTOL, atol=RTOL * peak)
    # the truncation support is identical (zero exactly where the reference is zero)
    np.testing.assert_array_equal(got == 0, ref == 0)


def feature_set(rng, shape, res, count):
    w, h = shape[0] * res, shape[1] * res
    means = rng.uniform((-0.3 * w, -0.3 * h), (1.3 * w, 1.3 * h), size=(count, 2))
    # a few exactly on borders and corners
    if count >= 4:
        means[0] = [0.0, rng.uniform(0, h)]
        means[1] = [w, h]
        means[2] = [rng.uniform(0, w), -0.5 * res]
        means[3] = [w + 2 * res, h / 2]
    sigmas = rng.uniform(0.3 * res, 0.3 * max(w, h), size=count)
    scales = rng.uniform(0.0, 10.0, size=count)
    scales[rng.random(count) < 0.2] = 0.0  # some zero-scale features
    return means, sigmas, scales


@pytest.mark.parametrize("res", [1.0, 0.5, 2.0, 0.3])
@pytest.mark.parametrize("truncation", [1.0, 2.0, 3.0, 0.25])
def test_rasterize_matches_reference(res, truncation):
    rng = np.random.default_rng(int(res * 10) * 100 + int(truncation * 4))
    for trial in range(6):
        shape = [(40, 30), (17, 64), (1, 1)][trial % 3]
        means, sigmas, scales = feature_set(rng, shape, res, int(rng.integers(1, 12)))
        feats = GaussianFeatures(means, sigmas, scales)
        for normalize in (True, False):
            got = rasterize(feats, shape, res, truncation, normalize=normalize)
            ref = rasterize_reference(means, sigmas, scales, shape, res, truncation, normalize)
            assert_maps_close(got, ref)
            if normalize and ref.max() > 0:
                assert got.max() == 1.0


def test_rasterize_random_features_paper_like():
    rng = np.random.default_rng(5)
    shape, res = (128, 96), 1.0
    feats = random_features(rng, 16, (128.0, 96.0), (4.0, 6.0), (6.0, 10.0))
    got = rasterize(feats, shape, res, 2.0)
    ref = rasterize_reference(feats.means_m, feats.sigmas_m, feats.scales, shape, res, 2.0)
    assert_maps_close(got, ref)


def test_rasterize_single_feature_mass():
    """Untruncated (huge truncation) and unnormalised, a feature well inside the grid puts
    scale * (1 - tail) into the grid: tails beyond 8 sigma are < 1e-14."""
    feats = GaussianFeatures([[50.0, 40.0]], [3.0], [2.5])
    got = rasterize(feats, (100, 80), 1.0, truncation_sigmas=50.0, normalize=False)
    assert got.sum() == pytest.approx(2.5, rel=1e-13)
    # symmetric about the mean (mean on a cell edge)
    np.testing.assert_allclose(got, got[::-1, :], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(got, got[:, ::-1], rtol=1e-12, atol=1e-15)


def test_rasterize_all_features_outside_is_zero():
    shape, res = (64, 48), 1.0
    # truncation disks (2 sigma) entirely outside the world
    means = np.array([[-30.0, 10.0], [100.0, 20.0], [30.0, -25.0], [-20.0, -20.0], [80.0, 80.0]])
    sigmas = np.array([10.0, 15.0, 10.0, 8.0, 10.0])
    scales = np.array([5.0, 1.0, 7.0, 3.0, 9.0])
    feats = GaussianFeatures(means, sigmas, scales)
    for normalize in (True, False):
        got = rasterize(feats, shape, res, 2.0, normalize=normalize)
        assert got.shape == shape
        np.testing.assert_array_equal(got, 0.0)
    # the same features with a generous truncation do reach in
    wide = rasterize(feats, shape, res, 6.0)
    assert wide.max() == 1.0
    assert_maps_close(wide, rasterize_reference(means, sigmas, scales, shape, res, 6.0))


def test_rasterize_no_features_and_zero_scales():
    shape = (10, 12)
    empty = GaussianFeatures(np.zeros((0, 2)), np.zeros(0), np.zeros(0))
    assert len(empty) == 0
    np.testing.assert_array_equal(rasterize(empty, shape, 1.0), 0.0)
    zero = GaussianFeatures([[5.0, 6.0], [1.0, 1.0]], [2.0, 3.0], [0.0, 0.0])
    got = rasterize(zero, shape, 1.0)
    np.testing.assert_array_equal(got, 0.0)
    assert np.all(np.isfinite(got))


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (([[0.0, 0.0]], [1.0, 2.0], [1.0]), r"one mean, sigma and scale each; got 1 means, 2 sig"),
        (([[0.0, 0.0]], [0.0], [1.0]), r"feature 0: sigma must be > 0, got 0"),
        (([[0.0, 0.0], [1, 1]], [1.0, -2.0], [1.0, 1.0]), r"feature 1: sigma must be > 0, got -2"),
        (([[0.0, 0.0]], [1.0], [-1.0]), r"feature 0: scale must be >= 0, got -1"),
        (([[0.0, 0.0], [np.nan, 1]], [1.0, 1.0], [1.0, 1.0]), r"feature 1: mean is not finite"),
        (([[0.0, 0.0]], [np.inf], [1.0]), r"feature 0: sigma is not finite"),
    ],
)
def test_gaussian_features_validation(args, message):
    with pytest.raises(ValueError, match=message):
        GaussianFeatures(*args)


# ----------------------------------------------------------------------------------------------
# golden world map of the paper's reference implementation


def test_rasterize_matches_golden_world_map():
    """The instance's features rasterised at truncation 2 agree with world_map.npz (float32,
    computed in float32 by the reference) within 2e-3 per cell (the README measures <= ~1.5e-3),
    except cells whose midpoint sits within 1e-3 relative of some feature's 2 sigma circle, where
    the float32 hard cut may flip."""
    inst = json.loads((INSTANCE / "instance.json").read_text())
    golden = np.load(INSTANCE / "world_map.npz")["world_map"]
    assert golden.dtype == np.float32
    size, res = inst["world_size"], inst["resolution"]
    shape = (round(size / res), round(size / res))
    assert golden.shape == shape
    feats = GaussianFeatures(
        [f["mean"] for f in inst["features"]],
        [f["sigma"] for f in inst["features"]],
        [f["scale"] for f in inst["features"]],
    )
    got = rasterize(feats, shape, res, truncation_sigmas=2.0)
    edge = np.zeros(shape, dtype=bool)
    mid = (np.arange(shape[0]) + 0.5) * res
    for (mx, my), sigma in zip(feats.means_m, feats.sigmas_m, strict=True):
        d = np.hypot(mid[:, None] - mx, mid[None, :] - my)
        edge |= np.abs(d - 2 * sigma) <= 1e-3 * 2 * sigma
    diff = np.abs(got - golden.astype(np.float64))
    assert edge.sum() < 0.01 * edge.size  # the exclusion is a thin ring, not a loophole
    worst = np.unravel_index(np.argmax(np.where(edge, 0, diff)), shape)
    assert diff[~edge].max() <= 2e-3, f"cell {worst}: got {got[worst]}, golden {golden[worst]}"
    assert got.max() == 1.0
