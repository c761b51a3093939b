"""The symmetry bias of a network (``learning.equivariance``): exact on synthetic outputs, additive
in a constant pushed into a real network, and removed by ``remove_bias``; the group average is
exactly equivariant; and in closed loop a world and its mirror image fly mirrored paths."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from lpac_physics.config import Scenario
from lpac_physics.learning.batching import collate
from lpac_physics.learning.dataset import GenerationSpec, generate, load_dataset
from lpac_physics.learning.equivariance import remove_bias, symmetric_outputs, symmetry_bias
from lpac_physics.policy.lpac_controller import LPACController
from lpac_physics.policy.model import LPAC, LPACConfig
from lpac_physics.policy.policy_file import Policy, save_policy
from lpac_physics.policy.symmetry import (
    SYMMETRIES,
    apply_symmetry,
    group_averaged_velocities,
    to_original_frame,
    to_symmetry_frame,
)
from lpac_physics.sim.registry import make_controller
from lpac_physics.sim.runner import run_controller
from lpac_physics.sim.worlds import build_field, initial_positions, scenario_rngs
from lpac_physics.world.field import ImportanceField

SMALL = LPACConfig(cnn_channels=8, cnn_features=8, gnn_layers=2, gnn_width=16, hops=2,
                   mlp_hidden=(8,))  # fmt: skip

pytestmark = pytest.mark.usefixtures("single_threaded")


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("equivariance") / "data"
    scenario = Scenario().replace(**{"world.size_m": 128.0, "robots.count": 4,
                                     "world.num_features": 3, "run.steps": 8,
                                     "comm.range_m": 64.0})  # fmt: skip
    spec = GenerationSpec(worlds=2, seed=3, every=4, converged_samples=1, max_extra_steps=8,
                          window_cells=64)  # fmt: skip
    generate(root, scenario, spec, progress=False)
    return root


def policy(seed: int = 0) -> Policy:
    torch.manual_seed(seed)
    return Policy(LPAC(SMALL), window_cells=64, action_std=1.7)


def test_frames_are_inverse_and_match_apply_symmetry():
    v = np.random.default_rng(0).normal(size=(5, 2))
    maps, pos = torch.zeros(5, 4, 6, 6), torch.rand(5, 2)
    for g in SYMMETRIES:
        np.testing.assert_array_equal(to_original_frame(g, to_symmetry_frame(g, v)), v)
        _, _, moved = apply_symmetry(g, maps, pos, torch.from_numpy(v))
        np.testing.assert_array_equal(to_symmetry_frame(g, v), moved.numpy())
    # the group average of any vector is 0: a constant cannot survive it
    b = np.array([[0.3, -0.7]])
    np.testing.assert_allclose(np.mean([to_original_frame(g, b) for g in SYMMETRIES], 0), 0.0,
                               atol=1e-15)  # fmt: skip


def test_bias_of_an_equivariant_field_plus_a_constant_is_the_constant():
    h = np.random.default_rng(1).normal(size=(40, 2))  # h(x), in the original frame
    b = np.array([-0.13, 0.04])
    outputs = np.stack([to_symmetry_frame(g, h) + b for g in SYMMETRIES])
    np.testing.assert_allclose(symmetry_bias(outputs), b, atol=1e-12)
    # a non-equivariant remainder with no constant part leaves the estimate at 0
    r = np.random.default_rng(2).normal(size=(8, 40, 2))
    r -= r.mean(axis=(0, 1))
    assert np.abs(symmetry_bias(np.stack([to_symmetry_frame(g, h) for g in SYMMETRIES]) + r)
                  ).max() < 1e-12  # fmt: skip
    with pytest.raises(ValueError, match=r"\(8, M, 2\)"):
        symmetry_bias(outputs[:4])


def test_a_constant_pushed_into_a_network_is_measured_and_removed(data_dir: Path):
    data = load_dataset(data_dir)
    samples = np.arange(len(data))
    p = policy()
    before = symmetry_bias(symmetric_outputs(p, data, samples))
    push = np.array([0.4, -0.25])
    with torch.no_grad():
        push_normalised = push / np.asarray(p.action_std)
        p.model.mlp[-1].bias += torch.as_tensor(push_normalised, dtype=torch.float32)
    pushed = symmetry_bias(symmetric_outputs(p, data, samples))
    np.testing.assert_allclose(pushed - before, push, atol=1e-5)
    remove_bias(p, pushed)
    np.testing.assert_allclose(symmetry_bias(symmetric_outputs(p, data, samples)), 0.0,
                               atol=1e-5)  # fmt: skip
    # the outputs moved by exactly the bias, in every symmetry's frame
    fresh = policy()
    shift = symmetric_outputs(p, data, samples[:2]) - symmetric_outputs(fresh, data, samples[:2])
    np.testing.assert_allclose(shift, np.broadcast_to(push - pushed, shift.shape), atol=1e-5)


def test_remove_bias_refuses_bad_values():
    for bad in (np.array([np.nan, 0.0]), np.zeros(3)):
        with pytest.raises(ValueError, match="2 finite velocities"):
            remove_bias(policy(), bad)


# --------------------------------------------------------------------------- closed loop, mirrored
def mirrored(field: ImportanceField, starts: np.ndarray) -> tuple[ImportanceField, np.ndarray]:
    """The world and starts flipped in x."""
    flipped = ImportanceField(field.values[::-1].copy(), field.resolution_m)
    return flipped, np.column_stack([field.size_m[0] - starts[:, 0], starts[:, 1]])


def x_flip(p: np.ndarray, width_m: float) -> np.ndarray:
    return np.column_stack([width_m - p[:, 0], p[:, 1]])


@pytest.fixture(scope="module")
def small_world() -> tuple[Scenario, ImportanceField, np.ndarray]:
    s = Scenario().replace(**{"world.size_m": 128.0, "world.num_features": 4,
                              "world.sigma_range_m": (8.0, 12.0), "robots.count": 6,
                              "sensor.fov_m": 16.0, "comm.range_m": 48.0,
                              "control.local_window_m": 64.0})  # fmt: skip
    world_rng, robots_rng = scenario_rngs(3)
    field = build_field(s, world_rng)
    return s, field, initial_positions(s, field, robots_rng)


@pytest.mark.parametrize("name", ["clairvoyant", "centralized-cvt", "decentralized-cvt"])
def test_cvt_controllers_fly_mirrored_paths_in_a_mirrored_world(name: str, small_world):
    """The run loop (sensing, graph, clamping, cost) and the CVT laws are symmetric: the mirror
    world's flight is the mirror of the world's, to float rounding."""
    s, field, starts = small_world
    m_field, m_starts = mirrored(field, starts)
    a = run_controller(make_controller(name, s, field), s, field, starts, 40)
    b = run_controller(make_controller(name, s, m_field), s, m_field, m_starts, 40)
    assert np.abs(a.final_positions_m - starts).max() > 5.0  # they moved
    np.testing.assert_allclose(x_flip(a.final_positions_m, 128.0), b.final_positions_m, atol=1e-9)
    np.testing.assert_allclose(a.normalized_cost, b.normalized_cost, atol=1e-12)


def test_group_averaged_network_is_equivariant_and_the_plain_one_is_not(data_dir: Path):
    data = load_dataset(data_dir)
    p = policy(4)
    p.action_mean = (0.4, -0.2)  # a mean must not survive the average either
    batch = collate(data, np.array([0]), np.asarray(p.action_mean), p.action_std)
    args = (batch.maps, batch.positions, batch.edge_index, batch.edge_weight)
    model = p.model.eval()
    e = group_averaged_velocities(p, model, *args)
    for g in SYMMETRIES:
        maps, pos, _ = apply_symmetry(g, batch.maps, batch.positions, torch.zeros(len(e), 2))
        moved = group_averaged_velocities(p, model, maps, pos, batch.edge_index,
                                          batch.edge_weight)  # fmt: skip
        np.testing.assert_allclose(moved, to_symmetry_frame(g, e), atol=1e-5)
    with torch.inference_mode():
        plain = p.to_velocity(model(*args)).double().numpy()
        flipped = apply_symmetry(2, batch.maps, batch.positions, torch.zeros(len(e), 2))
        plain_flipped = p.to_velocity(model(*flipped[:2], *args[2:])).double().numpy()
    assert np.abs(plain_flipped - to_symmetry_frame(2, plain)).max() > 1e-2


def test_lpac_averaged_over_the_symmetries_flies_mirrored_paths(small_world, tmp_path: Path):
    """The perception maps are built symmetrically, so an exactly equivariant network flies the
    mirror of its world's flight in the mirror world; the plain (untrained) network does not."""
    s, field, starts = small_world
    m_field, m_starts = mirrored(field, starts)
    path = tmp_path / "p.pt"
    p = policy(5)
    p.action_std = (100.0, 100.0)  # the untrained network's equivariant part is tiny: make it move
    save_policy(p, path)

    def fly(averaged: bool, world: ImportanceField, at: np.ndarray) -> np.ndarray:
        controller = make_controller(f"lpac:{path}", s, world)
        assert isinstance(controller, LPACController)
        controller.group_average = averaged
        return run_controller(controller, s, world, at, 15).final_positions_m

    a, b = fly(True, field, starts), fly(True, m_field, m_starts)
    assert np.abs(a - starts).max() > 1.0
    np.testing.assert_allclose(x_flip(a, 128.0), b, atol=1e-3)
    a, b = fly(False, field, starts), fly(False, m_field, m_starts)
    assert np.abs(x_flip(a, 128.0) - b).max() > 0.1
