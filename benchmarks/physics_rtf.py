"""Real-time factor of the MuJoCo backend: simulated seconds per wall second.

For 8, 32 and 128 drones at the default rates (physics 500 Hz, low-level 250 Hz, control 5 Hz),
GPS on and camera footprints sensed into SensedMaps every control period, three loads:
  hover   zero commands at cruise altitude;
  moving  random 5 m/s commands, new every period;
  cvt     the decentralized CVT controller in the loop on the paper's 1024 m world (measured
          positions in, its velocity commands out, coverage cost on the true positions);
  lpac    the same with an LPAC policy (a freshly initialised network: the same cost per step
          as a trained one), torch on --torch-threads threads.
All through the run loop (``sim.runner``); takeoff and the first period (Numba kernels) are
not timed. Also prints the
MuJoCo model/data sizes and the max RSS.

python benchmarks/physics_rtf.py [--periods 50] [--drones 8 32 128] [--numba-threads 1]
                                 [--torch-threads 1] [--loads hover moving cvt lpac]

Numba threads default to 1: on the 2-core machine shared with other jobs, the coverage core's
parallel Voronoi kernel with 2 threads was measured at ~80 ms per call (a preempted thread holds
the barrier) against 0.8 ms with 1 thread; the physics backend itself is single-threaded.
"""

from __future__ import annotations

import argparse
import resource

import numba
import numpy as np

from lpac_physics.bench import StepClock
from lpac_physics.config import Scenario
from lpac_physics.control.observation import Observation
from lpac_physics.physics.swarm import MujocoSwarm
from lpac_physics.sim.registry import make_controller
from lpac_physics.sim.runner import run_controller
from lpac_physics.sim.worlds import build_field, scenario_rngs


def spread_starts(rng: np.random.Generator, n: int, size_m: float, gap_m: float) -> np.ndarray:
    """Uniform starts, redrawn until no two are closer than ``gap_m`` on either axis."""
    while True:
        p = rng.uniform(10.0, size_m - 10.0, (n, 2))
        d = np.abs(p[:, None] - p[None]).max(axis=2) + np.eye(n) * 1e9
        if d.min() >= gap_m:
            return p


class Hover:
    """Zero commands: the drones hold where they took off."""

    name = "hover"
    message_floats = 0
    converged = True

    def reset(self, observation: Observation) -> None:
        pass

    def actions(self, observation: Observation) -> np.ndarray:
        return np.zeros((len(observation.positions_m), 2))


class RandomHeadings:
    """5 m/s in a new random direction for every drone every period."""

    name = "moving"
    message_floats = 0
    converged = False

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng

    def reset(self, observation: Observation) -> None:
        pass

    def actions(self, observation: Observation) -> np.ndarray:
        angle = self.rng.uniform(0, 2 * np.pi, len(observation.positions_m))
        return 5.0 * np.column_stack([np.cos(angle), np.sin(angle)])


def fresh_lpac(scenario: Scenario):
    """An LPAC controller with an untrained network (torch is imported only for this load)."""
    import torch

    from lpac_physics.policy.lpac_controller import LPACController
    from lpac_physics.policy.model import LPAC
    from lpac_physics.policy.policy_file import Policy

    torch.manual_seed(0)
    c = scenario.control
    return LPACController(Policy(LPAC()), scenario.comm.range_m, c.max_speed_mps)


def run(load: str, n: int, periods: int, scenario: Scenario, field) -> tuple[float, MujocoSwarm]:
    """The run loop (``sim.runner``) on a MuJoCo swarm for ``periods`` timed periods after the
    first; the cost is scored only with a controller in the loop."""
    rng = np.random.default_rng(n)
    size = field.size_m
    starts = spread_starts(rng, n, size[0], 1.0)
    swarm = MujocoSwarm(starts, size, scenario.control.dt_s, scenario.control.max_speed_mps)
    controller = {"hover": lambda: Hover(), "moving": lambda: RandomHeadings(rng),
                  "cvt": lambda: make_controller("decentralized-cvt", scenario, field),
                  "lpac": lambda: fresh_lpac(scenario)}[load]()  # fmt: skip
    clock = StepClock()
    run_controller(controller, scenario, field, None, periods + 1, observers=(clock,),
                   backend=swarm, scored=load in ("cvt", "lpac"))  # fmt: skip
    return clock.real_time_factor(), swarm


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--periods", type=int, default=50, help="timed control periods")
    parser.add_argument("--drones", type=int, nargs="+", default=[8, 32, 128])
    parser.add_argument("--numba-threads", type=int, default=1)
    parser.add_argument("--torch-threads", type=int, default=1)
    parser.add_argument("--loads", nargs="+", default=["hover", "moving", "cvt", "lpac"],
                        choices=["hover", "moving", "cvt", "lpac"])  # fmt: skip
    args = parser.parse_args()
    numba.set_num_threads(args.numba_threads)
    if "lpac" in args.loads:
        import torch

        torch.set_num_threads(args.torch_threads)
    print(f"numba threads {numba.get_num_threads()}, torch threads {args.torch_threads}, "
          f"periods {args.periods}")  # fmt: skip
    scenario = Scenario()
    field = build_field(scenario, scenario_rngs(scenario.seed)[0])
    MujocoSwarm(np.array([[5.0, 5.0]]), (20.0, 20.0), 0.2, 5.0).step(np.zeros((1, 2)))  # JIT
    print(f"{'drones':>6} {'load':>7} {'RTF':>8} {'ms/period':>10} {'events':>6} "
          f"{'collisions':>10}")  # fmt: skip
    for n in args.drones:
        for load in args.loads:
            rtf, swarm = run(load, n, args.periods, scenario, field)
            print(f"{n:>6} {load:>7} {rtf:>7.1f}x {1e3 * swarm.dt_s / rtf:>10.2f} "
                  f"{len(swarm.events):>6} {swarm.collisions:>10}")  # fmt: skip
        mib = 2.0**20
        print(f"{'':>6} MuJoCo model {swarm.model.nbuffer / mib:.2f} MiB, data "
              f"{(swarm.data.nbuffer + swarm.data.narena) / mib:.2f} MiB (arena "
              f"{swarm.data.narena / mib:.1f} MiB)")  # fmt: skip
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"process max RSS {rss:.1f} MiB")


if __name__ == "__main__":
    main()
