"""Timings of the core at the paper's setting, and how a control step scales.

``lpac-physics bench [--json]`` and ``lpac-physics bench --scaling``; figures go to BENCHMARKS.md.
A "step" is one step of the run loop (``sim.runner``) without the cost metric: the kinematic move,
the sensors' update, the communication graph and the controller's actions for all robots.
"""

from __future__ import annotations

import time

import numpy as np

from lpac_physics.config import Scenario
from lpac_physics.coverage.voronoi import coverage_cost
from lpac_physics.sensing.sensed import SensedMaps
from lpac_physics.sim.kinematic import KinematicSwarm
from lpac_physics.sim.registry import make_controller
from lpac_physics.sim.runner import ControllerResult, RunStart, StepState, run_controller
from lpac_physics.sim.worlds import build_field, initial_positions, scenario_rngs
from lpac_physics.world.field import ImportanceField

STEP_KEYS = {
    "clairvoyant": "ms_step_clairvoyant",
    "centralized-cvt": "ms_step_centralized",
    "decentralized-cvt": "ms_step_decentralized",
}


def median_ms(fn, repeats: int) -> float:
    """Median wall time of ``fn()`` in ms over ``repeats`` calls, after one untimed call."""
    fn()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return 1e3 * float(np.median(times))


class StepClock:
    """A ``StepObserver`` that notes when (wall ``times``, simulated ``sim_times``) the run
    loop reaches each step, and keeps the run's live ``sensed`` maps."""

    def __init__(self) -> None:
        self.times: list[float] = []
        self.sim_times: list[float] = []
        self.sensed: SensedMaps | None = None

    def on_start(self, run: RunStart) -> None:
        pass

    def on_step(self, state: StepState) -> None:
        self.times.append(time.perf_counter())
        self.sim_times.append(state.time_s)
        self.sensed = state.sensed

    def real_time_factor(self, skip: int = 1) -> float:
        """Simulated per wall seconds from step ``skip`` on (step 0 follows the takeoff, and
        the move from it the first, compiling, answer)."""
        return (self.sim_times[-1] - self.sim_times[skip]) / (self.times[-1] - self.times[skip])

    def on_end(self, result: ControllerResult) -> None:
        pass


def step_ms(
    name: str, scenario: Scenario, field: ImportanceField, starts: np.ndarray, steps: int
) -> tuple[float, SensedMaps]:
    """Median wall time of one step of the run loop (``sim.runner``, kinematic, unscored) over
    the first ``steps`` steps from ``starts`` (the median, which a loaded machine moves least),
    and the sensed maps it ends with. The controller's first answer (compilation, caches) is
    not timed."""
    c = scenario.control
    clock = StepClock()
    points = KinematicSwarm(starts, field.size_m, c.dt_s, c.max_speed_mps)
    run_controller(make_controller(name, scenario, field), scenario, field, None, steps,
                   observers=(clock,), backend=points, scored=False)  # fmt: skip
    assert clock.sensed is not None
    return 1e3 * float(np.median(np.diff(clock.times))), clock.sensed


def paper_setting(repeats: int = 200, scenario: Scenario | None = None) -> dict[str, float]:
    """The figures of ``lpac-physics bench --json`` (milliseconds)."""
    scenario = scenario or Scenario()
    world_rng, robots_rng = scenario_rngs(scenario.seed)
    field = build_field(scenario, world_rng)
    starts = initial_positions(scenario, field, robots_rng)
    figures = {
        "ms_world_build": median_ms(
            lambda: build_field(scenario, scenario_rngs(scenario.seed)[0]), max(5, repeats // 20)
        ),
        "ms_cost": median_ms(lambda: coverage_cost(field, starts), repeats),
    }
    for name, key in STEP_KEYS.items():
        figures[key] = step_ms(name, scenario, field, starts, repeats)[0]
    return figures


def _sized(robots: int, side: int) -> Scenario:
    features = max(1, round(32 * (side / 1024) ** 2))  # the paper's feature density
    return Scenario().replace(
        **{"robots.count": robots, "world.size_m": float(side), "world.num_features": features}
    )


def scaling(repeats: int = 50) -> list[dict[str, float]]:
    """Step and cost times against robots (side 1024) and world side (32 robots)."""
    cases = [(n, 1024) for n in (32, 128, 512, 1024)] + [(32, s) for s in (2048, 4096)]
    cases += [(1024, 4096)]
    paper_setting(repeats=2, scenario=_sized(8, 128))  # compile every kernel before timing
    rows = []
    for robots, side in cases:
        scenario = _sized(robots, side)
        world_rng, robots_rng = scenario_rngs(scenario.seed)
        t = time.perf_counter()
        field = build_field(scenario, world_rng)
        build_ms = 1e3 * (time.perf_counter() - t)
        starts = initial_positions(scenario, field, robots_rng)
        row = {"robots": robots, "side": side, "ms_world_build": build_ms}
        row["ms_cost"] = median_ms(lambda f=field, p=starts: coverage_cost(f, p), repeats)
        sensed = None
        for name, key in STEP_KEYS.items():
            row[key], sensed = step_ms(name, scenario, field, starts, repeats)
        assert sensed is not None
        row["field_mib"] = (field.values.nbytes + field.moments.nbytes) / 2**20
        row["sensed_mib"] = sensed.nbytes / 2**20
        rows.append(row)
    return rows


def scaling_markdown(rows: list[dict[str, float]]) -> str:
    cols = ["robots", "side", "ms_world_build", "ms_cost", *STEP_KEYS.values(),
            "field_mib", "sensed_mib"]  # fmt: skip
    out = ["| " + " | ".join(cols) + " |", "|" + " --- |" * len(cols)]
    for r in rows:
        out.append("| " + " | ".join(f"{r[c]:.3g}" if isinstance(r[c], float) else str(r[c])
                                     for c in cols) + " |")  # fmt: skip
    return "\n".join(out)
