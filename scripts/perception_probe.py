"""Diagnostic: does a policy drift because of what it has sensed, or in spite of it?

Flies a policy on the evaluation worlds of base seed SEED (as ``lpac-physics eval`` builds them,
default scenario) twice: as it is, and with its importance channel built from the whole true
field for every robot (as if each had sensed everything). It prints, for each, the mean
normalised cost at step 300 and at the end and the team's mean displacement over the run. If
the drift goes when everything is known, the network follows what it has not sensed (it runs
from its own sensed trail); if it stays, the cause is elsewhere. A probe, not a controller.

python scripts/perception_probe.py [--policy PATH] [--worlds 10] [--seed 2000] [--workers 2]
"""

from __future__ import annotations

import argparse
import dataclasses
from dataclasses import dataclass

import numpy as np

from lpac_physics.config import Scenario
from lpac_physics.control.observation import Observation
from lpac_physics.parallel import ProcessMap
from lpac_physics.sensing.sensed import SensedMaps
from lpac_physics.sim.registry import SHIPPED_POLICY, lpac_controller
from lpac_physics.sim.runner import run_controller
from lpac_physics.sim.worlds import build_field, initial_positions, scenario_rngs, world_seed

STEPS = 900


@dataclass(frozen=True)
class Task:
    policy: str
    knows_everything: bool
    seed: int


def fly(task: Task) -> tuple[float, float, float, float]:
    """(cost at step 300, final cost, mean x and y displacement in m) of one world."""
    scenario = Scenario().replace(seed=task.seed)
    world_rng, robots_rng = scenario_rngs(scenario.seed)
    field = build_field(scenario, world_rng)
    starts = initial_positions(scenario, field, robots_rng)
    controller = lpac_controller(task.policy, scenario)
    if task.knows_everything:
        everything = SensedMaps(field, len(starts))
        side = 4.0 * max(field.size_m)  # a square that covers the world from anywhere in it
        everything.sense_square(starts, side)
        policy_actions = controller.actions

        def actions(observation: Observation) -> np.ndarray:
            return policy_actions(dataclasses.replace(observation, sensed=everything))

        controller.actions = actions
    result = run_controller(controller, scenario, field, starts, STEPS)
    dx, dy = (result.final_positions_m - starts).mean(axis=0)
    cost = result.normalized_cost
    return float(cost[300]), float(cost[STEPS]), float(dx), float(dy)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--policy", default=str(SHIPPED_POLICY))
    parser.add_argument("--worlds", type=int, default=10)
    parser.add_argument("--seed", type=int, default=2000)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    for knows in (False, True):
        tasks = [Task(args.policy, knows, world_seed(args.seed, w)) for w in range(args.worlds)]
        done = dict(ProcessMap(args.workers)(fly, tasks))  # (index, result), any order
        r = np.array([done[w] for w in range(len(tasks))])
        what = "the whole field" if knows else "what it sensed"
        print(f"{args.policy} on {what}, {args.worlds} worlds of seed {args.seed}: mean cost at "
              f"step 300 {r[:, 0].mean():.4f}, final {r[:, 1].mean():.4f}; mean displacement "
              f"x {r[:, 2].mean():+.1f} m, y {r[:, 3].mean():+.1f} m; per world x "
              f"{np.round(r[:, 2]).astype(int).tolist()}")  # fmt: skip


if __name__ == "__main__":
    main()
