"""Diagnostic: is a policy's east-west drift in its inputs or in the network itself?

For each evaluation world of base seed SEED (as ``lpac-physics eval`` builds them, default
scenario) it flies the policy on the world and on its mirror image (field and starts flipped in
x), once with the network as it is and once averaged over the square's 8 symmetries at run time
(``LPACController(group_average=True)``), which is exactly equivariant. It prints, per flight,
the largest difference at step 0 between the mirrored world's maps and the flipped maps of the
world (0 if the perception pipeline is symmetric), the same for the commands, the team's mean
displacement and the final normalised cost. A symmetric pipeline with an equivariant network
flies mirrored paths; a drift that keeps its direction in the mirror world comes from the
network.

``--average-only`` flies only the averaged network on the worlds themselves and prints its
mean final cost (8 network passes per step: 10 worlds took 50 min on 2 cores, against 4 min
for the plain policy). A probe, not a controller.

python scripts/mirror_probe.py [--policy PATH] [--worlds 1] [--seed 2000] [--average-only]
    [--workers 2]
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass

import numpy as np
import torch

from lpac_physics.config import Scenario
from lpac_physics.control.observation import Observation
from lpac_physics.parallel import ProcessMap
from lpac_physics.policy.lpac_controller import LPACController
from lpac_physics.policy.symmetry import apply_symmetry
from lpac_physics.sim.registry import SHIPPED_POLICY, lpac_controller
from lpac_physics.sim.runner import run_controller
from lpac_physics.sim.worlds import build_field, initial_positions, scenario_rngs, world_seed
from lpac_physics.world.field import ImportanceField

STEPS = 900
X_FLIP = 2  # apply_symmetry's index of the flip in x


@dataclass(frozen=True)
class Task:
    policy: str
    seed: int
    mirrored: bool
    averaged: bool


@dataclass(frozen=True)
class Flight:
    maps0: np.ndarray  # (N, 4, S, S) the maps at step 0
    u0: np.ndarray  # (N, 2) the commands at step 0
    displacement_m: np.ndarray  # (2,) the team's mean displacement
    final_cost: float


def fly(task: Task) -> Flight:
    scenario = Scenario().replace(seed=task.seed)
    world_rng, robots_rng = scenario_rngs(scenario.seed)
    field = build_field(scenario, world_rng)
    starts = initial_positions(scenario, field, robots_rng)
    if task.mirrored:
        field = ImportanceField(field.values[::-1].copy(), field.resolution_m)
        starts = np.column_stack([field.size_m[0] - starts[:, 0], starts[:, 1]])
    controller = lpac_controller(task.policy, scenario)
    assert isinstance(controller, LPACController)
    controller.group_average = task.averaged
    first: list[tuple[np.ndarray, np.ndarray]] = []
    policy_actions = controller.actions

    def actions(observation: Observation) -> np.ndarray:
        u = policy_actions(observation)
        if observation.step == 0:
            assert controller._builder is not None
            p = observation.positions_m
            maps = controller._builder.build(observation.sensed, p, observation.graph,
                                             centres_m=observation.map_centres_m)  # fmt: skip
            first.append((maps, u))
        return u

    controller.actions = actions  # type: ignore[method-assign]
    result = run_controller(controller, scenario, field, starts, STEPS)
    maps0, u0 = first[0]
    return Flight(maps0, u0, (result.final_positions_m - starts).mean(axis=0),
                  float(result.normalized_cost[STEPS]))  # fmt: skip


def x_mirror(maps: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Maps and commands of a world as they should be in its x mirror image (symmetry 2)."""
    zero = torch.zeros(len(u), 2, dtype=torch.float64)
    m, _, v = apply_symmetry(X_FLIP, torch.from_numpy(maps), zero, torch.from_numpy(u))
    return m.numpy(), v.numpy()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--policy", default=str(SHIPPED_POLICY))
    parser.add_argument("--worlds", type=int, default=1)
    parser.add_argument("--seed", type=int, default=2000)
    parser.add_argument("--average-only", action="store_true")
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    seeds = [world_seed(args.seed, w) for w in range(args.worlds)]
    if args.average_only:
        tasks = [Task(args.policy, s, False, True) for s in seeds]
    else:
        tasks = [Task(args.policy, s, m, a) for s in seeds for a in (False, True)
                 for m in (False, True)]  # fmt: skip
    done = dict(ProcessMap(args.workers)(fly, tasks))  # (index, result), any order
    if args.average_only:
        finals = np.array([done[k].final_cost for k in range(len(tasks))])
        dx = [int(round(done[k].displacement_m[0])) for k in range(len(tasks))]
        print(f"{args.policy} averaged over the 8 symmetries, {args.worlds} worlds of seed "
              f"{args.seed}: mean final cost {finals.mean():.4f}; per world "
              f"{np.round(finals, 3).tolist()}; mean x displacement per world {dx}")  # fmt: skip
        return
    for k in range(0, len(tasks), 2):
        world, mirror = done[k], done[k + 1]
        maps, u = x_mirror(world.maps0, world.u0)
        what = "averaged over the 8 symmetries" if tasks[k].averaged else "as it is"
        print(f"world seed {tasks[k].seed}, network {what}: step 0 |maps| mismatch "
              f"{np.abs(maps - mirror.maps0).max():.2e}, |commands| mismatch "
              f"{np.abs(u - mirror.u0).max():.2e} m/s; mean displacement "
              f"{np.round(world.displacement_m, 1).tolist()} m in the world, "
              f"{np.round(mirror.displacement_m, 1).tolist()} m in its mirror; final cost "
              f"{world.final_cost:.3f} and {mirror.final_cost:.3f}")  # fmt: skip


if __name__ == "__main__":
    main()
