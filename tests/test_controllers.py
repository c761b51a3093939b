"""Control law, kinematic backend, CVT controllers and the run loop."""

from __future__ import annotations

import numpy as np
import pytest

from lpac_physics.config import Scenario
from lpac_physics.control.control_law import GoalSeekingLaw
from lpac_physics.sim.experiment import run_scenario
from lpac_physics.sim.kinematic import EDGE_MARGIN_M, KinematicSwarm
from lpac_physics.sim.registry import make_controller
from lpac_physics.sim.runner import run_controller
from lpac_physics.world.field import ImportanceField


def small(**changes) -> Scenario:
    base = {
        "world.size_m": 128.0,
        "world.num_features": 4,
        "world.sigma_range_m": (8.0, 12.0),
        "robots.count": 6,
        "sensor.fov_m": 16.0,
        "comm.range_m": 48.0,
        "control.local_window_m": 64.0,
        "run.steps": 60,
    }
    base.update(changes)
    return Scenario().replace(**base)


def test_law_saturates_and_arrives_in_one_step():
    law = GoalSeekingLaw(max_speed_mps=5.0, dt_s=0.2)
    law.reset(2)
    p = np.array([[0.0, 0.0], [10.0, 10.0]])
    g = np.array([[30.0, 40.0], [10.3, 10.4]])
    u = law(p, g)
    assert np.linalg.norm(u[0]) == pytest.approx(5.0)
    np.testing.assert_allclose(u[0] / 5.0, [0.6, 0.8])
    np.testing.assert_allclose(p[1] + u[1] * 0.2, g[1])  # 0.5 m away: one step


def test_law_freezes_a_robot_that_stopped():
    law = GoalSeekingLaw(max_speed_mps=5.0, dt_s=0.2, freeze_oscillating=True)
    law.reset(1)
    p = np.array([[1.0, 1.0]])
    g = np.array([[5.0, 1.0]])
    # the window is the last min(6, seen - 1) positions: 3 equal ones are first seen on call 4
    for _ in range(3):
        assert np.any(law(p, g) != 0)
    assert np.all(law(p, g) == 0)
    free = GoalSeekingLaw(max_speed_mps=5.0, dt_s=0.2, freeze_oscillating=False)
    free.reset(1)
    assert all(np.any(free(p, g) != 0) for _ in range(5))


def test_kinematic_clamps_and_rejects_bad_commands():
    swarm = KinematicSwarm(np.array([[1.0, 1.0], [50.0, 50.0]]), (100.0, 100.0), 0.2, 5.0)
    swarm.step(np.array([[-100.0, 0.0], [0.0, 3.0]]))
    p = swarm.true_positions_m
    assert p[0, 0] == pytest.approx(EDGE_MARGIN_M)  # speed capped to 5 -> 1 m; clamped at 0
    assert p[1, 1] == pytest.approx(50.6)
    with pytest.raises(ValueError, match="robot 1 is not finite"):
        swarm.step(np.array([[0.0, 0.0], [np.nan, 0.0]]))
    with pytest.raises(ValueError, match="shape"):
        swarm.step(np.zeros((3, 2)))
    np.testing.assert_array_equal(swarm.true_positions_m, p)  # nothing moved


def test_same_seed_same_curves_bit_for_bit():
    a = run_scenario(small(seed=7))
    b = run_scenario(small(seed=7))
    c = run_scenario(small(seed=8))
    for ra, rb in zip(a, b, strict=True):
        np.testing.assert_array_equal(ra.normalized_cost, rb.normalized_cost)
        np.testing.assert_array_equal(ra.final_positions_m, rb.final_positions_m)
    assert not np.array_equal(a[0].normalized_cost, c[0].normalized_cost)


@pytest.mark.parametrize("name", ["clairvoyant", "centralized-cvt", "decentralized-cvt"])
def test_cost_decreases_and_robots_stay_inside(name):
    s = small()
    (result,) = run_scenario(s.replace(**{"run.controllers": (name,)}))
    assert result.normalized_cost[0] == 1.0
    assert result.normalized_cost[-1] < 1.0
    p = result.final_positions_m
    assert np.all((p >= 0) & (p <= 128.0))
    if name == "clairvoyant":  # the expert never increases the cost (Lloyd descent)
        assert np.all(np.diff(result.normalized_cost) <= 1e-9)


@pytest.mark.parametrize("name", ["clairvoyant", "centralized-cvt", "decentralized-cvt"])
def test_degenerate_worlds_give_no_nan(name):
    s = small(**{"run.steps": 20, "robots.count": 4})
    zero = ImportanceField(np.zeros((128, 128)))
    same = np.full((4, 2), 64.0)
    for field, starts in [
        (zero, np.random.default_rng(0).uniform(0, 128, (4, 2))),
        (ImportanceField(np.random.default_rng(1).random((128, 128))), same),
        (ImportanceField(np.ones((128, 128))), np.array([[3.0, 5.0]])),
    ]:
        scenario = s.replace(**{"robots.count": len(starts)})
        r = run_controller(make_controller(name, scenario, field), scenario, field, starts, 20)
        assert np.all(np.isfinite(r.normalized_cost))
        assert np.all(np.isfinite(r.final_positions_m))


def test_one_robot_on_uniform_field_goes_to_the_centre():
    s = small(**{"robots.count": 1, "run.steps": 200})
    field = ImportanceField(np.ones((128, 128)))
    ctrl = make_controller("clairvoyant", s, field)
    r = run_controller(ctrl, s, field, np.array([[10.0, 20.0]]), 200)
    np.testing.assert_allclose(r.final_positions_m[0], [64.0, 64.0], atol=1e-9)
    assert r.converged_step is not None


def test_initial_positions_outside_the_world_are_rejected():
    s = small()
    field = ImportanceField(np.ones((128, 128)))
    with pytest.raises(ValueError, match=r"initial positions\[1\].*outside the world"):
        run_controller(
            make_controller("clairvoyant", s, field), s, field, np.array([[1, 1], [200, 5]]), 5
        )
