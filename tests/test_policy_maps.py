"""Perception maps (``policy.maps``) against dense references, and the square's symmetries
(``learning.batching.apply_symmetry``) against maps built in the transformed world."""

from __future__ import annotations

import numba
import numpy as np
import pytest
import torch

from lpac_physics.comm.graph import Graph, disk_graph
from lpac_physics.policy.maps import (
    BOUNDARY,
    IMPORTANCE,
    NEIGHBOUR_X,
    NEIGHBOUR_Y,
    MapBuilder,
    MapSpec,
    antialias_weights,
)
from lpac_physics.policy.symmetry import apply_symmetry
from lpac_physics.sensing.sensed import SensedMaps
from lpac_physics.world.field import ImportanceField

pytestmark = pytest.mark.usefixtures("single_threaded")


# --------------------------------------------------------------------------- dense references
def torch_downsample(image: np.ndarray, size: int) -> np.ndarray:
    """PyTorch's antialiased bilinear resampling of one (w, w) float64 image to (size, size)."""
    t = torch.from_numpy(np.ascontiguousarray(image, dtype=np.float64))[None, None]
    out = torch.nn.functional.interpolate(
        t, size=(size, size), mode="bilinear", antialias=True, align_corners=False
    )
    return out[0, 0].numpy()


def padded_crop(grid: np.ndarray, centre: np.ndarray, window: int) -> np.ndarray:
    """Cells [c - w/2, c + w/2) on both axes of ``grid``, zero outside it (cell by cell)."""
    out = np.zeros((window, window))
    x0, y0 = int(centre[0]) - window // 2, int(centre[1]) - window // 2
    for a in range(window):
        x = x0 + a
        if not 0 <= x < grid.shape[0]:
            continue
        for b in range(window):
            y = y0 + b
            if 0 <= y < grid.shape[1]:
                out[a, b] = grid[x, y]
    return out


def crop_centres(positions: np.ndarray, resolution: float) -> np.ndarray:
    return np.array([[round(v / resolution) for v in p] for p in positions], dtype=np.int64)


def reference_channels_01(
    sensed: SensedMaps, positions: np.ndarray, window: int, size: int
) -> tuple[np.ndarray, np.ndarray]:
    field = sensed.field
    centres = crop_centres(positions, field.resolution_m)
    imp, bnd = [], []
    for n, c in enumerate(centres):
        imp.append(torch_downsample(padded_crop(sensed.robot_importance(n), c, window), size))
        # "outside the world": 1 where the crop leaves the grid
        inside = padded_crop(np.ones(field.shape), c, window)
        bnd.append(torch_downsample(1.0 - inside, size))
    return np.array(imp), np.array(bnd)


def reference_neighbour_maps(
    positions: np.ndarray, graph: Graph, comm_range: float, size: int
) -> np.ndarray:
    """(N, 2, S, S) by a plain loop over every robot's neighbours."""
    out = np.zeros((len(positions), 2, size, size))
    step = 2.0 * comm_range / size
    for i in range(len(positions)):
        for j in graph.neighbours(i):
            rel = positions[j] - positions[i]
            px = min(max(int(np.floor((rel[0] + comm_range) / step)), 0), size - 1)
            py = min(max(int(np.floor((rel[1] + comm_range) / step)), 0), size - 1)
            out[i, 0, px, py] += rel[0] / comm_range
            out[i, 1, px, py] += rel[1] / comm_range
    return out


def random_field(shape: tuple[int, int], seed: int, resolution: float = 1.0) -> ImportanceField:
    return ImportanceField(np.random.default_rng(seed).random(shape), resolution)


def sensed_at(field: ImportanceField, senses: list[np.ndarray], fov: float = 16.0) -> SensedMaps:
    s = SensedMaps(field, len(senses[0]))
    for p in senses:
        s.sense_square(p, fov)
    return s


# corners, edges, interior (non-integer, no .5 ties) of a 100 x 80 world
EDGE_POSITIONS = np.array(
    [
        [0.2, 0.3],
        [99.7, 79.6],
        [0.4, 79.9],
        [99.9, 0.1],
        [50.3, 0.2],
        [0.3, 40.2],
        [47.2, 38.9],
        [20.6, 61.3],
    ]
)


# --------------------------------------------------------------------------- resampling weights
@pytest.mark.parametrize(
    ("size_in", "size_out"), [(256, 32), (64, 32), (100, 32), (33, 32), (32, 32), (37, 5)]
)
def test_antialias_weights_equal_torch_on_random_images(size_in: int, size_out: int):
    w = antialias_weights(size_in, size_out)
    assert w.shape == (size_out, size_in)
    np.testing.assert_allclose(w.sum(axis=1), 1.0, atol=1e-14)
    image = np.random.default_rng(size_in).random((size_in, size_in))
    np.testing.assert_allclose(w @ image @ w.T, torch_downsample(image, size_out), atol=1e-12)


def test_antialias_weights_identity_when_sizes_equal():
    np.testing.assert_allclose(antialias_weights(32, 32), np.eye(32), atol=1e-15)


def test_antialias_weights_refuse_upsampling():
    with pytest.raises(ValueError, match="only downsamples"):
        antialias_weights(16, 32)


# --------------------------------------------------------------------------- map spec
@pytest.mark.parametrize(
    "kwargs",
    [
        {"window_cells": 16, "size_px": 32, "comm_range_m": 128.0},  # window below the output
        {"window_cells": 63, "size_px": 32, "comm_range_m": 128.0},  # odd window
        {"comm_range_m": 0.0},
        {"comm_range_m": -1.0},
    ],
)
def test_map_spec_rejects_bad_geometry(kwargs: dict):
    with pytest.raises(ValueError, match="map "):
        MapSpec(**kwargs)


# --------------------------------------------------------------------------- channels 0 and 1
@pytest.mark.parametrize(
    ("window", "shape", "resolution"),
    [
        (64, (100, 80), 1.0),  # window smaller than the world
        (256, (100, 80), 1.0),  # window larger than the world on both axes
        (128, (150, 90), 1.0),  # larger on one axis only
        (64, (50, 40), 2.0),  # coarser cells: positions are divided by the resolution
    ],
)
def test_importance_and_boundary_channels_equal_dense_reference(window, shape, resolution):
    field = random_field(shape, seed=window + shape[0], resolution=resolution)
    p = EDGE_POSITIONS * np.array([shape[0] / 100.0, shape[1] / 80.0]) * resolution
    p = np.minimum(p, np.array(field.size_m) - 0.05)
    # several senses: the robots' footprints at three different places each
    senses = [
        p,
        np.clip(p + np.array([7.3, -4.1]), 0, field.size_m[0] - 0.1),
        np.clip(p - 11.2, 0.1, None),
    ]
    sensed = sensed_at(field, senses, fov=16.0 * resolution)
    spec = MapSpec(window_cells=window, size_px=32, comm_range_m=30.0)
    builder = MapBuilder(spec, field.shape, resolution)
    maps = builder.build(sensed, p, disk_graph(p, 30.0))
    assert maps.shape == (len(p), 4, 32, 32)
    assert maps.dtype == np.float32
    imp, bnd = reference_channels_01(sensed, p, window, 32)
    assert imp.max() > 0.01  # the reference sees sensed importance (the test is not vacuous)
    np.testing.assert_allclose(maps[:, IMPORTANCE], imp, atol=1e-6)
    np.testing.assert_allclose(maps[:, BOUNDARY], bnd, atol=1e-6)
    # robots at corners see the outside, the one in the middle with a small window does not
    assert maps[0, BOUNDARY].max() > 0.9
    if window == 64 and resolution == 1.0:
        assert maps[6, BOUNDARY].max() == 0.0


def test_crop_centre_rounds_like_the_sensor_footprint():
    from lpac_physics.sensing.footprint import nearest_cell

    builder = MapBuilder(MapSpec(64, 32, comm_range_m=10.0), (100, 100), 1.0)
    p = np.array([[10.5, 20.5], [11.5, 0.5], [33.25, 70.75]])
    np.testing.assert_array_equal(builder.crop_origins(p) + 32, nearest_cell(p, 1.0))


def test_parallel_kernel_equals_one_thread():
    """The per-robot prange loop gives the same maps on all threads as on one."""
    field = random_field((100, 80), seed=21)
    p = EDGE_POSITIONS
    sensed = sensed_at(field, [p, np.clip(p + 5.3, 0.0, 79.0)])
    builder = MapBuilder(MapSpec(64, 32, comm_range_m=30.0), field.shape, 1.0)
    one = builder.build(sensed, p, disk_graph(p, 30.0))
    numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    try:
        many = builder.build(sensed, p, disk_graph(p, 30.0))
    finally:
        numba.set_num_threads(1)
    np.testing.assert_array_equal(one, many)


def test_crop_origins_round_to_nearest_cell():
    builder = MapBuilder(MapSpec(64, 32, comm_range_m=10.0), (100, 100), 2.0)
    origins = builder.crop_origins(np.array([[10.9, 11.1], [0.0, 199.0]]))
    # centres round(p / 2) = (5, 6), (0, 100); origin = centre - 32
    np.testing.assert_array_equal(origins, [[5 - 32, 6 - 32], [-32, 100 - 32]])


def test_importance_channel_is_zero_for_unsensed_robot_and_far_from_its_senses():
    field = random_field((200, 200), seed=1)
    p = np.array([[20.3, 20.4], [180.2, 180.1]])
    sensed = SensedMaps(field, 2)
    # only robot 0 senses, at its own place; robot 1 has sensed nothing
    sensed.add_footprints(
        np.zeros(16, np.int64), np.arange(12, 28), np.full(16, 12), np.full(16, 28)
    )
    builder = MapBuilder(MapSpec(64, 32, comm_range_m=10.0), field.shape, 1.0)
    maps = builder.build(sensed, p, disk_graph(p, 10.0))
    assert maps[0, IMPORTANCE].max() > 0.1
    assert maps[1, IMPORTANCE].max() == 0.0
    # its footprint (cells 12..27) is the crop's cells 24..39 (origin 20 - 32): output pixels
    # 12..19, widened by one pixel each side by the bilinear filter's support
    nz = np.argwhere(maps[0, IMPORTANCE] > 0)
    assert nz.min() == 11 and nz.max() == 20


# --------------------------------------------------------------------------- channels 2 and 3
@pytest.mark.parametrize("comm_range", [16.0, 40.0])
def test_neighbour_channels_equal_loop_over_neighbours(comm_range: float):
    rng = np.random.default_rng(5)
    field = random_field((120, 120), seed=2)
    p = rng.uniform(0.5, 119.5, size=(30, 2))
    # two robots in one pixel of robot 0's map: their values add up
    p[1] = p[0] + [0.11, 0.07]
    p[2] = p[0] + [5.01, 5.02]
    p[3] = p[0] + [5.05, 5.03]
    graph = disk_graph(p, comm_range)
    sensed = sensed_at(field, [p])
    builder = MapBuilder(MapSpec(64, 32, comm_range_m=comm_range), field.shape, 1.0)
    maps = builder.build(sensed, p, graph)
    ref = reference_neighbour_maps(p, graph, comm_range, 32)
    assert graph.num_edges > 10
    np.testing.assert_allclose(maps[:, NEIGHBOUR_X], ref[:, 0], atol=1e-6)
    np.testing.assert_allclose(maps[:, NEIGHBOUR_Y], ref[:, 1], atol=1e-6)
    # robots 2 and 3 share one pixel of robot 0's map (relative to it, the sum of both)
    step = 2 * comm_range / 32
    px, py = (np.floor((p[2] - p[0] + comm_range) / step)).astype(int)
    expected = ((p[2] - p[0]) + (p[3] - p[0])) / comm_range
    assert maps[0, NEIGHBOUR_X, px, py] == pytest.approx(expected[0], abs=1e-6)
    assert maps[0, NEIGHBOUR_Y, px, py] == pytest.approx(expected[1], abs=1e-6)


def test_neighbour_at_exactly_the_range_is_clipped_into_the_last_pixel():
    field = random_field((100, 100), seed=3)
    p = np.array([[50.25, 50.25], [60.25, 50.25], [40.25, 50.25]])  # +-R in x, exactly in range
    graph = disk_graph(p, 10.0)
    assert graph.num_edges == 2
    maps = MapBuilder(MapSpec(64, 32, comm_range_m=10.0), field.shape, 1.0).build(
        sensed_at(field, [p]), p, graph
    )
    assert maps[0, NEIGHBOUR_X, 31, 16] == pytest.approx(1.0)
    assert maps[0, NEIGHBOUR_X, 0, 16] == pytest.approx(-1.0)
    assert np.count_nonzero(maps[0, NEIGHBOUR_X]) == 2
    assert np.count_nonzero(maps[0, NEIGHBOUR_Y]) == 0
    # robot 1 sees robot 0 at -R (pixel 0), not robot 2 (2R away)
    assert maps[1, NEIGHBOUR_X, 0, 16] == pytest.approx(-1.0)
    assert np.count_nonzero(maps[1, NEIGHBOUR_X]) == 1


def test_isolated_robots_have_empty_neighbour_channels():
    field = random_field((100, 100), seed=4)
    p = np.array([[10.2, 10.3], [90.1, 90.4]])
    maps = MapBuilder(MapSpec(64, 32, comm_range_m=5.0), field.shape, 1.0).build(
        sensed_at(field, [p]), p, disk_graph(p, 5.0)
    )
    assert not maps[:, NEIGHBOUR_X:].any()


# --------------------------------------------------------------------------- errors
def test_build_rejects_mismatched_shapes():
    field = random_field((100, 80), seed=6)
    p = EDGE_POSITIONS[:4]
    sensed = sensed_at(field, [p])
    builder = MapBuilder(MapSpec(64, 32, comm_range_m=10.0), field.shape, 1.0)
    with pytest.raises(ValueError, match=r"positions must have shape \(4, 2\)"):
        builder.build(sensed, EDGE_POSITIONS[:3], disk_graph(EDGE_POSITIONS[:3], 10.0))
    with pytest.raises(ValueError, match="positions must have shape"):
        builder.build(sensed, p[:, :1], disk_graph(p, 10.0))
    other = MapBuilder(MapSpec(64, 32, comm_range_m=10.0), (80, 100), 1.0)
    with pytest.raises(ValueError, match="grid"):
        other.build(sensed, p, disk_graph(p, 10.0))


def test_repr_names_the_geometry():
    r = repr(MapBuilder(MapSpec(64, 16, comm_range_m=12.5), (100, 80), 1.0))
    assert "window_cells=64" in r and "size_px=16" in r and "(100, 80)" in r


# --------------------------------------------------------------------------- symmetries
WORLD = 96  # cells (resolution 1); square, for the transposes


def transform_world(g: int, values: np.ndarray, positions: np.ndarray):
    """The world seen under symmetry g: transpose (bit 1), then flip x (2), then flip y (4)."""
    v, p = values.copy(), positions.copy()
    if g & 1:
        v, p = v.T, p[:, ::-1]
    if g & 2:
        v, p = v[::-1, :], np.column_stack([WORLD - p[:, 0], p[:, 1]])
    if g & 4:
        v, p = v[:, ::-1], np.column_stack([p[:, 0], WORLD - p[:, 1]])
    return np.ascontiguousarray(v), np.ascontiguousarray(p)


def transform_vectors(g: int, u: np.ndarray) -> np.ndarray:
    u = u.copy()
    if g & 1:
        u = u[:, ::-1]
    if g & 2:
        u[:, 0] = -u[:, 0]
    if g & 4:
        u[:, 1] = -u[:, 1]
    return u


def maps_of_world(values: np.ndarray, senses: list[np.ndarray], comm: float) -> np.ndarray:
    field = ImportanceField(values, 1.0)
    sensed = sensed_at(field, senses, fov=16.0)  # even footprint: symmetric about its centre
    p = senses[-1]
    builder = MapBuilder(MapSpec(64, 32, comm_range_m=comm), field.shape, 1.0)
    return builder.build(sensed, p, disk_graph(p, comm))


@pytest.fixture(scope="module")
def symmetric_setting():
    rng = np.random.default_rng(11)
    values = rng.random((WORLD, WORLD)) * (rng.random((WORLD, WORLD)) > 0.3)
    # fractional parts far from .5 (round() is never at a tie) and from 0 (no crop at a boundary
    # of pixel bins that a flip would move)
    base = rng.integers(1, WORLD - 1, size=(10, 2)) + rng.uniform(0.1, 0.35, size=(10, 2))
    senses = [np.clip(base + d, 0.2, WORLD - 0.2) for d in ([-9.1, 3.2], [4.2, -6.3], [0.0, 0.0])]
    return values, senses


@pytest.mark.parametrize("g", range(8))
def test_apply_symmetry_equals_maps_of_transformed_world(g: int, symmetric_setting):
    values, senses = symmetric_setting
    comm = 30.0
    maps = maps_of_world(values, senses, comm)
    p = senses[-1]
    actions = np.random.default_rng(g).normal(size=(len(p), 2))
    got_maps, got_pos, got_act = apply_symmetry(
        g, torch.from_numpy(maps), torch.from_numpy(p / WORLD), torch.from_numpy(actions)
    )
    tv, tp = transform_world(g, values, p)
    t_senses = [transform_world(g, values, s)[1] for s in senses]
    expected = maps_of_world(tv, t_senses, comm)
    assert disk_graph(p, comm).num_edges > 3
    np.testing.assert_allclose(got_maps.numpy(), expected, atol=1e-6)
    np.testing.assert_allclose(got_pos.numpy(), tp / WORLD, atol=1e-12)
    np.testing.assert_allclose(got_act.numpy(), transform_vectors(g, actions), atol=1e-12)
    if g:
        assert not np.allclose(got_maps.numpy(), maps)  # a real change, not the identity


def test_apply_symmetry_actions_match_the_expert_in_the_transformed_world(symmetric_setting):
    """The expert is equivariant: its velocities in the transformed world are the transformed
    velocities (what makes the augmentation valid)."""
    from lpac_physics.comm.graph import disk_graph as graph_of
    from lpac_physics.control.control_law import GoalSeekingLaw
    from lpac_physics.control.cvt import ClairvoyantCVT
    from lpac_physics.control.observation import Observation

    values, senses = symmetric_setting
    p = senses[-1]

    def expert(v: np.ndarray, q: np.ndarray) -> np.ndarray:
        field = ImportanceField(v, 1.0)
        c = ClairvoyantCVT(field, GoalSeekingLaw(5.0, 0.2, False))
        obs = Observation(0, q, SensedMaps(field, len(q)), graph_of(q, 30.0))
        c.reset(obs)
        return c.actions(obs)

    u = expert(values, p)
    assert np.abs(u).max() > 0.1
    for g in (1, 2, 4, 7):
        tv, tp = transform_world(g, values, p)
        _, _, got = apply_symmetry(
            g, torch.zeros(len(p), 4, 2, 2), torch.from_numpy(p / WORLD), torch.from_numpy(u)
        )
        np.testing.assert_allclose(got.numpy(), expert(tv, tp), atol=1e-6)


def test_apply_symmetry_does_not_modify_its_inputs():
    maps = torch.rand(3, 4, 8, 8)
    pos, act = torch.rand(3, 2), torch.rand(3, 2)
    copies = maps.clone(), pos.clone(), act.clone()
    apply_symmetry(7, maps, pos, act)
    for a, b in zip((maps, pos, act), copies, strict=True):
        assert torch.equal(a, b)


def test_symmetries_are_eight_distinct_maps_and_flips_are_involutions():
    maps = torch.rand(2, 4, 8, 8)
    pos, act = torch.rand(2, 2), torch.rand(2, 2)
    seen = set()
    for g in range(8):
        m, p, a = apply_symmetry(g, maps, pos, act)
        seen.add(tuple(m.flatten().tolist()))
        if g in (0, 1, 2, 4, 6):  # the transpose and the flips undo themselves
            m2, p2, a2 = apply_symmetry(g, m, p, a)
            assert torch.allclose(m2, maps) and torch.allclose(p2, pos) and torch.allclose(a2, act)
    assert len(seen) == 8
    # g = 3 is transpose-then-flip-x, a quarter turn: four of them are the identity
    m, p, a = maps, pos, act
    for _ in range(4):
        m, p, a = apply_symmetry(3, m, p, a)
    assert torch.allclose(m, maps) and torch.allclose(p, pos) and torch.allclose(a, act)
    assert not torch.allclose(apply_symmetry(3, *apply_symmetry(3, maps, pos, act))[0], maps)


@pytest.mark.parametrize("g", [-1, 8, 100])
def test_apply_symmetry_rejects_out_of_range(g: int):
    with pytest.raises(ValueError, match=r"0\.\.7"):
        apply_symmetry(g, torch.zeros(1, 4, 2, 2), torch.zeros(1, 2), torch.zeros(1, 2))
