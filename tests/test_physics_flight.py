"""Closed-loop flight of the X500 model: takeoff, hover, velocity step response, the CVT law's
goal seeking (it must come to rest at its goal, with and without GPS noise), landing."""

from __future__ import annotations

import numpy as np
import pytest

from lpac_physics.control.control_law import GoalSeekingLaw
from lpac_physics.physics.gps import GpsParams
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
    # a held command is a velocity request (lowlevel module docstring): the reference restarts
    # at the drone every period and moves at the command, so this is the velocity loop's step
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


def lpac_like_commands(steps: int, seed: int = 0) -> np.ndarray:
    """Sub-limit commands that change every period, as a learned policy's do: speed 2.5 +- 1 m/s
    (period 8 s) with 0.1 m/s of noise, heading turning 4 deg a period with 3 deg of jitter;
    (steps, 2) m/s. Consecutive commands differ by 9 % (median) and 17 % (90th percentile)."""
    rng = np.random.default_rng(seed)
    t = 0.2 * np.arange(steps)
    speed = 2.5 + np.sin(2 * np.pi * t / 8.0) + 0.1 * rng.standard_normal(steps)
    heading = np.radians(np.cumsum(4.0 + 3.0 * rng.standard_normal(steps)))
    return speed[:, None] * np.column_stack([np.cos(heading), np.sin(heading)])


def test_varying_sub_limit_commands_are_tracked_one_period_behind():
    # Flown as displacements (each re-anchored at the lagging drone) these lagged by 6 periods
    # (1.2 s) and were 0.45 m/s off at that lag, 0.96 m/s one period behind (lowlevel docstring)
    swarm = airborne([[200.0, 200.0]], gps=GpsParams(noise_sigma_m=0.0, bias_sigma_m=0.0))
    u = lpac_like_commands(150)
    flown = []
    for k in range(len(u)):
        before = swarm.true_positions_m[0]
        swarm.step(u[k : k + 1])
        flown.append((swarm.true_positions_m[0] - before) / 0.2)  # mean velocity of the period
    v = np.array(flown)[10:]  # from 2 s on
    errors = {lag: np.linalg.norm(v[lag:] - u[10 : len(u) - lag], axis=1) for lag in range(8)}
    best = min(errors, key=lambda lag: errors[lag].mean())
    e = errors[1]
    print(f"LPAC-like commands: best lag {best} periods; one period behind |v - u| mean "
          f"{e.mean():.3f}, 95th percentile {np.percentile(e, 95):.3f}, max {e.max():.3f} m/s; "
          f"in step {errors[0].mean():.3f} m/s")  # fmt: skip
    assert best <= 1
    assert e.mean() < 0.2 and np.percentile(e, 95) < 0.4
    assert swarm.events == []


GOAL_OFFSET_M = np.array([24.0, 18.0])  # 30 m, off the axes: the law's commands differ each step


def seek_goals(starts, steps: int, **config) -> tuple[MujocoSwarm, dict[str, np.ndarray]]:
    """Fly each drone to start + GOAL_OFFSET_M with the CVT law (u = dir min(5, d / 0.2 s)) on
    its GPS fixes; per step: distance to the goal, to where the GPS reads the goal (goal minus
    the receiver's bias) and horizontal speed, arrays (steps, N)."""
    swarm = airborne(starts, **config)
    goals = np.asarray(starts, float) + GOAL_OFFSET_M
    law = GoalSeekingLaw(5.0, 0.2)
    law.reset(len(goals))
    rows = []
    for _ in range(steps):
        swarm.step(law(swarm.measured_positions_m, goals))
        p = swarm.true_positions_m
        rows.append((np.linalg.norm(p - goals, axis=1),
                     np.linalg.norm(p + swarm.gps.bias_m - goals, axis=1),
                     np.linalg.norm(swarm.true_velocities_mps[:, :2], axis=1)))  # fmt: skip
    dist, seen, speed = (np.array(a) for a in zip(*rows, strict=True))
    return swarm, {"dist": dist, "seen": seen, "speed": speed}


def test_the_cvt_law_brings_a_drone_to_rest_at_its_goal():
    # Tracking the law's |goal - p| / dt as a velocity set point made the drone circle its goal
    # for good (after 20 s: up to 2.1 m away at up to 4.0 m/s); flown as a displacement it
    # overshoots once by its braking distance (arriving at 5 m/s), swings back a few times
    # (each return at the speed limit is again a velocity) and stops.
    swarm, r = seek_goals([[50.0, 50.0]], 150, gps=GpsParams(noise_sigma_m=0.0, bias_sigma_m=0.0))
    d, v = r["dist"][:, 0], r["speed"][:, 0]
    t = 0.2 * np.arange(1, len(d) + 1)
    arrive = t[np.argmax(d < 0.3)]
    outside = np.flatnonzero(d >= 0.3)
    settled = t[outside[-1] + 1] if outside[-1] + 1 < len(t) else np.inf
    late = t >= 20.0
    print(f"30 m goal, no GPS noise: within 0.3 m at {arrive:.1f} s (kinematic 6.0 s), largest "
          f"overshoot {d[t >= arrive].max():.2f} m, settled (within 0.3 m for good) at "
          f"{settled:.1f} s; after 20 s at most {d[late].max():.3f} m and {v[late].max():.3f} "
          f"m/s; final {d[-1]:.4f} m, {v[-1]:.4f} m/s")  # fmt: skip
    assert settled <= 20.0
    assert d[late].max() < 0.3 and v[late].max() < 0.2
    assert d[-1] < 0.05 and v[-1] < 0.02  # at rest, not cycling
    assert swarm.events == []


def test_with_gps_noise_a_drone_stays_near_its_goal():
    # Default GPS (0.5 m white noise per axis at 10 Hz, 2 m drifting bias), four independent
    # receivers. The law steers the GPS reading onto the goal, so the drone rests near goal -
    # bias; each fix's white noise moves that aim by ~0.7 m per step, and the drone follows it.
    # Measured (these four receivers, from 20 s to 60 s): at most 2.64 m from goal - bias (mean
    # 0.77 m), speed mean 0.81 m/s, at most 3.2 m/s. With the velocity set points this replaced:
    # at most 3.85 m (mean 1.31 m), speed mean 2.08 m/s, at most 4.9 m/s. A kinematic point with
    # the same GPS jumps to goal - bias - noise every step: ~0.5 m away, apparent speed ~3.6 m/s.
    starts = [[50.0, 50.0], [150.0, 50.0], [50.0, 150.0], [150.0, 150.0]]
    swarm, r = seek_goals(starts, 300, seed=0)
    seen, speed, dist = r["seen"][100:], r["speed"][100:], r["dist"][100:]
    print(f"default GPS, 4 drones, t = 20..60 s: from goal - bias at most {seen.max():.2f} m "
          f"(mean {seen.mean():.2f}); from the goal at most {dist.max():.2f} m with biases "
          f"{np.linalg.norm(swarm.gps.bias_m, axis=1).round(2).tolist()} m; speed mean "
          f"{speed.mean():.2f}, max {speed.max():.2f} m/s")  # fmt: skip
    assert seen.max() < 3.0
    assert speed.mean() < 1.2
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
