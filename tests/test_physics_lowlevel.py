"""The fused Numba tick equals the NumPy reference (tracker + mixer + rotors).

Tolerances: 1e-8 relative on integrators and wrenches; 1e-5 rad/s on rotor speeds and 1e-7 N
(N m) on wrenches, because a rotor commanded to ~0 thrust takes w = sqrt(f / kf), which turns a
1e-15 N rounding difference into ~1e-5 rad/s and, one tick later, ~1e-8 N of thrust.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from lpac_physics.physics.lowlevel import LowLevel
from lpac_physics.physics.params import PhysicsConfig
from lpac_physics.physics.swarm import MujocoSwarm


def random_state(rng: np.random.Generator, n: int):
    qpos = np.empty((n, 7))
    qpos[:, 0:2] = rng.uniform(0, 100, (n, 2))
    qpos[:, 2] = rng.choice([0.229, 0.4, 3.0, 19.5, 20.0, 26.0], n)
    quat = Rotation.from_euler("xyz", rng.uniform(-35, 35, (n, 3)), degrees=True).as_quat()
    qpos[:, 3:7] = np.roll(quat, 1, axis=1) * rng.uniform(0.9, 1.1, (n, 1))  # w first, not unit
    qvel = rng.normal(0, 2, (n, 6))
    modes = rng.integers(0, 6, n).astype(np.int8)  # every Mode, PARKED included
    v_cmd = rng.uniform(-8, 8, (n, 2))  # some beyond the acceleration and tilt limits
    hold = qpos[:, 0:2] + rng.normal(0, 3, (n, 2))
    yaw = rng.uniform(-np.pi, np.pi, n)
    return qpos, qvel, modes, v_cmd, hold, yaw


def test_kernel_tick_equals_numpy_reference():
    rng = np.random.default_rng(0)
    n = 64
    config = PhysicsConfig()
    fused, ref = LowLevel(config, n, use_kernel=True), LowLevel(config, n, use_kernel=False)
    for low in (fused, ref):
        low.tracker.integral[:] = np.random.default_rng(1).uniform(-2, 2, (n, 3))
        low.rotors.speeds_radps[:] = np.random.default_rng(2).uniform(0, 1000, (n, 4))
    for _ in range(5):
        state = random_state(rng, n)
        outs = []
        for low in (fused, ref):
            wrench, vel = np.zeros((n, 6)), np.zeros((n, 3))
            min_z = low.tick(*state, wrench, vel)
            outs.append((wrench, vel, min_z, low.tracker.integral.copy(),
                         low.rotors.speeds_radps.copy()))  # fmt: skip
        (wrench_a, vel_a, z_a, int_a, w_a), (wrench_b, vel_b, z_b, int_b, w_b) = outs
        np.testing.assert_array_equal(vel_a, vel_b)
        assert z_a == z_b
        np.testing.assert_allclose(int_a, int_b, rtol=1e-8, atol=1e-9)
        np.testing.assert_allclose(wrench_a, wrench_b, rtol=1e-8, atol=1e-7)
        np.testing.assert_allclose(w_a, w_b, rtol=0, atol=1e-5)


def test_kernel_and_numpy_swarms_fly_the_same_trajectory():
    starts = np.array([[20.0, 20.0], [25.0, 20.0], [20.0, 26.0]])
    cmd = np.array([[3.0, 0.0], [0.0, -2.0], [-4.0, 4.0]])
    runs = []
    for use_kernel in (True, False):
        swarm = MujocoSwarm(starts, (100.0, 100.0), 0.2, 5.0, PhysicsConfig(use_kernel=use_kernel))
        for _ in range(30):
            swarm.step(cmd)
        runs.append(swarm.positions_3d_m)
    np.testing.assert_allclose(runs[0], runs[1], atol=1e-6)
