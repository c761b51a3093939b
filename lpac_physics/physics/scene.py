"""Swarm scene built in code: N copies of ``assets/quadrotor/quadrotor.xml`` on a ground plane.

Each drone is attached with MjSpec under the prefix ``d{i}/``, standing on its skids at its start
position (x, y). The ground plane spans the world [0, W] x [0, H] (MuJoCo planes collide as
infinite planes; the size is for rendering). Collision is one box per drone (``contype`` =
``conaffinity`` = 1, like the ground), so drone-ground and drone-drone contacts are both
simulated at a box-box / box-plane cost. Visual geoms are stripped unless asked for: they do not
collide and carry no mass, but MuJoCo still computes their poses every step (about 2x the step
cost at 15 visual geoms per drone); sites (IMU, rotors) and the camera go with them, since the
headless backend reads the body pose (the camera sits at the body origin).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lpac_physics.physics._mujoco import mujoco

# package data (lpac_physics/assets): in a checkout, an editable install and a wheel alike
ASSETS_DIR = Path(__file__).resolve().parents[1] / "assets"
QUADROTOR_XML = ASSETS_DIR / "quadrotor" / "quadrotor.xml"
DRONE_BODY = "x500"
HULL_GEOM = "hull"
VISUAL_CLASSES = ("x500_visual", "x500_prop")
# MjData arena (contacts, constraint rows, solver stack). MuJoCo's default grows with the model
# (74 MiB at 128 drones, 353 MiB at 400) while 128 drones standing on the ground (512 contacts,
# the densest ordinary case) use 0.9 MiB: 64 KiB per drone leaves ~9x headroom.
ARENA_BASE_BYTES = 2 * 2**20
ARENA_PER_DRONE_BYTES = 64 * 2**10


@dataclass(frozen=True)
class SwarmLayout:
    """Where each drone lives in the compiled model (index arrays of length N)."""

    body_ids: np.ndarray  # MjModel body ids, (N,)
    hull_geom_ids: np.ndarray  # collision geom ids, (N,)
    ground_geom_id: int
    geom_drone: np.ndarray  # (ngeom,) drone index of each geom, -1 for the ground / others

    @property
    def num_drones(self) -> int:
        return len(self.body_ids)


def build_swarm_spec(
    positions_m: np.ndarray,
    world_size_m: tuple[float, float],
    timestep_s: float,
    rest_height_m: float,
    visuals: bool = False,
    quadrotor_xml: Path = QUADROTOR_XML,
) -> mujoco.MjSpec:
    """The MjSpec of the swarm: ground, light, and drone i standing at ``positions_m[i]``."""
    p = np.asarray(positions_m, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2 or len(p) == 0:
        raise ValueError(f"positions_m must have shape (N, 2) with N >= 1, got {p.shape}")
    sx, sy = float(world_size_m[0]), float(world_size_m[1])
    if not Path(quadrotor_xml).is_file():
        raise FileNotFoundError(
            f"quadrotor model not found: {quadrotor_xml}; pass the path of an MJCF quadrotor "
            f"model, or reinstall lpac-physics if the shipped one ({QUADROTOR_XML}) is missing"
        )
    spec = mujoco.MjSpec()
    spec.modelname = f"x500_swarm_{len(p)}"
    spec.copy_during_attach = True
    spec.memory = ARENA_BASE_BYTES + ARENA_PER_DRONE_BYTES * len(p)
    spec.option.timestep = timestep_s
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_EULER
    spec.option.cone = mujoco.mjtCone.mjCONE_PYRAMIDAL
    spec.stat.extent = max(sx, sy)
    spec.stat.center = [sx / 2, sy / 2, 0.0]
    spec.worldbody.add_geom(
        name="ground",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[sx / 2, sy / 2, 1.0],
        pos=[sx / 2, sy / 2, 0.0],
        rgba=[0.35, 0.42, 0.3, 1.0],
    )
    spec.worldbody.add_light(
        pos=[sx / 2, sy / 2, 100.0], dir=[0, 0, -1], type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL
    )
    drone = mujoco.MjSpec.from_file(str(quadrotor_xml))
    if not visuals:
        for geom in list(drone.geoms):
            if geom.classname.name in VISUAL_CLASSES:
                drone.delete(geom)
        for element in [*drone.sites, *drone.cameras]:
            drone.delete(element)
    drone.body(DRONE_BODY).pos = [0.0, 0.0, rest_height_m]
    for i, (x, y) in enumerate(p):
        frame = spec.worldbody.add_frame(pos=[x, y, 0.0])
        spec.attach(drone, prefix=f"d{i}/", frame=frame)
    return spec


def compile_swarm(spec: mujoco.MjSpec, num_drones: int) -> tuple[mujoco.MjModel, SwarmLayout]:
    """Compile and locate the drones' bodies and hulls."""
    model = spec.compile()
    body_ids = np.array(
        [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"d{i}/{DRONE_BODY}")
         for i in range(num_drones)], dtype=np.int64)  # fmt: skip
    hull_ids = np.array(
        [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"d{i}/{HULL_GEOM}")
         for i in range(num_drones)], dtype=np.int64)  # fmt: skip
    if (body_ids < 0).any() or (hull_ids < 0).any():
        raise ValueError(
            f"quadrotor model must have a body '{DRONE_BODY}' with a geom '{HULL_GEOM}'"
        )
    expected = 1 + np.arange(num_drones)
    if not np.array_equal(body_ids, expected) or model.nq != 7 * num_drones:
        raise ValueError(
            "swarm model must hold exactly one free body per drone, in order "
            f"(bodies {body_ids[:4].tolist()}..., nq = {model.nq})"
        )
    geom_drone = np.full(model.ngeom, -1, dtype=np.int64)
    geom_drone[hull_ids] = np.arange(num_drones)
    has_body = model.geom_bodyid > 0
    geom_drone[has_body] = model.geom_bodyid[has_body] - 1
    ground = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "ground")
    return model, SwarmLayout(body_ids, hull_ids, int(ground), geom_drone)
