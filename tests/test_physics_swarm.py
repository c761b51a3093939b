"""MujocoSwarm as a backend: interface shared with KinematicSwarm, input checks, rates,
determinism, events (flip, crash, leaving the world), collisions, sensing, GPS in the loop."""

from __future__ import annotations

import numpy as np
import pytest

from lpac_physics.physics.camera import CameraParams
from lpac_physics.physics.gps import GpsParams
from lpac_physics.physics.params import PhysicsConfig, check_rates
from lpac_physics.physics.swarm import Mode, MujocoSwarm
from lpac_physics.sensing.footprint import square_footprints
from lpac_physics.sensing.sensed import SensedMaps
from lpac_physics.sim.kinematic import KinematicSwarm
from lpac_physics.world.field import ImportanceField

STARTS = np.array([[40.0, 40.0], [50.0, 40.0], [40.0, 52.0], [60.0, 60.0]])
WORLD = (200.0, 200.0)


def flying(**config) -> MujocoSwarm:
    swarm = MujocoSwarm(STARTS, WORLD, 0.2, 5.0, PhysicsConfig(**config))
    swarm.takeoff()
    return swarm


def test_has_the_kinematic_backend_interface():
    physics = MujocoSwarm(STARTS, WORLD, 0.2, 5.0)
    kinematic = KinematicSwarm(STARTS, WORLD, 0.2, 5.0)
    for name in ("num_robots", "true_positions_m", "measured_positions_m", "mapped_positions_m",
                 "time_s", "steps", "dt_s", "max_speed_mps", "world_size_m"):  # fmt: skip
        assert np.shape(getattr(physics, name)) == np.shape(getattr(kinematic, name)), name
    physics.step(np.zeros((4, 2)))
    assert physics.steps == 1 and physics.time_s == pytest.approx(0.2)
    assert "MujocoSwarm(num_robots=4" in repr(physics)


def test_kinematic_and_physics_agree_on_a_constant_velocity_leg():
    swarm = flying(gps=GpsParams(noise_sigma_m=0.0, bias_sigma_m=0.0))
    kinematic = KinematicSwarm(swarm.true_positions_m, WORLD, 0.2, 5.0)
    cmd = np.array([[2.0, 0.0], [0.0, 2.0], [-1.0, 1.0], [1.5, -1.5]])
    for _ in range(50):
        swarm.step(cmd)
        kinematic.step(cmd)
    lag = np.linalg.norm(swarm.true_positions_m - kinematic.true_positions_m, axis=1)
    print(f"physics trails the kinematic model by {lag.max():.2f} m after 10 s at <= 2.1 m/s")
    # held commands are velocity requests: the reference restarts at the drone every period,
    # so what the drone lost while speeding up (~0.25 s x 2 m/s) is not made up
    assert lag.max() < 1.0
    np.testing.assert_allclose(swarm.measured_positions_m, swarm.true_positions_m, atol=0.25)


def test_bad_commands_are_rejected_and_nothing_moves():
    swarm = MujocoSwarm(STARTS, WORLD, 0.2, 5.0)
    cmd = np.zeros((4, 2))
    cmd[2, 1] = np.nan
    with pytest.raises(ValueError, match="robot 2 is not finite"):
        swarm.step(cmd)
    with pytest.raises(ValueError, match=r"shape \(4, 2\)"):
        swarm.step(np.zeros((3, 2)))
    assert swarm.time_s == 0.0 and swarm.steps == 0


def test_speeds_are_clamped_to_the_limit():
    swarm = flying()
    for _ in range(25):
        swarm.step(np.tile([30.0, 40.0], (4, 1)))
    speed = np.linalg.norm(swarm.true_velocities_mps[:, :2], axis=1)
    np.testing.assert_allclose(speed, 5.0, atol=0.15)


@pytest.mark.parametrize(
    "kwargs, dt, match",
    [
        ({"physics_dt_s": 0.003}, 0.2, "lowlevel_rate_hz"),
        ({"lowlevel_rate_hz": 300.0}, 0.2, "physics_dt_s"),
        ({}, 0.25 + 0.001, "control period"),
        ({"gps": GpsParams(rate_hz=7.0)}, 0.2, "gps.rate_hz"),
    ],
)
def test_rates_that_do_not_divide_are_rejected_with_a_fix(kwargs, dt, match):
    with pytest.raises(ValueError, match=match):
        MujocoSwarm(STARTS, WORLD, dt, 5.0, PhysicsConfig(**kwargs))


def test_default_rates():
    rates = check_rates(PhysicsConfig(), 0.2)
    assert (rates.substeps_per_tick, rates.ticks_per_control, rates.ticks_per_gps) == (2, 50, 25)


def test_bad_starts_are_rejected():
    with pytest.raises(ValueError, match=r"robots 0 and 1 start 0\.300 m apart"):
        MujocoSwarm(np.array([[10.0, 10.0], [10.3, 10.0]]), WORLD, 0.2, 5.0)
    with pytest.raises(ValueError, match=r"robot 1 .* outside the world"):
        MujocoSwarm(np.array([[10.0, 10.0], [-1.0, 10.0]]), WORLD, 0.2, 5.0)


def test_same_seed_same_trajectory_other_seed_other_gps():
    cmd = np.random.default_rng(0).uniform(-5, 5, (30, 4, 2))
    runs = []
    for seed in (3, 3, 4):
        swarm = MujocoSwarm(STARTS, WORLD, 0.2, 5.0, PhysicsConfig(seed=seed))
        for c in cmd:
            swarm.step(c)
        runs.append((swarm.positions_3d_m, swarm.measured_positions_m, swarm.quaternions_wxyz))
    for a, b in zip(runs[0], runs[1], strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(runs[0][0], runs[2][0])  # physics does not use the seed
    assert not np.allclose(runs[0][1], runs[2][1])


def test_gps_fixes_at_its_rate_and_measured_positions_are_noisy():
    config = PhysicsConfig(gps=GpsParams(noise_sigma_m=5.0, bias_sigma_m=0.0))
    swarm = MujocoSwarm(STARTS, WORLD, 0.2, 5.0, config)
    for _ in range(10):
        swarm.step(np.zeros((4, 2)))
    assert swarm.gps.fixes == 1 + 10 * 2  # 10 Hz over 2 s, plus the fix at start
    error = swarm.measured_positions_m - swarm.true_positions_m
    assert 0.5 < np.abs(error).max() < 30.0


def test_a_flipped_drone_is_reported_and_excluded_while_the_others_go_on():
    swarm = flying()
    swarm.data.qpos[3:7] = [0.0, 1.0, 0.0, 0.0]  # drone 0 upside down
    cmd = np.tile([2.0, 1.0], (4, 1))
    swarm.step(cmd)
    frozen = swarm.true_positions_m[0].copy()
    for _ in range(29):
        swarm.step(cmd)
    kinds = [(e.robot, e.kind) for e in swarm.events]
    assert kinds == [(0, "flip")], swarm.events
    event = swarm.events[0]
    assert event.step == 0 and event.time_s == pytest.approx(swarm.time_s - 29 * 0.2)
    assert not swarm.active[0]
    np.testing.assert_array_equal(swarm.true_positions_m[0], frozen)
    assert swarm.positions_3d_m[0, 2] < 1.0  # motors off: it fell
    # the wreck came to rest and was parked: no contacts, ground out of the broadphase again
    assert swarm.modes[0] == Mode.PARKED
    resting = swarm.positions_3d_m[0].copy()
    swarm.step(cmd)
    np.testing.assert_allclose(swarm.positions_3d_m[0], resting, atol=1e-9)
    assert swarm.data.ncon == 0 and not swarm._ground_on
    assert (swarm.modes[1:] == Mode.COVER).all()
    v = swarm.true_velocities_mps[1:, :2]
    np.testing.assert_allclose(v, np.tile([2.0, 1.0], (3, 1)), atol=0.1)
    assert event.to_json()["kind"] == "flip"


def test_low_altitude_and_leaving_the_world_are_events():
    swarm = flying()
    swarm.data.qpos[7 + 2] = 0.8  # drone 1 below min_altitude_m while covering
    swarm.data.qpos[14:16] = [-3.0, 50.0]  # drone 2 outside the world
    swarm.step(np.zeros((4, 2)))
    kinds = sorted((e.robot, e.kind) for e in swarm.events)
    assert kinds == [(1, "crash"), (2, "left_world")]
    for _ in range(5):
        swarm.step(np.zeros((4, 2)))
    assert len(swarm.events) == 2 and (swarm.modes[[0, 3]] == Mode.COVER).all()


def test_hitting_the_ground_fast_is_a_crash():
    swarm = flying()
    swarm.data.qpos[2] = 2.5
    swarm.data.qvel[2] = -8.0
    swarm.modes[0] = Mode.LANDING  # not covering: only the impact speed makes it a crash
    for _ in range(3):
        swarm.step(np.zeros((4, 2)))
    assert [(e.robot, e.kind) for e in swarm.events] == [(0, "crash")]


def test_drone_drone_contacts_are_simulated_and_counted():
    swarm = MujocoSwarm(np.array([[40.0, 40.0], [44.0, 40.0]]), WORLD, 0.2, 5.0)
    swarm.takeoff()
    for _ in range(15):
        swarm.step(np.array([[2.0, 0.0], [-2.0, 0.0]]))
        if swarm.collisions:
            break
    gap = np.abs(np.diff(swarm.positions_3d_m[:, 0]))[0]
    print(f"head-on at 2 m/s each: {swarm.collisions} collision at t = {swarm.time_s:.1f} s, "
          f"com gap {gap:.3f} m")  # fmt: skip
    assert swarm.collisions == 1
    assert gap >= 2 * 0.315 - 0.05  # the hulls pushed each other, they did not pass through


def test_geofence_keeps_drones_inside():
    swarm = flying()
    for _ in range(100):
        swarm.step(np.tile([-5.0, -5.0], (4, 1)))
    assert swarm.events == []
    p = swarm.true_positions_m
    assert (p > 0.5).all() and (p < 3.5).all()


def test_footprints_feed_the_sensed_maps():
    swarm = flying()
    field = ImportanceField(np.ones((200, 200)), 1.0)
    sensed = SensedMaps(field, swarm.num_robots)
    sensed.add_footprints(*swarm.footprints(field.resolution_m))
    # level at ~20 m: each drone sees the paper's 64 m x 64 m square (up to a row at the edges)
    want = SensedMaps(field, swarm.num_robots)
    want.sense_square(swarm.measured_positions_m, 64.0)
    got, ref = sensed.robots.cells, want.robots.cells
    print(f"cells per drone: camera {got.tolist()} vs square {ref.tolist()}")
    assert (np.abs(got - ref) <= 2 * 64).all()
    swarm.data.qpos[3:7] = [0.0, 1.0, 0.0, 0.0]
    swarm.step(np.zeros((4, 2)))
    robots = swarm.footprints(1.0)[0]
    assert 0 not in robots and set(robots.tolist()) == {1, 2, 3}


def test_camera_square_is_mapped_at_the_gps_position_when_level_at_cruise():
    swarm = flying()
    for _ in range(30):
        swarm.step(np.zeros((4, 2)))
    assert not np.allclose(swarm.measured_positions_m, swarm.true_positions_m, atol=0.5)
    robots, cols, lo, hi = swarm.footprints(1.0)
    ref = square_footprints(swarm.measured_positions_m, 64.0, 1.0)
    assert len(robots) == len(ref[0]) and (hi - lo == 64).all()
    np.testing.assert_array_equal(cols, ref[1])
    np.testing.assert_array_equal(swarm.mapped_positions_m, swarm.measured_positions_m)


def test_an_ideal_map_places_the_camera_square_at_the_true_position():
    swarm = flying(camera=CameraParams.for_footprint(64.0, 20.0, mapped_at="true"))
    for _ in range(30):
        swarm.step(np.zeros((4, 2)))
    _, cols, _, _ = swarm.footprints(1.0)
    np.testing.assert_array_equal(cols, square_footprints(swarm.true_positions_m, 64.0, 1.0)[1])
    np.testing.assert_array_equal(swarm.mapped_positions_m, swarm.true_positions_m)
    with pytest.raises(ValueError, match="mapped_at must be one of gps, true"):
        CameraParams.for_footprint(64.0, 20.0, mapped_at="estimate")


def test_real_time_factor_is_measured():
    swarm = flying()
    assert swarm.real_time_factor > 0


def test_a_whole_flight_raises_no_mujoco_warning():
    starts = np.array([[20.0 + 3.0 * (i % 4), 20.0 + 3.0 * (i // 4)] for i in range(16)])
    swarm = MujocoSwarm(starts, WORLD, 0.2, 5.0)
    swarm.takeoff()
    rng = np.random.default_rng(0)
    for _ in range(20):
        swarm.step(rng.uniform(-5, 5, (16, 2)))
    swarm.land()
    warnings = {i: int(w.number) for i, w in enumerate(swarm.data.warning) if w.number}
    assert warnings == {}
    assert (swarm.modes == Mode.LANDED).sum() + len(swarm.events) == 16


def test_a_pile_up_is_reported_and_its_wrecks_are_parked():
    grid = np.arange(5) * 2.0 + 40.0
    starts = np.stack(np.meshgrid(grid, grid), -1).reshape(-1, 2)
    swarm = MujocoSwarm(starts, (100.0, 100.0), 0.2, 5.0)
    swarm.takeoff()
    for _ in range(60):  # everyone rushes the centre at the 5 m/s speed limit
        # (commands at the limit in a steady direction are flown as velocities; at 3 m/s each
        # command is a displacement from where the drone is, and the same rush only bumps,
        # 60 times, without a wreck)
        towards = 44.0 - swarm.true_positions_m
        swarm.step(5.0 * towards / (np.linalg.norm(towards, axis=1, keepdims=True) + 1e-9))
    kinds = {e.kind for e in swarm.events}
    print(f"pile-up of 25: {swarm.collisions} collisions, {len(swarm.events)} events {kinds}, "
          f"modes {np.bincount(swarm.modes, minlength=6).tolist()}")  # fmt: skip
    assert swarm.collisions > 10 and len(swarm.events) > 5 and kinds <= {"flip", "crash"}
    assert {e.robot for e in swarm.events} == set(np.flatnonzero(swarm.modes >= Mode.EXCLUDED))
    assert (swarm.modes == Mode.PARKED).sum() >= len(swarm.events) - 2
    assert {i: int(w.number) for i, w in enumerate(swarm.data.warning) if w.number} == {}
