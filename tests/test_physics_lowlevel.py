"""The fused Numba tick equals the NumPy reference (tracker + mixer + rotors + the COVER
reference); how ``LowLevel.command`` turns a control period's commands into that reference.

Tolerances: 1e-8 relative on integrators and wrenches; 1e-5 rad/s on rotor speeds and 1e-7 N
(N m) on wrenches, because a rotor commanded to ~0 thrust takes w = sqrt(f / kf), which turns a
1e-15 N rounding difference into ~1e-5 rad/s and, one tick later, ~1e-8 N of thrust.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from lpac_physics.physics.lowlevel import COVER, REANCHOR_M, TAKEOFF, LowLevel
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
    hold = qpos[:, 0:2] + rng.normal(0, 3, (n, 2))
    yaw = rng.uniform(-np.pi, np.pi, n)
    return qpos, qvel, modes, hold, yaw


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
        # COVER references: some far from the drone, feedforwards beyond the acceleration and
        # tilt limits (the reference is state of its own, set once per control period)
        ref_xy = state[0][:, 0:2] + rng.normal(0, 3, (n, 2))
        ff_xy = rng.uniform(-8, 8, (n, 2))
        # per-drone altitude references, some moving (some about to stop at the range's ends)
        lo, hi = config.altitude_range_m
        z_ref = rng.choice([lo, lo + 0.001, 5.0, 20.0, hi - 0.001, hi], n)
        vz_ref = rng.choice([0.0, 0.0, 1.0, -1.5, 3.0], n)
        outs = []
        for low in (fused, ref):
            low.ref_xy[:], low.ff_xy[:] = ref_xy, ff_xy
            low.z_ref[:], low.vz_ref[:] = z_ref, vz_ref
            wrench, vel = np.zeros((n, 6)), np.zeros((n, 3))
            min_z = low.tick(*state, wrench, vel)
            outs.append((wrench, vel, min_z, low.tracker.integral.copy(),
                         low.rotors.speeds_radps.copy(), low.ref_xy.copy(),
                         low.z_ref.copy(), low.vz_ref.copy()))  # fmt: skip
        (wrench_a, vel_a, z_a, int_a, w_a, r_a, zr_a, vr_a) = outs[0]
        (wrench_b, vel_b, z_b, int_b, w_b, r_b, zr_b, vr_b) = outs[1]
        np.testing.assert_array_equal(vel_a, vel_b)
        np.testing.assert_array_equal(r_a, r_b)  # the same single addition in both
        np.testing.assert_array_equal(zr_a, zr_b)
        np.testing.assert_array_equal(vr_a, vr_b)
        flying = state[2] <= COVER
        advanced = np.clip(z_ref + vz_ref * fused.dt_s, lo, hi)
        np.testing.assert_allclose(zr_a[flying], advanced[flying])
        np.testing.assert_array_equal(zr_a[~flying], z_ref[~flying])
        assert (vr_a[flying & ((zr_a == lo) | (zr_a == hi))] == 0).all()
        cover = state[2] == COVER
        np.testing.assert_allclose(r_a[cover], ref_xy[cover] + ff_xy[cover] * fused.dt_s)
        np.testing.assert_array_equal(r_a[~cover], ref_xy[~cover])
        assert z_a == z_b
        np.testing.assert_allclose(int_a, int_b, rtol=1e-8, atol=1e-9)
        np.testing.assert_allclose(wrench_a, wrench_b, rtol=1e-8, atol=1e-7)
        np.testing.assert_allclose(w_a, w_b, rtol=0, atol=1e-5)


def test_kernel_and_numpy_swarms_fly_the_same_trajectory():
    # held commands (velocity requests) for 10 periods, then new ones every period, some at the
    # speed limit (5 m/s) and some below (displacements)
    starts = np.array([[20.0, 20.0], [25.0, 20.0], [20.0, 26.0]])
    held = np.array([[3.0, 0.0], [0.0, -2.0], [-4.0, 4.0]])
    changing = np.random.default_rng(0).uniform(-6, 6, (20, 3, 2))
    runs = []
    for use_kernel in (True, False):
        swarm = MujocoSwarm(starts, (100.0, 100.0), 0.2, 5.0, PhysicsConfig(use_kernel=use_kernel))
        for k in range(40):
            swarm.step(held if k < 20 else changing[k - 20])
        runs.append((swarm.positions_3d_m, swarm.lowlevel.ref_xy.copy()))
    np.testing.assert_allclose(runs[0][0], runs[1][0], atol=1e-6)
    np.testing.assert_allclose(runs[0][1], runs[1][1], atol=1e-6)


# --------------------------------------------------------------------------- command()

DT, VMAX = 0.2, 5.0


def commanded(low: LowLevel, p: np.ndarray, u: np.ndarray, allowed: np.ndarray | None = None,
              modes: np.ndarray | None = None) -> None:  # fmt: skip
    modes = np.full(len(p), COVER, dtype=np.int8) if modes is None else modes
    low.command(modes, p, u, u if allowed is None else allowed, DT, VMAX)


def test_first_command_restarts_the_reference_at_the_drone():
    low = LowLevel(PhysicsConfig(), 2)
    p = np.array([[10.0, 10.0], [30.0, 5.0]])
    low.ref_xy[:] = 99.0  # whatever it was before covering
    commanded(low, p, np.array([[2.0, 0.0], [0.0, -1.0]]))
    np.testing.assert_array_equal(low.ref_xy, p)
    np.testing.assert_allclose(low.ff_xy, [[2.0, 0.0], [0.0, -1.0]])  # reaches p + u dt
    assert not low.held.any()


def test_a_displacement_continues_the_reference_to_where_the_drone_plus_u_dt_is():
    # the drone lags its reference by 0.3 m; the next command (not a repeat, below the limit)
    # is anchored at the drone: the reference runs from where it is to p + u dt
    low = LowLevel(PhysicsConfig(), 1)
    p0 = np.array([[10.0, 10.0]])
    commanded(low, p0, np.array([[4.0, 0.0]]))
    low.ref_xy += low.ff_xy * DT  # one control period of ticks
    p1 = np.array([[10.5, 10.0]])  # 0.3 m behind the reference at 10.8
    u = np.array([[2.5, 0.0]])  # the law: 0.5 m to a goal at 11.0
    commanded(low, p1, u)
    np.testing.assert_allclose(low.ref_xy, [[10.8, 10.0]])
    np.testing.assert_allclose(low.ref_xy + low.ff_xy * DT, p1 + u * DT)  # the goal, not 11.3
    assert not low.held.any()


def test_velocity_requests_restart_the_reference_and_fly_at_u():
    low = LowLevel(PhysicsConfig(), 3)
    p = np.array([[10.0, 10.0], [20.0, 10.0], [30.0, 10.0]])
    first = np.array([[2.0, 0.0], [5.0, 0.0], [5.0, 0.0]])
    commanded(low, p, first)
    low.ref_xy += np.array([[0.3, 0.0], [0.5, 0.0], [0.5, 0.0]])  # the drones lag
    turn = np.radians(7.0)  # drone 1 turns within HELD_ANGLE_DEG at the limit, drone 2 does not
    second = np.array([[2.0, 0.0], [5 * np.cos(turn), 5 * np.sin(turn)],
                       [5 * np.cos(2 * turn), 5 * np.sin(2 * turn)]])  # fmt: skip
    before = low.ref_xy.copy()
    commanded(low, p, second)
    assert low.held.tolist() == [True, True, False]
    np.testing.assert_array_equal(low.ref_xy[:2], p[:2])
    np.testing.assert_allclose(low.ff_xy[:2], second[:2])
    np.testing.assert_array_equal(low.ref_xy[2], before[2])  # a displacement


def test_the_reference_restarts_when_far_and_never_outruns_the_speed_limit():
    low = LowLevel(PhysicsConfig(), 2)
    p = np.array([[10.0, 10.0], [20.0, 10.0]])
    commanded(low, p, np.array([[1.0, 0.0], [1.0, 0.0]]))
    low.ref_xy[0] = p[0] + [REANCHOR_M + 0.1, 0.0]  # pushed away (a collision)
    low.ref_xy[1] = p[1] + [-1.5, 0.0]  # 1.5 m behind: catching up alone would need 12.5 m/s
    commanded(low, p, np.array([[1.0, 0.5], [2.0, 0.0]]))
    np.testing.assert_array_equal(low.ref_xy[0], p[0])
    np.testing.assert_allclose(low.ff_xy[0], [1.0, 0.5])
    np.testing.assert_allclose(low.ff_xy[1], [VMAX, 0.0])


@pytest.mark.parametrize("mode", [TAKEOFF, 2, 3, 4, 5])
def test_drones_not_covering_get_no_reference_motion(mode):
    low = LowLevel(PhysicsConfig(), 1)
    p = np.array([[10.0, 10.0]])
    commanded(low, p, np.array([[3.0, 0.0]]), modes=np.array([mode], dtype=np.int8))
    np.testing.assert_array_equal(low.ref_xy, p)
    np.testing.assert_array_equal(low.ff_xy, 0.0)
    assert np.isnan(low.last_cmd).all() and not low.held.any()


def test_the_target_uses_the_geofenced_command():
    low = LowLevel(PhysicsConfig(), 1)
    p = np.array([[3.0, 50.0]])
    commanded(low, p, np.array([[-5.0, 0.0]]), allowed=np.array([[-1.0, 0.0]]))
    np.testing.assert_allclose(low.ref_xy + low.ff_xy * DT, [[2.8, 50.0]])


def test_sub_limit_commands_that_follow_each_other_are_velocity_requests():
    # drone 0: a velocity (u barely changes, the drone moved 0.4 m, so did its target);
    # drone 1: a deadbeat law aimed at a fixed goal 0.8 m ahead, the drone slow (0.1 m): u
    # changed by 12.5 % only, but by exactly -motion / dt, so the target stayed; drone 2: a
    # change of 40 % (> FOLLOW_FRACTION); drone 3: the law's arrival, below the limit after a
    # command at it
    low = LowLevel(PhysicsConfig(), 4)
    p0 = np.array([[10.0, 10.0], [20.0, 10.0], [30.0, 10.0], [40.0, 10.0]])
    first = np.array([[2.0, 0.0], [4.0, 0.0], [2.0, 0.0], [VMAX, 0.0]])
    commanded(low, p0, first)
    p1 = p0 + np.array([[0.4, 0.0], [0.1, 0.0], [0.4, 0.0], [0.4, 0.0]])
    second = np.array([[2.1, 0.2], [3.5, 0.0], [2.8, 0.0], [4.5, 0.0]])
    before = low.ref_xy + low.ff_xy * DT  # where one period of ticks leaves each reference
    low.ref_xy[:] = before
    commanded(low, p1, second)
    assert low.held.tolist() == [True, False, False, False]
    np.testing.assert_array_equal(low.ref_xy[0], p1[0])  # restarted at the drone...
    np.testing.assert_allclose(low.ff_xy[0], second[0])  # ...flying at u
    np.testing.assert_array_equal(low.ref_xy[1:], before[1:])  # displacements run on
    np.testing.assert_allclose(low.ref_xy[1] + low.ff_xy[1] * DT, p1[1] + second[1] * DT)
