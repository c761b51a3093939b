"""The PettingZoo environment's cost over the plain run loop, at the paper's setting.

One world (1024 m, 32 robots, 32 features), ``--steps`` control steps, single-threaded, the
shipped LPAC policy flying: (a) ``run_controller`` with the LPAC controller, the plain run loop;
(b) the environment stepped by ``LPACAgents`` acting from the agents' observations (the env
builds every agent's maps, the policy reads them back). Rounds alternate (a) and (b), since
this machine's speed drifts; the figure is the median over rounds of (b) / (a), and the env's
extra time per step.

python benchmarks/env_step.py [--steps 100] [--rounds 5]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("NUMBA_NUM_THREADS", "1")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()

    import torch

    torch.set_num_threads(1)
    from lpac_physics.config import Scenario
    from lpac_physics.envs import LPACAgents, parallel_env
    from lpac_physics.sim.registry import make_controller
    from lpac_physics.sim.runner import run_controller
    from lpac_physics.sim.worlds import build_field, initial_positions, scenario_rngs

    scenario = Scenario().replace(**{"run.steps": args.steps})
    world_rng, robots_rng = scenario_rngs(scenario.seed)
    field = build_field(scenario, world_rng)
    starts = initial_positions(scenario, field, robots_rng)
    env = parallel_env(scenario)
    agents = LPACAgents(env)

    def plain() -> float:
        start = time.perf_counter()
        run_controller(make_controller("lpac", scenario, field), scenario, field, starts,
                       args.steps)  # fmt: skip
        return time.perf_counter() - start

    def stepped() -> float:
        start = time.perf_counter()
        obs, _ = env.reset(seed=scenario.seed)
        while env.agents:
            obs, *_ = env.step(agents(obs))
        return time.perf_counter() - start

    plain(), stepped()  # warm: Numba's compilation, the policy's first pass
    ratios, extra = [], []
    for _ in range(args.rounds):
        a, b = plain(), stepped()
        ratios.append(b / a)
        extra.append((b - a) / args.steps * 1e3)
    print(f"env / run loop: {statistics.median(ratios):.3f} (rounds {min(ratios):.3f}-"
          f"{max(ratios):.3f}); extra per step {statistics.median(extra):+.2f} ms "
          f"({args.steps} steps, {args.rounds} rounds)")  # fmt: skip


if __name__ == "__main__":
    main()
