"""The CVT law's oscillation freeze on noisy positions (GPS fixes, flying drones): it fires for a
robot that has stopped or cycles, not for one commanded at speed, and on MuJoCo D-CVT drones
freeze as the points do. Exact positions keep the reference's test (tests/test_reference.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from lpac_physics.config import Scenario, load_scenario, position_noise_m
from lpac_physics.control.control_law import GoalSeekingLaw
from lpac_physics.sim.registry import make_controller
from lpac_physics.sim.runner import run_controller
from lpac_physics.sim.worlds import build_field, initial_positions, scenario_rngs

ROOT = Path(__file__).resolve().parents[1]
SIGMA = 0.5  # m, the default GPS white noise


def law_with(noise: float) -> GoalSeekingLaw:
    law = GoalSeekingLaw(5.0, 0.2, freeze_oscillating=True, position_noise_m=noise)
    law.reset(1)
    return law


def frozen_at(law: GoalSeekingLaw, goal_of, steps: int = 40, noise: float = SIGMA,
              follow: float = 1.0, seed: int = 0) -> int | None:  # fmt: skip
    """The call at which a robot is first frozen: it starts at (50, 50), its fixes carry white
    noise, ``goal_of(k, p)`` is its goal at call k, and it moves by ``follow`` x its command."""
    rng = np.random.default_rng(seed)
    p = np.array([[50.0, 50.0]])
    for k in range(steps):
        u = law(p + noise * rng.standard_normal((1, 2)), goal_of(k, p))
        if not law.moving[0]:
            return k
        p = p + follow * u * 0.2
    return None


def at_goal(k: int, p: np.ndarray) -> np.ndarray:
    return np.array([[50.0, 50.0]])


def test_a_robot_on_its_goal_with_noisy_fixes_freezes_and_stays_frozen():
    # the reference's test (noise 0) never fires on fixes scattered by 0.5 m: the old behaviour
    assert frozen_at(law_with(0.0), at_goal) is None
    law = law_with(SIGMA)
    first = frozen_at(law, at_goal)
    print(f"robot at its goal frozen at call {first}")
    assert first is not None and first <= 20
    rng = np.random.default_rng(9)
    for _ in range(30):  # frozen for good: its commanded path no longer moves
        assert not np.any(law(50.0 + SIGMA * rng.standard_normal((1, 2)), at_goal(0, None)))


def test_a_robot_commanded_at_speed_never_freezes_on_noisy_fixes():
    # towards a goal 500 m away at 2.6 m/s (a drone lagging its 5 m/s commands) with the
    # default GPS, and at 5 m/s with 5 m of noise (the paper's smallest noise study)
    def far(k: int, p: np.ndarray) -> np.ndarray:
        return np.array([[550.0, 50.0]])

    assert frozen_at(law_with(SIGMA), far, 60, SIGMA, follow=2.6 / 5.0) is None
    assert frozen_at(law_with(5.0), far, 60, 5.0) is None


def test_a_robot_cycling_between_two_goals_freezes():
    # the D-CVT pattern: the goal flips each step and the commands undo each other
    def flipping(k: int, p: np.ndarray) -> np.ndarray:
        return p + ([3.0, 0.0] if k % 2 == 0 else [-3.0, 0.0])

    assert frozen_at(law_with(0.0), flipping, 12, follow=0.8) is None
    k = frozen_at(law_with(SIGMA), flipping, 12, follow=0.8)
    print(f"cycling robot frozen at call {k}")
    assert k is not None and k <= 6


def test_only_d_cvt_gets_the_noise_of_the_mujoco_gps():
    assert position_noise_m(Scenario()) == 0.0
    mujoco = Scenario().replace(**{"run.backend": "mujoco", "physics.gps_noise_sigma_m": 5.0,
                                   "world.size_m": 64.0, "robots.count": 2})  # fmt: skip
    assert position_noise_m(mujoco) == 5.0
    field = build_field(mujoco, scenario_rngs(0)[0])
    noise = {n: make_controller(n, mujoco, field).law.position_noise_m
             for n in ("clairvoyant", "centralized-cvt", "decentralized-cvt")}  # fmt: skip
    assert noise == {"clairvoyant": 0.0, "centralized-cvt": 0.0, "decentralized-cvt": 5.0}
    with pytest.raises(ValueError, match="position_noise_m"):
        GoalSeekingLaw(5.0, 0.2, position_noise_m=-1.0)


def test_decentralized_cvt_drones_freeze_on_mujoco_with_the_default_gps():
    # px4-demo (250 m, 8 drones), default GPS, 300 steps. With the reference's test alone no
    # drone ever froze: over the last 50 steps commands averaged 4.8 m/s and the drones
    # 2.2 m/s, cycling after goals that jump as they move (final cost 0.583)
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
          f"steps, all from step {result.converged_step}, final cost "
          f"{result.normalized_cost[-1]:.4f}")  # fmt: skip
    assert frozen.sum() >= 6 and result.converged_step is not None
    assert result.events == ()
