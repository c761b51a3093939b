"""The symmetry bias of a network (``policy.equivariance``): exact on synthetic outputs, additive
in a constant pushed into a real network, and removed by ``remove_bias``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from lpac_physics.config import Scenario
from lpac_physics.policy.batching import apply_symmetry
from lpac_physics.policy.dataset import GenerationSpec, generate, load_dataset
from lpac_physics.policy.equivariance import (
    SYMMETRIES,
    remove_bias,
    symmetric_outputs,
    symmetry_bias,
    to_original_frame,
    to_symmetry_frame,
)
from lpac_physics.policy.model import LPAC, LPACConfig
from lpac_physics.policy.policy_file import Policy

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
        p.model.mlp[-1].bias += torch.as_tensor(push / p.action_std, dtype=torch.float32)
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
