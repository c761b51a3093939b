"""One low-level tick for all drones: phase setpoints -> tracker -> mixer -> rotors -> wrench.

Two implementations of the same maths: the NumPy one composes the readable modules
(``tracker``, ``mixer``, ``rotors``) and is the reference; the fused Numba kernel
(``_kernel.lowlevel_tick``) does the whole tick in one compiled loop over drones, because at
250 Hz the ~150 small NumPy calls of the reference cost more than MuJoCo's step itself. Tests
hold the two equal to 1e-9.

Phase setpoints (``modes`` as in ``swarm.Mode``): TAKEOFF and LANDING hold the horizontal point
``hold_xy`` (velocity clip(k_xy (hold - p), +-2 m/s)); COVER follows the position reference set
by :meth:`LowLevel.command` once per control period (below). The altitude setpoint of a drone
taking off or covering is its own altitude reference ``z_ref`` (the cruise altitude unless set,
:meth:`LowLevel.set_altitudes`), flown with PX4's altitude loop and the reference's rate as
feedforward, v_z* = v_ff + k_z (z_ref - z); a vertical velocity command
(:meth:`LowLevel.set_vertical_velocities`) moves the reference at that rate, clipped to the
climb and descent limits and stopped at the altitude range's ends, so when the command returns
to 0 the drone holds the altitude the reference reached. Landing, the setpoint is 1 m below the
rest height, so the descent speed limit sets the sink rate: the gains' descent limit, then
landing_speed_mps below landing_slow_altitude_m.
Integrators run only for flying drones 0.3 m above the rest height. Rotors of drones that are
LANDED or EXCLUDED are commanded to 0; a PARKED drone (excluded and at rest, taken out of the
collision model) gets a wrench that holds its weight, so it stays put.

How a velocity command is flown (COVER). The coverage controllers are written for the kinematic
world, p <- p + u dt, and close their loop on position with a deadbeat law,
u = dir * min(v_max, d / dt): below the speed limit a command is the displacement u dt that
ends at the goal, at the limit it is a direction to fly in at full speed. Tracking u as a
velocity set point (what this module did first) closes a loop of gain 1/dt = 5/s around the
vehicle's ~0.35 s velocity lag, and the drones circled their goals at ~1.8 m/s for good. So each
command becomes a horizontal position reference with velocity feedforward, tracked as PX4's
multicopter position controller tracks a position set point with a velocity feedforward
(PX4-Autopilot ``src/modules/mc_pos_control/PositionControl/PositionControl.cpp``,
``_positionControl``: vel_sp = vel_ff + K_p (pos_sp - pos); K_p = ``gains.pos_xy_p``, MPC_XY_P),
in front of the existing velocity loop:

* target: the point the kinematic robot would reach, T = p_hat + u dt, from the drone's own
  position estimate p_hat at the command time (the true position here, standing in for the
  EKF, as everywhere in the tracker; the controllers' GPS noise enters only through u, as it
  does in the kinematic world). The controller computed u from a fix of the same drone, so it
  has already corrected for wherever the drone lags; anchoring the target at the previous
  reference instead (T = ref + u dt) corrects that lag a second time, and that loop
  (ref_{k+1} - goal = lag_k) is unstable: measured, the drone then swings up to 13 m around its
  goal at up to 10 m/s;
* displacement (the default): the reference runs in a straight line from where it is to T over
  the control period, no faster than the speed limit, with that speed as the feedforward. Where
  the target stops moving (a goal reached) the reference stops, and the position loop brings the
  drone to rest there instead of answering each 1/dt command;
* velocity request: the same command as in the last period, a command at the speed limit
  whose direction is within HELD_ANGLE_DEG of the last one (also at the limit), or a command
  below the limit that follows the last one (also below it): it differs from it by at most
  FOLLOW_FRACTION of its size, and its target T = p_hat + u dt moved by more than
  TARGET_MOTION_FRACTION of the drone's own motion since then. The kinematic robot would keep
  flying at u, so the reference restarts at the drone and moves at u (feedforward u): a held
  5 m/s command reaches 90 % in 1.1 s (as a displacement 1 m ahead of the drone it takes
  4.4 s). The target test is what tells a deadbeat law's final approach from a velocity: aimed
  at a fixed goal, u_k - u_{k-1} = -(p_k - p_{k-1}) / dt exactly, so T does not move, and
  flying those commands as velocities closes the 1/dt loop again. Near a goal, GPS noise turns
  the law's commands every step, so they stay displacements and do not kick the drone;
  a command below the limit after one at it (the law's arrival) is a displacement too.

  Why sub-limit commands that follow each other must be velocities: as displacements the
  target is re-anchored at a lagging drone every period, so the feedforward (T - ref) / dt is
  u minus the lag over dt, about the drone's own mean velocity of the last period; only the
  position loop (MPC_XY_P x the lag) speeds it up, a time constant of ~1.8 s instead of the
  velocity loop's ~0.35 s. Measured on an LPAC-like sequence (2.5 +- 1 m/s, turning 4 deg a
  period with 3 deg of jitter, ``tests/test_physics_flight.py``): the mean velocity over a
  period best matched the command 6 periods (1.2 s) earlier, 0.45 m/s off on average; as
  velocity requests it matches the command of the period before, 0.13 m/s off. With the
  shipped LPAC policy on px4-demo (150 steps) the speed flown over the speed commanded (after
  the geofence) went from 0.89 to 0.98;
* the reference also restarts at the drone when it is more than REANCHOR_M away from it (after a
  collision) and on the first command after takeoff.

A drone that arrives at its goal at 5 m/s overshoots by its braking distance plus lag (~3 m at
5 m/s^2) and comes back; the law's commands back are at the speed limit, so velocity requests,
and it swings past a few more times (3.0, 2.5, 2.3, 1.5, 0.9 m) before it settles.
"""

from __future__ import annotations

import math

import numpy as np

from lpac_physics.physics import _kernel
from lpac_physics.physics.camera import rotations_from_quaternions
from lpac_physics.physics.params import PhysicsConfig
from lpac_physics.physics.rotors import RotorBank, world_wrench
from lpac_physics.physics.tracker import VelocityTracker

TAKEOFF, COVER, LANDING, PARKED = 0, 1, 2, 5  # swarm.Mode values the tick depends on
AIRBORNE_M = 0.3  # m above the rest height: integrators run, a landing is not yet touched down
HOLD_SPEED_MPS = 2.0  # m/s, speed limit of the position hold in takeoff and landing
REANCHOR_M = 2.0  # m; a reference farther than this from its drone restarts at the drone
HELD_ANGLE_DEG = 8.0  # deg; consecutive speed-limit commands this close in direction are held
# Sub-limit commands that follow a velocity (module docstring); both tuned on the flight tests:
# a follow fraction of 0.5 takes more GPS noise near a goal for velocities (mean speed there
# 1.02 m/s against 0.80), and with no target check the CVT-law drone does not come to rest.
FOLLOW_FRACTION = 0.3  # |u_k - u_{k-1}| at most this fraction of |u_{k-1}|...
TARGET_MOTION_FRACTION = 0.5  # ...and the target p + u dt moved more than this x the drone
_AT_LIMIT = 1.0 - 1e-6  # a command this fraction of the speed limit or more is at the limit


class LowLevel:
    """Tracker and rotor state of N drones and the tick that advances them.

    Args:
      config: physics configuration (vehicle, gains, phases).
      num_drones: N.
      use_kernel: the fused Numba kernel (default) or the NumPy reference.
    """

    def __init__(self, config: PhysicsConfig, num_drones: int, use_kernel: bool = True) -> None:
        self.config = config
        self.use_kernel = use_kernel
        self.dt_s = config.lowlevel_period_s
        self.tracker = VelocityTracker(config.vehicle, config.gains, num_drones)
        self.rotors = RotorBank(config.vehicle, num_drones)
        self._params = _kernel.pack_params(config, self.tracker, AIRBORNE_M, HOLD_SPEED_MPS)
        # COVER reference: position (N, 2) m at the current tick and its velocity (N, 2) m/s
        # (the feedforward), set by command(), advanced by every tick
        self.ref_xy = np.zeros((num_drones, 2))
        self.ff_xy = np.zeros((num_drones, 2))
        self.last_cmd = np.full((num_drones, 2), np.nan)  # last COVER command (NaN: none yet)
        self.held = np.zeros(num_drones, dtype=bool)  # the last command was a velocity request
        self.last_xy = np.full((num_drones, 2), np.nan)  # position estimates at the last command
        self._cos_held = math.cos(math.radians(HELD_ANGLE_DEG))
        # altitude reference (N,) m of TAKEOFF and COVER, its rate (N,) m/s (the feedforward,
        # advanced by every tick), and whether a vertical velocity command drives it
        self.z_ref = np.full(num_drones, config.cruise_altitude_m)
        self.vz_ref = np.zeros(num_drones)
        self.vertical_velocity_mode = np.zeros(num_drones, dtype=bool)

    def set_altitudes(self, robots: np.ndarray, altitude_m: np.ndarray) -> None:
        """Altitude setpoints (m) of ``robots``, held still (checked by the caller)."""
        self.z_ref[robots] = altitude_m
        self.stop_vertical_velocities(robots)

    def set_vertical_velocities(
        self, robots: np.ndarray, velocity_mps: np.ndarray, altitude_m: np.ndarray
    ) -> None:
        """Move the altitude references of ``robots`` at ``velocity_mps`` (up positive, clipped
        to the climb and descent limits); a drone not yet in this mode starts it from its
        altitude ``altitude_m`` (clipped to the altitude range), so it stops where it is."""
        g = self.config.gains
        lo, hi = self.config.altitude_range_m
        start = ~self.vertical_velocity_mode[robots]
        self.z_ref[robots] = np.where(start, np.clip(altitude_m, lo, hi), self.z_ref[robots])
        self.vz_ref[robots] = np.clip(velocity_mps, -g.descent_max_mps, g.climb_max_mps)
        self.vertical_velocity_mode[robots] = True

    def stop_vertical_velocities(self, robots: np.ndarray) -> None:
        """End the vertical velocity mode of ``robots``; their references stay where they are."""
        self.vz_ref[robots] = 0.0
        self.vertical_velocity_mode[robots] = False

    def _advance_altitudes(self, flying: np.ndarray) -> None:
        """One tick of the altitude references of ``flying`` drones that move; a reference
        stops at the altitude range's ends."""
        moving = flying & (self.vz_ref != 0.0)
        if not moving.any():
            return
        lo, hi = self.config.altitude_range_m
        z = self.z_ref[moving] + self.vz_ref[moving] * self.dt_s
        stop = (z <= lo) | (z >= hi)
        self.z_ref[moving] = np.clip(z, lo, hi)
        self.vz_ref[np.flatnonzero(moving)[stop]] = 0.0

    def command(
        self,
        modes: np.ndarray,
        position_xy: np.ndarray,
        v_cmd: np.ndarray,
        v_allowed: np.ndarray,
        period_s: float,
        speed_limit_mps: float,
    ) -> None:
        """Turn one control period's commands into the COVER reference (module docstring).

        Args:
          modes: (N,) phases; only COVER drones get a reference, the others restart theirs.
          position_xy: (N, 2) horizontal position estimates (m) at the command time.
          v_cmd: (N, 2) the controller's commands (m/s, already within the speed limit): they
            decide between a displacement and a velocity request.
          v_allowed: (N, 2) the commands as flown (after the geofence): they set the target.
          period_s: the control period dt (s); the reference reaches its target after it.
          speed_limit_mps: the commands' speed limit; the reference never moves faster.
        """
        cover = modes == COVER
        last = self.last_cmd
        change = np.linalg.norm(v_cmd - last, axis=1)
        moved = position_xy - self.last_xy
        # the target T = p + u dt moved by T_k - T_{k-1}; zero for a deadbeat law's fixed goal
        target_moved = np.linalg.norm(moved + (v_cmd - last) * period_s, axis=1)
        speed, last_speed = np.linalg.norm(v_cmd, axis=1), np.linalg.norm(last, axis=1)
        limit = speed_limit_mps * _AT_LIMIT
        dot = np.einsum("ni,ni->n", v_cmd, last)
        aligned = (speed >= limit) & (last_speed >= limit)
        aligned &= dot >= self._cos_held * speed * last_speed
        follow = (speed < limit) & (last_speed < limit) & (change <= FOLLOW_FRACTION * last_speed)
        follow &= target_moved > TARGET_MOTION_FRACTION * np.linalg.norm(moved, axis=1)
        self.held = cover & ((v_cmd == last).all(axis=1) | aligned | follow)
        self.last_xy[:] = position_xy
        far = ~(np.linalg.norm(self.ref_xy - position_xy, axis=1) <= REANCHOR_M)  # NaN: far
        restart = ~cover | self.held | far | np.isnan(last[:, 0])
        start = np.where(restart[:, None], position_xy, self.ref_xy)
        target = position_xy + np.where(cover[:, None], v_allowed, 0.0) * period_s
        ff = (target - start) / period_s
        norm = np.linalg.norm(ff, axis=1)
        ff *= np.minimum(1.0, speed_limit_mps / np.maximum(norm, 1e-12))[:, None]
        self.ref_xy[:] = start
        self.ff_xy[:] = np.where(cover[:, None], ff, 0.0)
        self.last_cmd[:] = np.where(cover[:, None], v_cmd, np.nan)

    def setpoints(
        self, modes: np.ndarray, position_w: np.ndarray, hold_xy: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Horizontal velocity (N, 2), altitude (N,), its rate (N,), descent limit (N,),
        integrate mask (N,)."""
        c = self.config
        hold = (modes == TAKEOFF) | (modes == LANDING)
        p_xy = position_w[:, 0:2]
        v_hold = np.clip(c.gains.pos_xy_p * (hold_xy - p_xy), -HOLD_SPEED_MPS, HOLD_SPEED_MPS)
        v_cover = self.ff_xy + c.gains.pos_xy_p * (self.ref_xy - p_xy)
        v_sp = np.where(hold[:, None], v_hold, np.where((modes == COVER)[:, None], v_cover, 0.0))
        landing = modes == LANDING
        z_sp = np.where(landing, c.vehicle.rest_height_m - 1.0, self.z_ref)
        vz_ff = np.where((modes == TAKEOFF) | (modes == COVER), self.vz_ref, 0.0)
        slow = landing & (position_w[:, 2] < c.landing_slow_altitude_m)
        descent = np.where(slow, c.landing_speed_mps, c.gains.descent_max_mps)
        integrate = (position_w[:, 2] > c.vehicle.rest_height_m + AIRBORNE_M) & (modes <= LANDING)
        return v_sp, z_sp, vz_ff, descent, integrate

    def tick(
        self,
        qpos: np.ndarray,
        qvel: np.ndarray,
        modes: np.ndarray,
        hold_xy: np.ndarray,
        yaw_sp: np.ndarray,
        out_wrench: np.ndarray,
        out_velocity: np.ndarray,
    ) -> float:
        """Advance controller, COVER reference and motors by one tick; write world
        [force, torque] (N, 6).

        Args:
          qpos: (N, 7) free-joint positions (com in m, attitude quaternion w x y z).
          qvel: (N, 6) free-joint velocities (com velocity in the world frame, m/s; body rates
            in the body frame, rad/s), MuJoCo's layout.
          modes: (N,) int8 phases; hold_xy: (N, 2) hold points (m) of TAKEOFF and LANDING;
          yaw_sp: (N,) heading setpoints (rad). COVER drones follow ``ref_xy`` / ``ff_xy``
          (:meth:`command`); the reference advances by one tick of its feedforward, and the
          altitude references of TAKEOFF and COVER drones by one tick of their rates.
          out_wrench: (N, 6) written in place (MuJoCo ``xfrc_applied`` rows).
          out_velocity: (N, 3) receives the com velocities read (for impact checks).

        Returns the lowest com altitude (m).
        """
        if self.use_kernel:
            return _kernel.lowlevel_tick(
                qpos, qvel, modes, self.ff_xy, self.ref_xy, self.z_ref, self.vz_ref, hold_xy,
                yaw_sp, self.tracker.integral, self.rotors.speeds_radps, self._params,
                self.tracker.mixer.rp_t,
                self.tracker.mixer.yaw_pattern, self.rotors.allocation_t, out_wrench,
                out_velocity,
            )  # fmt: skip
        position_w, velocity_w, rates_b = qpos[:, 0:3], qvel[:, 0:3], qvel[:, 3:6]
        rotation_wb = rotations_from_quaternions(qpos[:, 3:7])
        out_velocity[:] = velocity_w
        v_sp, z_sp, vz_ff, descent, integrate = self.setpoints(modes, position_w, hold_xy)
        cover = modes == COVER
        self.ref_xy[cover] += self.ff_xy[cover] * self.dt_s
        self._advance_altitudes(cover | (modes == TAKEOFF))
        w_cmd = self.tracker.rotor_commands(
            position_w, velocity_w, rotation_wb, rates_b, v_sp, z_sp, yaw_sp, self.dt_s,
            integrate, descent_max=descent, vz_ff=vz_ff,
        )  # fmt: skip
        w_cmd[modes > LANDING] = 0.0
        parked = modes == PARKED
        thrust = self.rotors.advance(w_cmd, self.dt_s)
        self.rotors.speeds_radps[parked] = 0.0
        drag = self.rotors.drag_force_w(velocity_w, rotation_wb[:, :, 2])
        world_wrench(self.rotors.body_wrench(thrust), rotation_wb, drag, out_wrench)
        out_wrench[parked] = 0.0
        out_wrench[parked, 2] = self.config.vehicle.mass_kg * self.config.vehicle.gravity_mps2
        z = position_w[~parked, 2]
        return float(z.min()) if len(z) else np.inf
