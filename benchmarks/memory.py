"""Memory of a 900-step D-CVT run at the paper's setting (32 robots, 1024 x 1024).

python benchmarks/memory.py
"""

from __future__ import annotations

import resource

from lpac_physics.config import Scenario
from lpac_physics.sensing.sensed import SensedMaps
from lpac_physics.sim.registry import make_controller
from lpac_physics.sim.runner import run_controller
from lpac_physics.sim.worlds import build_field, initial_positions, scenario_rngs


def main() -> None:
    scenario = Scenario()
    world_rng, robots_rng = scenario_rngs(scenario.seed)
    field = build_field(scenario, world_rng)
    starts = initial_positions(scenario, field, robots_rng)
    created: list[SensedMaps] = []
    original = SensedMaps.__init__

    def spy(self, *args, **kwargs):  # keep a handle on the run's sensed maps
        original(self, *args, **kwargs)
        created.append(self)

    SensedMaps.__init__ = spy  # type: ignore[method-assign]
    try:
        controller = make_controller("decentralized-cvt", scenario, field)
        run_controller(controller, scenario, field, starts, scenario.run.steps)
    finally:
        SensedMaps.__init__ = original  # type: ignore[method-assign]
    sensed = created[-1]
    mib = 2.0**20
    print(f"field values       {field.values.nbytes / mib:8.2f} MiB")
    print(f"field prefix sums  {field.moments.nbytes / mib:8.2f} MiB")
    print(f"sensed sets        {sensed.nbytes / mib:8.2f} MiB (runs per column: "
          f"robots {sensed.robots.runs.shape[2]}, union {sensed.union.runs.shape[2]})")  # fmt: skip
    dense = (sensed.num_robots + 1) * field.values.size / mib
    print(f"as dense bool maps {dense:8.2f} MiB")
    print(
        f"process max RSS    {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:8.1f} MiB"
    )


if __name__ == "__main__":
    main()
