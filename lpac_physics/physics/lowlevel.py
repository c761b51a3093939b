"""One low-level tick for all drones: phase setpoints -> tracker -> mixer -> rotors -> wrench.

Two implementations of the same maths: the NumPy one composes the readable modules
(``tracker``, ``mixer``, ``rotors``) and is the reference; the fused Numba kernel
(``_kernel.lowlevel_tick``) does the whole tick in one compiled loop over drones, because at
250 Hz the ~150 small NumPy calls of the reference cost more than MuJoCo's step itself. Tests
hold the two equal to 1e-9.

Phase setpoints (``modes`` as in ``swarm.Mode``): TAKEOFF and LANDING hold the horizontal point
``hold_xy`` (velocity clip(k_xy (hold - p), +-2 m/s)); COVER takes the commands; the altitude
setpoint is the cruise altitude except when landing (1 m below the rest height, so the descent
speed limit sets the sink rate: the gains' descent limit, then landing_speed_mps below
landing_slow_altitude_m). Integrators run only for flying drones 0.3 m above the rest height.
Rotors of drones that are LANDED or EXCLUDED are commanded to 0; a PARKED drone (excluded and at
rest, taken out of the collision model) gets a wrench that holds its weight, so it stays put.
"""

from __future__ import annotations

import numpy as np

from lpac_physics.physics import _kernel
from lpac_physics.physics.camera import rotations_from_quaternions
from lpac_physics.physics.params import PhysicsConfig
from lpac_physics.physics.rotors import RotorBank, world_wrench
from lpac_physics.physics.tracker import VelocityTracker

TAKEOFF, COVER, LANDING, PARKED = 0, 1, 2, 5  # swarm.Mode values the tick depends on
AIRBORNE_M = 0.3  # m above the rest height: integrators run, a landing is not yet touched down
HOLD_SPEED_MPS = 2.0  # m/s, speed limit of the position hold in takeoff and landing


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
        self._params = _kernel.pack_params(config, self.tracker)

    def setpoints(
        self, modes: np.ndarray, position_w: np.ndarray, v_cmd: np.ndarray, hold_xy: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Horizontal velocity (N, 2), altitude (N,), descent limit (N,), integrate mask (N,)."""
        c = self.config
        hold = (modes == TAKEOFF) | (modes == LANDING)
        v_hold = np.clip(c.gains.pos_xy_p * (hold_xy - position_w[:, 0:2]), -HOLD_SPEED_MPS,
                         HOLD_SPEED_MPS)  # fmt: skip
        v_sp = np.where(hold[:, None], v_hold, v_cmd)
        landing = modes == LANDING
        z_sp = np.where(landing, c.vehicle.rest_height_m - 1.0, c.cruise_altitude_m)
        slow = landing & (position_w[:, 2] < c.landing_slow_altitude_m)
        descent = np.where(slow, c.landing_speed_mps, c.gains.descent_max_mps)
        integrate = (position_w[:, 2] > c.vehicle.rest_height_m + AIRBORNE_M) & (modes <= LANDING)
        return v_sp, z_sp, descent, integrate

    def tick(
        self,
        qpos: np.ndarray,
        qvel: np.ndarray,
        modes: np.ndarray,
        v_cmd: np.ndarray,
        hold_xy: np.ndarray,
        yaw_sp: np.ndarray,
        out_wrench: np.ndarray,
        out_velocity: np.ndarray,
    ) -> float:
        """Advance controller and motors by one tick; write world [force, torque] (N, 6).

        Args:
          qpos: (N, 7) free-joint positions (com in m, attitude quaternion w x y z).
          qvel: (N, 6) free-joint velocities (com velocity in the world frame, m/s; body rates
            in the body frame, rad/s), MuJoCo's layout.
          modes: (N,) int8 phases; v_cmd: (N, 2) commands (m/s); hold_xy: (N, 2) hold points (m);
          yaw_sp: (N,) heading setpoints (rad).
          out_wrench: (N, 6) written in place (MuJoCo ``xfrc_applied`` rows).
          out_velocity: (N, 3) receives the com velocities read (for impact checks).

        Returns the lowest com altitude (m).
        """
        if self.use_kernel:
            return _kernel.lowlevel_tick(
                qpos, qvel, modes, v_cmd, hold_xy, yaw_sp, self.tracker.integral,
                self.rotors.speeds_radps, self._params, self.tracker.mixer.rp_t,
                self.tracker.mixer.yaw_pattern, self.rotors.allocation_t, out_wrench,
                out_velocity,
            )  # fmt: skip
        position_w, velocity_w, rates_b = qpos[:, 0:3], qvel[:, 0:3], qvel[:, 3:6]
        rotation_wb = rotations_from_quaternions(qpos[:, 3:7])
        out_velocity[:] = velocity_w
        v_sp, z_sp, descent, integrate = self.setpoints(modes, position_w, v_cmd, hold_xy)
        w_cmd = self.tracker.rotor_commands(
            position_w, velocity_w, rotation_wb, rates_b, v_sp, z_sp, yaw_sp, self.dt_s,
            integrate, descent_max=descent,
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
