"""Diagnostic: how much of a policy's late drift is its small commands near rest.

Flies a policy on the evaluation worlds of base seed SEED (as ``lpac-physics eval`` builds them,
default scenario) with every command slower than THRESHOLD m/s set to 0, and prints the mean
normalised cost at step 300 and at the end. This is a probe, not a controller: the shipped
policy is evaluated without it.

python scripts/deadband_probe.py [--policy PATH] [--threshold 0.5] [--worlds 10] [--seed 2000]
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass

import numpy as np

from lpac_physics.config import Scenario
from lpac_physics.parallel import ProcessMap
from lpac_physics.sim.observation import Observation
from lpac_physics.sim.registry import SHIPPED_POLICY, lpac_controller
from lpac_physics.sim.runner import run_controller
from lpac_physics.world.build import build_field, initial_positions, scenario_rngs, world_seed

STEPS = 900


@dataclass(frozen=True)
class Task:
    policy: str
    threshold_mps: float
    seed: int


def fly(task: Task) -> tuple[float, float]:
    """(cost at step 300, final cost) of one world."""
    scenario = Scenario().replace(seed=task.seed)
    world_rng, robots_rng = scenario_rngs(scenario.seed)
    field = build_field(scenario, world_rng)
    starts = initial_positions(scenario, field, robots_rng)
    controller = lpac_controller(task.policy, scenario)
    policy_actions = controller.actions

    def actions(observation: Observation) -> np.ndarray:
        u = policy_actions(observation)
        u[np.linalg.norm(u, axis=1) < task.threshold_mps] = 0.0
        return u

    controller.actions = actions
    cost = run_controller(controller, scenario, field, starts, STEPS).normalized_cost
    return float(cost[300]), float(cost[STEPS])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--policy", default=str(SHIPPED_POLICY))
    parser.add_argument("--threshold", type=float, default=0.5, help="m/s")
    parser.add_argument("--worlds", type=int, default=10)
    parser.add_argument("--seed", type=int, default=2000)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    tasks = [Task(args.policy, args.threshold, world_seed(args.seed, w))
             for w in range(args.worlds)]  # fmt: skip
    costs = np.array([c for _, c in ProcessMap(args.workers)(fly, tasks)])
    print(f"{args.policy}, commands below {args.threshold} m/s set to 0, {args.worlds} worlds "
          f"of seed {args.seed}: mean cost at step 300 {costs[:, 0].mean():.4f}, "
          f"final {costs[:, 1].mean():.4f}")  # fmt: skip


if __name__ == "__main__":
    main()
