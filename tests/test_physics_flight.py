"""Closed-loop flight of the X500 model: takeoff, hover, velocity step response, landing."""

from __future__ import annotations

import numpy as np
import pytest

from lpac_physics.physics.params import PhysicsConfig
from lpac_physics.physics.swarm import Mode, MujocoSwarm

CRUISE = PhysicsConfig().cruise_altitude_m


def airborne(starts, dt_s=0.2, **config) -> MujocoSwarm:
    swarm = MujocoSwarm(np.asarray(starts, float), (400.0, 400.0), dt_s, 5.0,
                        PhysicsConfig(**config))  # fmt: skip
    swarm.takeoff()
    return swarm


def test_takeoff_climbs_to_cruise_altitude_over_the_start():
    starts = [[50.0, 50.0], [60.0, 50.0], [50.0, 61.0]]
    swarm = MujocoSwarm(np.array(starts), (400.0, 400.0), 0.2, 5.0)
    assert (swarm.positions_3d_m[:, 2] < 0.3).all() and (swarm.modes == Mode.TAKEOFF).all()
    swarm.takeoff(max_time_s=15.0)
    print(f"takeoff to {CRUISE} m took {swarm.time_s:.1f} s")
    assert (swarm.modes == Mode.COVER).all() and swarm.events == []
    np.testing.assert_allclose(swarm.positions_3d_m[:, 2], CRUISE, atol=0.2)
    np.testing.assert_allclose(swarm.true_positions_m, starts, atol=0.05)
    assert swarm.steps == 0 and swarm.time_s < 15.0


def test_commands_wait_for_the_takeoff_to_finish():
    swarm = MujocoSwarm(np.array([[50.0, 50.0]]), (400.0, 400.0), 0.2, 5.0)
    for _ in range(10):
        swarm.step(np.array([[5.0, 0.0]]))
    assert swarm.modes[0] == Mode.TAKEOFF
    np.testing.assert_allclose(swarm.true_positions_m, [[50.0, 50.0]], atol=0.05)


def test_hover_holds_position_within_10_cm_for_10_s():
    swarm = airborne([[100.0, 100.0], [104.0, 100.0]], seed=1)
    for _ in range(25):  # settle the last centimetres of the climb
        swarm.step(np.zeros((2, 2)))
    start = swarm.positions_3d_m
    worst = 0.0
    for _ in range(50):
        swarm.step(np.zeros((2, 2)))
        worst = max(worst, float(np.abs(swarm.positions_3d_m - start).max()))
    print(f"hover: worst deviation over 10 s {worst:.4f} m")
    assert worst < 0.1
    assert np.abs(swarm.positions_3d_m[:, 2] - CRUISE).max() < 0.1


@pytest.mark.parametrize("direction", [(1.0, 0.0), (0.0, -1.0), (0.6, 0.8)])
def test_velocity_step_of_5_mps_is_tracked(direction):
    swarm = airborne([[100.0, 100.0]], dt_s=0.02)
    for _ in range(100):
        swarm.step(np.zeros((1, 2)))
    u = np.array(direction)
    t0 = swarm.time_s
    times, speeds, cross = [], [], []
    for _ in range(300):  # 6 s at 50 Hz
        swarm.step(5.0 * u[None])
        v = swarm.true_velocities_mps[0, :2]
        times.append(swarm.time_s - t0)
        speeds.append(float(v @ u))
        cross.append(float(abs(v[0] * u[1] - v[1] * u[0])))
    t, s = np.array(times), np.array(speeds)
    t90 = float(t[np.argmax(s >= 0.9 * 5.0)])
    overshoot = max(0.0, (s.max() - 5.0) / 5.0)
    steady = float(np.abs(s[t >= 4.0] - 5.0).max())
    print(f"5 m/s step along {direction}: 90% at {t90:.2f} s, overshoot {100 * overshoot:.1f} %, "
          f"steady error {steady:.3f} m/s, cross-track {max(cross):.3f} m/s")  # fmt: skip
    assert t90 <= 1.5
    assert overshoot <= 0.15
    assert steady <= 0.1
    assert max(cross) < 0.1
    assert abs(swarm.positions_3d_m[0, 2] - CRUISE) < 0.3
    assert swarm.events == []


def test_landing_touches_down_softly_where_it_started_descending():
    swarm = airborne([[100.0, 100.0], [120.0, 80.0]])
    for _ in range(10):
        swarm.step(np.array([[3.0, 0.0], [0.0, 3.0]]))
    here = swarm.true_positions_m
    swarm.land(max_time_s=60.0)
    print(f"landing done at t = {swarm.time_s:.1f} s")
    assert (swarm.modes == Mode.LANDED).all() and swarm.events == []
    rest = PhysicsConfig().vehicle.rest_height_m
    np.testing.assert_allclose(swarm.positions_3d_m[:, 2], rest, atol=0.02)
    assert np.abs(swarm.true_positions_m - here).max() < 3.0  # braking from 3 m/s, then held
    for _ in range(5):  # landed drones ignore commands, stop their motors and stay put
        swarm.step(np.ones((2, 2)))
    np.testing.assert_allclose(swarm.positions_3d_m[:, 2], rest, atol=0.02)
    np.testing.assert_allclose(swarm.lowlevel.rotors.speeds_radps, 0.0, atol=1e-3)
