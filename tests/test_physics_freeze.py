"""The CVT law's oscillation freeze on noisy positions (GPS fixes, flying drones): it fires for a
robot that has stopped or cycles, not for one commanded at speed, and on MuJoCo D-CVT drones
freeze as the points do. Exact positions keep the reference's test (tests/test_reference.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from lpac_physics.config import Scenario, load_scenario, position_noise_m
from lpac_physics.coverage.control_law import GoalSeekingLaw
from lpac_physics.sim.registry import make_controller
from lpac_physics.sim.runner import run_controller
from lpac_physics.world.build import build_field, initial_positions, scenario_rngs

ROOT = Path(__file__).resolve().parents[1]
SIGMA = 0.5  # m, the default GPS white noise


def noisy_law(noise: float = SIGMA, path_cycles: bool = True) -> GoalSeekingLaw:
    law = GoalSeekingLaw(5.0, 0.2, True, position_noise_m=noise, path_cycles=path_cycles)
    law.reset(1)
    return law


def test_a_robot_on_its_goal_with_noisy_fixes_freezes_and_stays_frozen():
    # the reference's test (noise 0) never fires on fixes scattered by 0.5 m: the old behaviour
    rng = np.random.default_rng(0)
    goal = np.array([[50.0, 50.0]])
    fixes = goal + SIGMA * rng.standard_normal((40, 1, 2))
    exact = GoalSeekingLaw(5.0, 0.2)
    exact.reset(1)
    assert all(np.any(exact(f, goal) != 0) for f in fixes)
    law = noisy_law()
    moving = [bool(np.any(law(f, goal) != 0)) for f in fixes]
    first = moving.index(False)
    print(f"frozen from call {first + 1} on")
    assert first <= 6 and not any(moving[first:])


def test_a_robot_commanded_at_speed_never_freezes_on_noisy_fixes():
    # fixes of a robot flying at 2.6 m/s towards a goal 500 m away, and of one at 5 m/s with a
    # 5 m GPS (the paper's smallest noise study): the commanded path runs on, the goal is far
    rng = np.random.default_rng(1)
    goal = np.array([[600.0, 50.0]])
    for speed, noise in ((2.6, SIGMA), (5.0, 5.0)):
        law = noisy_law(noise)
        t = 0.2 * np.arange(60)
        truth = np.column_stack([50.0 + speed * t, np.full_like(t, 50.0)])
        for p in truth + noise * rng.standard_normal(truth.shape):
            law(p[None], goal)
            assert law.moving[0], (speed, noise)


def cycle_frozen_at(law: GoalSeekingLaw) -> int | None:
    """The call at which a robot whose goal flips 3 m either side each step is frozen."""
    p = np.array([[50.0, 50.0]])
    rng = np.random.default_rng(2)
    for k in range(12):
        goal = p + ([3.0, 0.0] if k % 2 == 0 else [-3.0, 0.0])
        u = law(p + SIGMA * rng.standard_normal((1, 2)), goal)
        if not law.moving[0]:
            return k
        p = p + 0.8 * u * 0.2  # a drone that lags its commands
    return None


def test_a_robot_cycling_between_two_goals_freezes():
    # the D-CVT pattern: the goal flips each step and the commands undo each other; without the
    # commanded-path test (Clairvoyant's and C-CVT's law) it goes on
    assert cycle_frozen_at(noisy_law(path_cycles=False)) is None
    frozen_at = cycle_frozen_at(noisy_law())
    print(f"cycling robot frozen at call {frozen_at}")
    assert frozen_at is not None and frozen_at <= 6


def test_position_noise_is_zero_for_points_and_the_gps_on_mujoco():
    assert position_noise_m(Scenario()) == 0.0
    mujoco = Scenario().replace(**{"run.backend": "mujoco", "physics.gps_noise_sigma_m": 5.0})
    assert position_noise_m(mujoco) == 5.0
    with pytest.raises(ValueError, match="position_noise_m"):
        GoalSeekingLaw(5.0, 0.2, position_noise_m=-1.0)


def test_decentralized_cvt_drones_freeze_on_mujoco_with_the_default_gps():
    # px4-demo (250 m, 8 drones), default GPS, 300 steps. With the reference's test alone no
    # drone ever froze: measured over the last 50 steps 0 of 8 drones were still, commands
    # averaged 4.8 m/s and the drones 2.3 m/s, cycling after goals that jump as they move
    scenario = load_scenario(ROOT / "scenarios" / "px4-demo.toml")
    world_rng, robots_rng = scenario_rngs(scenario.seed)
    field = build_field(scenario, world_rng)
    starts = initial_positions(scenario, field, robots_rng)
    controller = make_controller("decentralized-cvt", scenario, field)
    still = []
    actions = controller.actions

    def recorded(obs):
        u = actions(obs)
        still.append(~controller.law.moving)
        return u

    controller.actions = recorded
    result = run_controller(controller, scenario, field, starts, 300)
    frozen = np.array(still)[-50:].all(axis=0)
    print(f"D-CVT on MuJoCo, default GPS: {frozen.sum()} of 8 drones frozen over the last 50 "
          f"steps, final cost {result.normalized_cost[-1]:.4f}")  # fmt: skip
    assert frozen.sum() >= 4
    assert result.events == ()
