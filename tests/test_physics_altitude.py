"""Per-drone altitude setpoints and vertical velocity commands of the MuJoCo swarm: each drone
settles at its own altitude, a vertical velocity climbs at that rate (clipped to the tracker's
limits) and holds where it stops, descents stop above min_altitude_m, bad values are refused,
the camera footprint follows the altitude, and the default (cruise) flight is unchanged."""

from __future__ import annotations

import numpy as np
import pytest

from lpac_physics.physics.params import PhysicsConfig
from lpac_physics.physics.swarm import Mode, MujocoSwarm
from lpac_physics.sensing.footprint import square_footprints

CONFIG = PhysicsConfig()
ZERO = np.zeros((2, 2))


def swarm_of(starts=((50.0, 50.0), (60.0, 50.0)), **config) -> MujocoSwarm:
    return MujocoSwarm(np.array(starts), (400.0, 400.0), 0.2, 5.0, PhysicsConfig(**config))


def fly(swarm: MujocoSwarm, seconds: float) -> np.ndarray:
    """Zero horizontal commands for ``seconds``; the (steps, N) altitudes after each period."""
    z = []
    for _ in range(round(seconds / swarm.dt_s)):
        swarm.step(np.zeros((swarm.num_robots, 2)))
        z.append(swarm.positions_3d_m[:, 2])
    return np.array(z)


def test_two_drones_take_off_to_and_hold_their_own_altitudes():
    swarm = swarm_of()
    swarm.set_altitude_setpoints(np.array([0, 1]), np.array([8.0, 26.0]))
    swarm.takeoff(max_time_s=30.0)
    assert (swarm.modes == Mode.COVER).all() and swarm.events == []
    tolerance = CONFIG.takeoff_tolerance_m
    np.testing.assert_allclose(swarm.positions_3d_m[:, 2], [8.0, 26.0], atol=tolerance)
    z = fly(swarm, 6.0)
    np.testing.assert_allclose(z[-1], [8.0, 26.0], atol=0.05)
    # one drone moves while covering; the other keeps its altitude
    swarm.set_altitude_setpoints(np.array([0]), 14.0)
    z = fly(swarm, 12.0)
    np.testing.assert_allclose(z[-1], [14.0, 26.0], atol=0.1)
    assert np.abs(z[:, 1] - 26.0).max() < 0.05
    np.testing.assert_array_equal(swarm.altitude_setpoints_m, [14.0, 26.0])


def test_a_vertical_velocity_climbs_at_that_rate_and_holds_where_it_stops():
    swarm = swarm_of()
    swarm.takeoff()
    fly(swarm, 2.0)
    swarm.set_vertical_velocity(np.array([0]), 1.0)
    z = fly(swarm, 6.0)
    rate = (z[-1, 0] - z[-11, 0]) / 2.0  # the last 2 s, past the ~0.5 s spin-up
    print(f"climb at 1 m/s commanded: {rate:.3f} m/s; still drone moved "
          f"{np.abs(z[:, 1] - CONFIG.cruise_altitude_m).max():.3f} m")  # fmt: skip
    assert rate == pytest.approx(1.0, abs=0.05)
    assert np.abs(z[:, 1] - CONFIG.cruise_altitude_m).max() < 0.05
    swarm.set_vertical_velocity(np.array([0]), 0.0)
    stopped_at = swarm.altitude_setpoints_m[0]
    z = fly(swarm, 5.0)
    print(f"stopped: reference {stopped_at:.2f} m, peak {z[:, 0].max():.2f} m, end {z[-1, 0]:.2f}")
    assert z[:, 0].max() - stopped_at < 0.3  # a small overshoot, then it holds
    assert abs(z[-1, 0] - stopped_at) < 0.05 and abs(z[-1, 0] - z[-6, 0]) < 0.02
    assert swarm.altitude_setpoints_m[0] == stopped_at  # 0 m/s: the reference holds still


def test_vertical_velocities_are_clipped_to_the_climb_and_descent_limits():
    swarm = swarm_of()
    swarm.takeoff()
    swarm.set_vertical_velocity(np.array([0, 1]), np.array([10.0, -10.0]))
    z = fly(swarm, 4.0)
    climb, sink = (z[-1] - z[-6]) / 1.0
    g = CONFIG.gains
    print(f"10 m/s up -> {climb:.2f} m/s, 10 m/s down -> {sink:.2f} m/s")
    assert climb == pytest.approx(g.climb_max_mps, abs=0.1)
    assert sink == pytest.approx(-g.descent_max_mps, abs=0.1)


def test_a_descent_stops_above_the_crash_altitude_and_landing_ends_it():
    # the altitude_floor_margin_m claim: stopping a full-speed descent overshoots by less
    swarm = swarm_of()
    swarm.takeoff()
    swarm.set_vertical_velocity(np.array([0, 1]), -CONFIG.gains.descent_max_mps)
    z = fly(swarm, 20.0)
    floor = CONFIG.altitude_range_m[0]
    print(f"descent to the {floor} m floor: lowest {z.min():.3f} m, end {z[-1].tolist()}")
    assert swarm.events == [] and (swarm.modes == Mode.COVER).all()
    assert z.min() > CONFIG.min_altitude_m + 0.2
    np.testing.assert_allclose(z[-1], floor, atol=0.05)
    # a vertical velocity command does not outlive a landing
    swarm.set_vertical_velocity(np.array([0]), 2.0)
    swarm.land()
    assert (swarm.modes == Mode.LANDED).all()
    swarm.set_phases(np.array([0]), Mode.TAKEOFF)
    swarm.takeoff()
    z = fly(swarm, 2.0)
    assert abs(z[-1, 0] - floor) < 0.1


def test_a_velocity_climb_from_the_ground_ends_the_takeoff_once_airborne():
    swarm = swarm_of()
    swarm.set_vertical_velocity(np.array([0]), 2.0)
    for _ in range(30):
        swarm.step(ZERO)
        if swarm.modes[0] == Mode.COVER:
            break
    z = swarm.positions_3d_m[0, 2]
    assert swarm.modes[0] == Mode.COVER and swarm.modes[1] == Mode.TAKEOFF
    assert CONFIG.altitude_range_m[0] <= z < 4.0
    assert swarm.true_velocities_mps[0, 2] > 1.0  # still climbing: the velocity is flown


@pytest.mark.parametrize(
    ("call", "args", "match"),
    [
        ("set_altitude_setpoints", ([0], float("nan")), r"nan.*outside \[1.5, 120\]"),
        ("set_altitude_setpoints", ([1], 1.2), r"robot 1 .*min_altitude_m"),
        ("set_altitude_setpoints", ([0], 121.0), r"at most max_altitude_m \(120 m\)"),
        ("set_altitude_setpoints", ([0, 1], [5.0]), r"one value or one per robot"),
        ("set_altitude_setpoints", ([2], 5.0), r"indices in \[0, 2\)"),
        ("set_altitude_setpoints", ([0.5], 5.0), r"integer indices"),
        ("set_vertical_velocity", ([0], float("inf")), r"not a finite number"),
        ("set_vertical_velocity", ([-1], 1.0), r"indices in \[0, 2\)"),
    ],
)
def test_bad_altitude_commands_are_refused_and_change_nothing(call, args, match):
    swarm = swarm_of()
    before = (swarm.lowlevel.z_ref.copy(), swarm.lowlevel.vz_ref.copy())
    with pytest.raises(ValueError, match=match):
        getattr(swarm, call)(np.array(args[0]), np.asarray(args[1]))
    np.testing.assert_array_equal(swarm.lowlevel.z_ref, before[0])
    np.testing.assert_array_equal(swarm.lowlevel.vz_ref, before[1])


def test_the_ceiling_is_checked_against_the_cruise_altitude():
    with pytest.raises(ValueError, match="above max_altitude_m"):
        PhysicsConfig(max_altitude_m=15.0)
    with pytest.raises(ValueError, match="no altitude setpoint is allowed"):
        PhysicsConfig(cruise_altitude_m=1.2, max_altitude_m=1.3)


def test_the_camera_footprint_grows_with_the_altitude_flown():
    # a nadir gimbal: the footprint is the square of side 2 tan(half fov) z at the true altitude
    # z, mapped at the GPS position; above the camera's 30 m depth limit it sees nothing
    swarm = swarm_of(((50.0, 50.0), (200.0, 50.0), (50.0, 200.0)))
    swarm.set_altitude_setpoints(np.array([0, 1, 2]), np.array([10.0, 25.0, 32.0]))
    swarm.takeoff(max_time_s=30.0)
    fly(swarm, 4.0)
    z = swarm.positions_3d_m[:, 2]
    robots, cols, lo, hi = swarm.footprints(1.0)
    cells = np.bincount(robots, weights=hi - lo, minlength=3)
    side = 2.0 * CONFIG.camera.half_fov_tan * z
    print(f"altitudes {z.round(3).tolist()}: cells {cells.tolist()}, squares {side**2}")
    assert cells[2] == 0
    for k in (0, 1):
        want = square_footprints(swarm.measured_positions_m[k : k + 1], float(side[k]), 1.0)
        np.testing.assert_array_equal(cols[robots == k], want[1])
        assert np.abs((hi - lo)[robots == k] - (want[3] - want[2])).max() <= 1
    assert cells[1] / cells[0] == pytest.approx((25.0 / 10.0) ** 2, rel=0.03)


# Final state of a default-config flight recorded before altitudes became per drone (commit
# f2993b4): the coverage runs must fly exactly as they did.
RECORDED_XYZ = np.array([
    [45.29793981911, 14.58201172205, 19.97995845037],
    [26.43845994999, 4.93658004719, 19.99473545921],
    [4.2573506746, 49.1382435498, 19.97925551381],
])  # fmt: skip


@pytest.mark.parametrize("use_kernel", [True, False])
def test_the_default_flight_is_the_one_recorded_before_per_drone_altitudes(use_kernel):
    starts = ((20.0, 20.0), (25.0, 20.0), (20.0, 26.0))
    swarm = swarm_of(starts, use_kernel=use_kernel)
    rng = np.random.default_rng(0)
    held = np.array([[3.0, 0.0], [0.0, -2.0], [-4.0, 4.0]])
    for k in range(100):
        swarm.step(rng.uniform(-6, 6, (3, 2)) if k > 60 else held)
    np.testing.assert_allclose(swarm.positions_3d_m, RECORDED_XYZ, rtol=0, atol=1e-8)
