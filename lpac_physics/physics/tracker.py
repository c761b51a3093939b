"""Low-level flight controller, vectorised over drones: velocity + altitude -> rotor speeds.

A cascade in the style of PX4's multicopter position/attitude controllers, with a geometric
attitude loop (Lee, Leok, McClamroch, "Geometric tracking control of a quadrotor UAV on SE(3)",
CDC 2010):

0. horizontal set point (``lowlevel``): covering, v*_xy = v_ff + k_xy (p_ref - p) on the
   position reference that ``LowLevel.command`` builds from the commands (PX4's position loop
   with velocity feedforward); taking off and landing, a clipped hold of the start point;
1. altitude hold: v_z* = clip(v_ff + k_z (z* - z), -v_down, v_up), v_ff the rate at which the
   altitude setpoint moves (0 when it holds still);
2. velocity PI with feedforward: a* = K_p (v* - v) + K_i int (v* - v) + a_ff, where
   a_ff,xy = (c_d / m) v*_xy compensates rotor drag at hover and a_ff,z = dv_z*/dt
   = k_z (v_ff - v_z) (unclipped altitude loop) keeps the vertical integrator from winding up
   on climb-out;
   a*_z clipped to [-a_down, a_up]; |a*_xy| <= min(a_xy_max, (g + a*_z) tan(tilt_max)), so the
   tilt limit gives way horizontally and the vertical loop keeps priority;
3. thrust vector F* = m (a* + g e_z): desired body z b3* = F* / |F*|, heading from the held yaw
   psi* (b1* from (cos psi*, sin psi*, 0)), collective T = F* . b3 (the current body z);
4. attitude: e_R = vee(R*^T R - R^T R*) / 2, torque tau = J (-k_R e_R - k_w w) + w x J w
   (body rates w; k_R = omega_n^2, k_w = 2 zeta omega_n per axis);
5. mixing with saturation (``Mixer``).

The controller reads the true state: it stands in for PX4's EKF2, whose velocity and altitude
errors are small next to GPS position noise (which only the coverage controllers see).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from lpac_physics.physics.mixer import Mixer
from lpac_physics.physics.vehicle import VehicleParams


@dataclass(frozen=True)
class TrackerGains:
    """Gains and limits. PX4 names are the corresponding multicopter parameters (v1.14)."""

    vel_xy_p: float = 3.0  # 1/s; MPC_XY_VEL_P_ACC is 1.8, raised for the 1.5 s rise-time spec
    vel_xy_i: float = 0.4  # 1/s^2; MPC_XY_VEL_I_ACC 0.4
    vel_z_p: float = 4.0  # 1/s; MPC_Z_VEL_P_ACC 4.0
    vel_z_i: float = 2.0  # 1/s^2; MPC_Z_VEL_I_ACC 2.0
    pos_z_p: float = 1.0  # 1/s; MPC_Z_P 1.0
    pos_xy_p: float = 0.95  # 1/s, horizontal position loop (reference, hold); MPC_XY_P 0.95
    integrator_max_mps2: float = 2.0  # m/s^2, anti-windup clamp on each integrator
    drag_feedforward: bool = True  # add the rotor-drag model at hover to the acceleration setpoint
    acc_xy_max_mps2: float = 5.0  # m/s^2; MPC_ACC_HOR_MAX 5.0
    acc_up_max_mps2: float = 4.0  # m/s^2; MPC_ACC_UP_MAX 4.0
    acc_down_max_mps2: float = 3.0  # m/s^2; MPC_ACC_DOWN_MAX 3.0
    climb_max_mps: float = 3.0  # m/s; MPC_Z_VEL_MAX_UP 3.0
    descent_max_mps: float = 1.5  # m/s; MPC_Z_VEL_MAX_DN 1.5
    tilt_max_deg: float = 35.0  # deg; MPC_TILTMAX_AIR is 45, 35 leaves thrust for attitude
    att_omega_radps: float = 14.0  # rad/s, roll/pitch natural frequency (tuned in tests)
    att_zeta: float = 0.85  # roll/pitch damping ratio
    yaw_omega_radps: float = 4.0  # rad/s, yaw natural frequency (yaw authority is km-limited)
    yaw_zeta: float = 1.0  # yaw damping ratio

    def __post_init__(self) -> None:
        for name, value in vars(self).items():
            if isinstance(value, bool):
                continue
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"TrackerGains.{name} must be finite and >= 0, got {value}")
        if not 0 < self.tilt_max_deg < 90:
            raise ValueError(
                f"TrackerGains.tilt_max_deg must be in (0, 90), got {self.tilt_max_deg}"
            )


class VelocityTracker:
    """Cascaded controller for N drones from the velocity set point down (steps 1-5); its state
    is the velocity integrators (N, 3), m/s^2."""

    def __init__(self, vehicle: VehicleParams, gains: TrackerGains, num_drones: int) -> None:
        self.vehicle = vehicle
        self.gains = gains
        self.mixer = Mixer(vehicle)
        self.integral = np.zeros((num_drones, 3))
        self._kp = np.array([gains.vel_xy_p, gains.vel_xy_p, gains.vel_z_p])
        self._ki = np.array([gains.vel_xy_i, gains.vel_xy_i, gains.vel_z_i])
        w, z, wy, zy = gains.att_omega_radps, gains.att_zeta, gains.yaw_omega_radps, gains.yaw_zeta
        j = vehicle.inertia_diag
        self._j = j
        self._kr = j * np.array([w * w, w * w, wy * wy])
        self._kw = j * np.array([2 * z * w, 2 * z * w, 2 * zy * wy])
        hover_spin = 4.0 * vehicle.hover_rotor_speed_radps
        self._drag_ff = (
            vehicle.rotor_drag_coeff * hover_spin / vehicle.mass_kg if gains.drag_feedforward else 0
        )
        self._tan_tilt = math.tan(math.radians(gains.tilt_max_deg))

    def acceleration(
        self,
        z_m: np.ndarray,
        velocity_w: np.ndarray,
        v_xy_sp: np.ndarray,
        z_sp: np.ndarray,
        climb_max: np.ndarray | float,
        descent_max: np.ndarray | float,
        dt_s: float,
        integrate: np.ndarray,
        vz_ff: np.ndarray | float = 0.0,
    ) -> np.ndarray:
        """Steps 1-2: acceleration setpoint (N, 3) m/s^2; integrators advance where
        ``integrate`` (N,) is true and the setpoint is not limited. ``vz_ff``: the altitude
        setpoint's rate (m/s, up)."""
        g = self.gains
        vz_raw = vz_ff + g.pos_z_p * (z_sp - z_m)
        vz_sp = np.clip(vz_raw, -descent_max, climb_max)
        error = np.empty_like(velocity_w)
        error[:, 0:2] = v_xy_sp - velocity_w[:, 0:2]
        error[:, 2] = vz_sp - velocity_w[:, 2]
        acc = self._kp * error + self.integral
        acc[:, 0:2] += self._drag_ff * v_xy_sp
        acc[:, 2] += np.where(vz_sp == vz_raw, g.pos_z_p * (vz_ff - velocity_w[:, 2]), 0.0)
        raw = acc.copy()
        np.clip(acc[:, 2], -g.acc_down_max_mps2, g.acc_up_max_mps2, out=acc[:, 2])
        limit = np.minimum(
            g.acc_xy_max_mps2, (self.vehicle.gravity_mps2 + acc[:, 2]) * self._tan_tilt
        )
        norm_xy = np.sqrt(acc[:, 0] ** 2 + acc[:, 1] ** 2)
        acc[:, 0:2] *= np.minimum(1.0, limit / np.maximum(norm_xy, 1e-12))[:, None]
        free = integrate[:, None] & (np.abs(raw - acc) < 1e-9)
        self.integral += np.where(free, self._ki * error * dt_s, 0.0)
        np.clip(self.integral, -g.integrator_max_mps2, g.integrator_max_mps2, out=self.integral)
        return acc

    def attitude_thrust(
        self, acc_w: np.ndarray, yaw_sp: np.ndarray, rotation_wb: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Step 3: desired rotation R* (N, 3, 3) and collective thrust T (N,) N."""
        v = self.vehicle
        force = v.mass_kg * acc_w
        force[:, 2] += v.mass_kg * v.gravity_mps2
        b3 = force / np.linalg.norm(force, axis=1, keepdims=True)
        heading = np.stack([np.cos(yaw_sp), np.sin(yaw_sp), np.zeros_like(yaw_sp)], axis=1)
        b2 = np.cross(b3, heading)
        b2 /= np.linalg.norm(b2, axis=1, keepdims=True)
        b1 = np.cross(b2, b3)
        desired = np.stack([b1, b2, b3], axis=2)
        collective = np.maximum(np.einsum("ni,ni->n", force, rotation_wb[:, :, 2]), 0.0)
        return desired, collective

    def torque(
        self, desired_wb: np.ndarray, rotation_wb: np.ndarray, rates_b: np.ndarray
    ) -> np.ndarray:
        """Step 4: body torques (N, 3) N m from the geometric attitude error and body rates."""
        e = np.einsum("nji,njk->nik", desired_wb, rotation_wb)  # R*^T R
        e_r = 0.5 * np.stack(
            [e[:, 2, 1] - e[:, 1, 2], e[:, 0, 2] - e[:, 2, 0], e[:, 1, 0] - e[:, 0, 1]], axis=1
        )
        return -self._kr * e_r - self._kw * rates_b + np.cross(rates_b, self._j * rates_b)

    def rotor_commands(
        self,
        position_w: np.ndarray,
        velocity_w: np.ndarray,
        rotation_wb: np.ndarray,
        rates_b: np.ndarray,
        v_xy_sp: np.ndarray,
        z_sp: np.ndarray,
        yaw_sp: np.ndarray,
        dt_s: float,
        integrate: np.ndarray,
        climb_max: np.ndarray | float | None = None,
        descent_max: np.ndarray | float | None = None,
        vz_ff: np.ndarray | float = 0.0,
    ) -> np.ndarray:
        """The whole cascade: rotor speed commands (N, 4) rad/s.

        Args:
          position_w, velocity_w: (N, 3) com position (m) and velocity (m/s), world frame.
          rotation_wb: (N, 3, 3) body-to-world rotations; rates_b: (N, 3) body rates (rad/s).
          v_xy_sp: (N, 2) horizontal velocity setpoint (m/s); z_sp: (N,) altitude (m);
          yaw_sp: (N,) heading (rad, from east towards north).
          dt_s: controller period (s); integrate: (N,) where the integrators may run.
          climb_max, descent_max: vertical speed limits (m/s); default the gains'.
          vz_ff: (N,) rate of the altitude setpoint (m/s, up), its feedforward.
        """
        g = self.gains
        acc = self.acceleration(
            position_w[:, 2],
            velocity_w,
            v_xy_sp,
            z_sp,
            g.climb_max_mps if climb_max is None else climb_max,
            g.descent_max_mps if descent_max is None else descent_max,
            dt_s,
            integrate,
            vz_ff,
        )
        desired, collective = self.attitude_thrust(acc, yaw_sp, rotation_wb)
        return self.mixer.rotor_speeds(collective, self.torque(desired, rotation_wb, rates_b))
