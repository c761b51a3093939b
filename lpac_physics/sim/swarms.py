"""``make_backend``: the scenario's robots, ``KinematicSwarm`` or ``physics.MujocoSwarm`` from
``run.backend``, as a ``control.backend.Backend``.
"""

from __future__ import annotations

import numpy as np

from lpac_physics.config import Scenario, gps_fixes_per_step, gps_params, physics_config
from lpac_physics.control.backend import Backend
from lpac_physics.physics.gps import GpsReceivers
from lpac_physics.sim.kinematic import KinematicSwarm
from lpac_physics.sim.worlds import physics_rng
from lpac_physics.world.field import ImportanceField


def make_backend(scenario: Scenario, field: ImportanceField, positions_m: np.ndarray) -> Backend:
    """The scenario's backend with the robots at ``positions_m`` (on the ground for MuJoCo).

    The GPS noise (MuJoCo, kinematic-gps) comes from ``physics_rng(scenario.seed)``, a stream of
    its own, so a run is reproducible and the world and starts are those of the kinematic
    backend.
    """
    c = scenario.control
    if scenario.run.backend == "kinematic":
        return KinematicSwarm(positions_m, field.size_m, c.dt_s, c.max_speed_mps)
    if scenario.run.backend == "kinematic-gps":
        gps = GpsReceivers(gps_params(scenario), len(positions_m), physics_rng(scenario.seed))
        return KinematicSwarm(positions_m, field.size_m, c.dt_s, c.max_speed_mps, gps=gps,
                              gps_fixes_per_step=gps_fixes_per_step(scenario),
                              mapped_at=scenario.physics.camera_mapped_at)  # fmt: skip
    if scenario.run.backend == "mujoco":
        from lpac_physics.physics.swarm import MujocoSwarm  # MuJoCo is loaded only here

        config = physics_config(scenario)
        return MujocoSwarm(positions_m, field.size_m, c.dt_s, c.max_speed_mps, config,
                           rng=physics_rng(scenario.seed))  # fmt: skip
    raise ValueError(f"unknown backend {scenario.run.backend!r}")
