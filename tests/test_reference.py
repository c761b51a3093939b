"""Against the paper's reference implementation: its seed-0 instance in tests/data (README)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from golden import REFERENCE_SEED0

from lpac_physics.config import Scenario
from lpac_physics.coverage.voronoi import coverage_cost
from lpac_physics.sim.registry import make_controller
from lpac_physics.sim.runner import run_controller
from lpac_physics.world.field import ImportanceField

REF = REFERENCE_SEED0
NAMES = {
    "clairvoyant": "ClairvoyantCVT",
    "centralized-cvt": "CentralizedCVT",
    "decentralized-cvt": "DecentralizedCVT",
}


@pytest.fixture(scope="module")
def field() -> ImportanceField:
    return ImportanceField(np.load(REF / "world_map.npz")["world_map"])


@pytest.fixture(scope="module")
def starts() -> np.ndarray:
    return np.loadtxt(REF / "instance.pos")


def test_initial_cost_equals_reference_j0(field, starts):
    j0 = json.loads((REF / "instance.json").read_text())["J0"]
    assert coverage_cost(field, starts) == pytest.approx(j0, rel=1e-12)


@pytest.mark.parametrize("name", NAMES.values())
def test_final_positions_score_to_the_curves_last_value(field, starts, name):
    final = np.loadtxt(REF / f"final_pos_{name}.csv", delimiter=",")
    curve = np.loadtxt(REF / f"curve_{name}.csv")
    # the curve file has 8 decimals: 1e-6 relative is what the reference's README promises
    got = coverage_cost(field, final) / coverage_cost(field, starts)
    assert got == pytest.approx(curve[-1], rel=1e-6)


@pytest.fixture(scope="module")
def runs(field, starts):
    scenario = Scenario()
    return {
        name: run_controller(make_controller(name, scenario, field), scenario, field, starts, 900)
        for name in NAMES
    }


def test_clairvoyant_curve_matches_every_step(runs):
    ref = np.loadtxt(REF / "curve_ClairvoyantCVT.csv")
    got = runs["clairvoyant"].normalized_cost
    assert got.shape == ref.shape == (901,)
    # measured 7.7e-5 at worst (step 136); the bound is 1e-3
    assert np.abs(got - ref).max() < 1e-3


def test_decentralized_curve_matches(runs):
    ref = np.loadtxt(REF / "curve_DecentralizedCVT.csv")
    got = runs["decentralized-cvt"].normalized_cost
    # measured 1.4e-4 at worst; the README expects shape and final value to match roughly
    assert np.abs(got - ref).max() < 1e-3
    assert got[-1] == pytest.approx(ref[-1], abs=1e-3)


def test_centralized_curve_matches_roughly(runs):
    ref = np.loadtxt(REF / "curve_CentralizedCVT.csv")
    got = runs["centralized-cvt"].normalized_cost
    # measured 5.4e-3 at worst (step 200), final 0.7168 vs 0.7222: sensitive to the reference's
    # oscillation freeze and sensor window, as its README warns
    assert np.abs(got - ref).max() < 0.01
    assert got[-1] == pytest.approx(ref[-1], abs=0.01)


def test_ordering_of_the_baselines(runs):
    final = {name: r.normalized_cost[-1] for name, r in runs.items()}
    assert final["clairvoyant"] < final["centralized-cvt"] < final["decentralized-cvt"]
    observed = runs["centralized-cvt"].observed_fraction
    assert np.all(np.diff(observed) >= 0)
